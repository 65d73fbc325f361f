import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.geometry.transforms import rotation_angle_deg
from dkpmv.pose import MultiViewKeypoints, SolverConfig, refine_pose
from dkpmv.pose.refine import (
    _Problem,
    levenberg_marquardt,
    model_point_errors,
    robust_cost,
    run_stage3,
    similarity_residuals,
    so3_exp,
    so3_left_jacobian,
    stage3_scales,
)
from dkpmv.pose.simulation import SimulationConfig, simulate_case


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_analytic_jacobian_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    case = simulate_case(SimulationConfig(num_views=3, num_points=24), rng)
    w = rng.uniform(0.2, 1.0, case.obs.visible.shape)
    obs = type(case.obs)(case.obs.keypoints, case.obs.visible, case.obs.K,
                         case.obs.T_cam_world, weights=w)
    prob = _Problem(obs, case.model_points, obs.usable(), case.T_world_obj[:3, :3])
    x = np.concatenate([rng.normal(0, 0.3, 3), case.T_world_obj[:3, 3] + rng.normal(0, 2, 3)])
    _assert_jacobian_matches_finite_differences(prob, x)


def _assert_jacobian_matches_finite_differences(prob, x):
    J = prob.jacobian(x).copy()
    Jn = np.empty_like(J)
    for i in range(6):
        d = np.zeros(6)
        d[i] = 1e-6
        Jn[:, i] = (prob.residuals(x + d) - prob.residuals(x - d)) / 2e-6
    np.testing.assert_allclose(J, Jn, rtol=1e-4, atol=1e-4 * np.abs(J).max())


def test_analytic_jacobian_exact_with_per_view_model_points():
    rng = np.random.default_rng(4)
    case = simulate_case(SimulationConfig(num_views=3, num_points=24, symmetry_order=6),
                         np.random.default_rng(4))
    prob = _Problem(case.obs, case.view_model_points, case.obs.usable(),
                    case.T_world_obj[:3, :3])
    x = np.concatenate([rng.normal(0, 0.3, 3), case.T_world_obj[:3, 3] + rng.normal(0, 2, 3)])
    _assert_jacobian_matches_finite_differences(prob, x)
    # Identical per-view points reproduce the (N, 3) problem exactly.
    flat = _Problem(case.obs, case.model_points, case.obs.usable(), case.T_world_obj[:3, :3])
    same = _Problem(case.obs, np.broadcast_to(case.model_points, (3, 24, 3)),
                    case.obs.usable(), case.T_world_obj[:3, :3])
    np.testing.assert_allclose(same.residuals(x), flat.residuals(x), atol=1e-9)
    np.testing.assert_allclose(same.jacobian(x), flat.jacobian(x), atol=1e-9)


def test_so3_helpers():
    rng = np.random.default_rng(0)
    for omega in [np.zeros(3), 1e-9 * np.ones(3), rng.normal(size=3)]:
        R = so3_exp(omega)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        q = rng.normal(size=3)
        # d(exp(w) q)/dw = -[exp(w) q]_x J_l(w), checked numerically.
        num = np.stack([(so3_exp(omega + e) @ q - so3_exp(omega - e) @ q) / 2e-6
                        for e in 1e-6 * np.eye(3)], axis=1)
        p = R @ q
        Px = np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])
        np.testing.assert_allclose(-Px @ so3_left_jacobian(omega), num, atol=1e-6)


def test_refinement_recovers_perturbed_pose_and_is_robust():
    case = simulate_case(SimulationConfig(num_views=4, num_points=128, noise_px=0.0,
                                          outlier_ratio=0.2), np.random.default_rng(5))
    T0 = case.T_world_obj.copy()
    T0[:3, :3] = so3_exp(np.array([0.01, -0.01, 0.005])) @ T0[:3, :3]
    T0[:3, 3] += [0.5, -0.5, 1.0]
    truth = case.true_inliers
    res = refine_pose(case.obs, case.model_points, T0, SolverConfig(loss="linear"),
                      observations=truth)
    assert res.success
    assert rotation_angle_deg(res.T_world_obj[:3, :3], case.T_world_obj[:3, :3]) < 1e-4
    assert np.linalg.norm(res.T_world_obj[:3, 3] - case.T_world_obj[:3, 3]) < 1e-4
    # With outliers in the cost a robust loss stays close; the two-round stage 3 even more.
    robust = run_stage3(case.obs, case.model_points, T0, SolverConfig(loss="cauchy"))
    assert np.linalg.norm(robust.T_world_obj[:3, 3] - case.T_world_obj[:3, 3]) < 0.05


def test_refinement_with_too_few_observations_returns_init():
    case = simulate_case(SimulationConfig(num_views=2, num_points=8), np.random.default_rng(1))
    mask = np.zeros_like(case.obs.visible)
    mask[0, 0] = True
    res = refine_pose(case.obs, case.model_points, case.T_world_obj, SolverConfig(),
                      observations=mask)
    assert not res.success and res.message
    np.testing.assert_array_equal(res.T_world_obj, case.T_world_obj)


def test_gauss_newton_coarse_steps_descend():
    from dkpmv.pose.refine import gauss_newton_steps

    case = simulate_case(SimulationConfig(num_views=4, num_points=128, noise_px=0.0),
                         np.random.default_rng(8))
    T0 = case.T_world_obj.copy()
    T0[:3, :3] = so3_exp(np.array([0.02, 0.0, -0.01])) @ T0[:3, :3]
    T0[:3, 3] += [1.0, 0.5, -2.0]
    T1 = gauss_newton_steps(case.obs, case.model_points, T0, case.true_inliers,
                            SolverConfig(loss="huber"), steps=3)
    assert np.linalg.norm(T1[:3, 3] - case.T_world_obj[:3, 3]) < 0.1 * np.linalg.norm(
        T0[:3, 3] - case.T_world_obj[:3, 3])


def _perturbed(case, rng, rot=0.02, trans=2.0):
    T0 = case.T_world_obj.copy()
    T0[:3, :3] = so3_exp(rng.normal(0, rot, 3)) @ T0[:3, :3]
    T0[:3, 3] += rng.normal(0, trans, 3)
    return T0


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["linear", "huber", "soft_l1"]))
def test_lm_and_scipy_reach_the_same_optimum(seed, loss):
    rng = np.random.default_rng(seed)
    case = simulate_case(SimulationConfig(num_views=4, num_points=64, noise_px=1.5,
                                          outlier_ratio=0.2), rng)
    T0 = _perturbed(case, rng)
    gate = case.obs.usable()  # outliers included: the robust loss has to cope
    out = {}
    for method in ("lm", "scipy"):
        cfg = SolverConfig(loss=loss, refine_method=method, loss_on="coordinate", max_nfev=200)
        # The cost criterion alone (no step tolerance): the optimum itself is compared.
        out[method] = refine_pose(case.obs, case.model_points, T0, cfg, observations=gate,
                                  tol=1e-12, step_tol_mm=0.0)
        assert out[method].success
    a, b = out["lm"].T_world_obj, out["scipy"].T_world_obj
    # The same optimum, to within scipy's own stopping point (it stops first on ftol): with
    # the linear loss over 20 % outliers the valley is flat (cost ~1e5), so an ftol stop
    # ~1e-11 relative above the optimum can still be ~1e-3 deg / mm away (seed 18691406);
    # the cost comparison below is the strict check.
    assert rotation_angle_deg(a[:3, :3], b[:3, :3]) < 5e-3
    assert np.linalg.norm(a[:3, 3] - b[:3, 3]) < 5e-3

    def cost(T):
        prob = _Problem(case.obs, case.model_points, gate, T[:3, :3])
        return robust_cost(prob.residuals(np.concatenate([np.zeros(3), T[:3, 3]])).copy(),
                           loss, SolverConfig().f_scale_px)

    assert cost(a) <= cost(b) * (1 + 1e-9)


@pytest.mark.parametrize("loss", ["huber", "soft_l1", "cauchy"])
@pytest.mark.parametrize("loss_on", ["coordinate", "norm"])
def test_lm_ends_at_a_stationary_point_of_the_robust_cost(loss, loss_on):
    rng = np.random.default_rng(3)
    case = simulate_case(SimulationConfig(num_views=3, num_points=48, noise_px=2.0,
                                          outlier_ratio=0.2), rng)
    T0 = _perturbed(case, rng)
    obs = case.obs.usable()
    prob = _Problem(case.obs, case.model_points, obs, T0[:3, :3])
    x0 = np.concatenate([np.zeros(3), T0[:3, 3]])
    x, nfev, msg = levenberg_marquardt(prob, x0, loss, 3.0, loss_on, max_iter=200, tol=1e-12)
    assert msg == "converged" and nfev < 200

    def cost(p):
        return robust_cost(prob.residuals(p).copy(), loss, 3.0, loss_on)

    c = cost(x)
    assert c < cost(x0)
    grad = np.array([(cost(x + d) - cost(x - d)) / 2e-7 for d in 1e-7 * np.eye(6)])
    scale = np.array([(cost(x + d) + cost(x - d) - 2 * c) / 1e-6 for d in 1e-3 * np.eye(6)])
    # Newton step left by the gradient: far below a micro-radian / micro-millimetre.
    assert np.all(np.abs(grad) / np.maximum(scale, 1e-9) < 1e-5)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([1e-2, 1e-1]))
def test_step_tolerance_stops_within_it_of_the_tight_optimum(seed, step_tol):
    """The default stop (a step that moves no model point by more than step_tol_mm) lands
    within step_tol of where the cost criterion alone ends, in no more evaluations."""
    rng = np.random.default_rng(seed)
    case = simulate_case(SimulationConfig(num_views=4, num_points=64, noise_px=2.0,
                                          outlier_ratio=0.2), rng)
    T0 = _perturbed(case, rng)
    gate = model_point_errors(case.obs, case.model_points, T0) < 24.0
    out = [refine_pose(case.obs, case.model_points, T0, SolverConfig(), observations=gate,
                       f_scale_px=3.0, step_tol_mm=tol) for tol in (step_tol, 0.0)]
    assert out[0].success and out[1].success and out[0].nfev <= out[1].nfev
    X = [case.model_points @ r.T_world_obj[:3, :3].T + r.T_world_obj[:3, 3] for r in out]
    assert np.linalg.norm(X[0] - X[1], axis=1).max() < step_tol


def test_norm_loss_differs_from_coordinate_loss_only_through_the_loss():
    case = simulate_case(SimulationConfig(num_views=3, num_points=32, noise_px=1.0),
                         np.random.default_rng(0))
    r = np.random.default_rng(1).normal(0, 4, 64)
    assert robust_cost(r, "linear", 2.0, "norm") == pytest.approx(robust_cost(r, "linear", 2.0))
    assert robust_cost(r, "huber", 2.0, "norm") != pytest.approx(robust_cost(r, "huber", 2.0))
    cfg = SolverConfig(loss_on="norm")
    res = refine_pose(case.obs, case.model_points, case.T_world_obj, cfg,
                      observations=case.true_inliers)
    assert res.success
    assert np.linalg.norm(res.T_world_obj[:3, 3] - case.T_world_obj[:3, 3]) < 0.5


def test_scipy_method_rejects_the_norm_loss():
    with pytest.raises(ValueError, match="loss_on"):
        SolverConfig(refine_method="scipy", loss_on="norm")
    with pytest.raises(ValueError, match="refine_method"):
        SolverConfig(refine_method="newton")


def test_stage3_gates_follow_the_noise_scale():
    for noise in (0.5, 3.0):
        case = simulate_case(SimulationConfig(num_views=4, num_points=128, noise_px=noise,
                                              outlier_ratio=0.3), np.random.default_rng(2))
        res = run_stage3(case.obs, case.model_points, case.T_world_obj, SolverConfig())
        assert res.success
        assert 0.7 * noise < res.sigma_px < 1.3 * max(noise, SolverConfig().sigma_min_px)
        assert res.tau_px == pytest.approx(SolverConfig().gate_sigmas * res.sigma_px)
        fixed = run_stage3(case.obs, case.model_points, case.T_world_obj,
                           SolverConfig(noise_adaptive=False))
        assert np.isnan(fixed.sigma_px) and fixed.tau_px == SolverConfig().tau1_px


def test_stage3_loss_scale_can_stay_fixed_while_the_gates_adapt():
    cfg = SolverConfig()
    gate, scale = stage3_scales(cfg, 2.0, first=False)
    assert gate == pytest.approx(cfg.gate_sigmas * 2.0)
    assert scale == pytest.approx(cfg.f_scale_sigmas * 2.0)
    gate, scale = stage3_scales(SolverConfig(adaptive_loss_scale=False), 2.0, first=False)
    assert gate == pytest.approx(cfg.gate_sigmas * 2.0) and scale == cfg.f_scale_px
    # without an estimate both fall back to the fixed values
    assert stage3_scales(cfg, float("nan"), first=False) == (cfg.tau1_px, cfg.f_scale_px)


def _similar(uv, scale, angle, shift):
    """(N, 2) pixels mapped by the 2D similarity (scale, angle rad, shift (2,)) about the
    image origin."""
    c, s = np.cos(angle), np.sin(angle)
    return scale * uv @ np.array([[c, s], [-s, c]]) + shift


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.9, 1.1), st.floats(-0.1, 0.1),
       st.floats(-15, 15), st.floats(0.3, 3.0))
def test_similarity_residuals_remove_a_view_misregistration(seed, scale, angle, dx, noise):
    from dkpmv.geometry.camera import project_world_points
    from dkpmv.pose.noise import residual_scale

    rng = np.random.default_rng(seed)
    case = simulate_case(SimulationConfig(num_views=3, num_points=128, noise_px=0.0),
                         rng)
    obs, P, T = case.obs, case.model_points, case.T_world_obj
    uv = project_world_points(P @ T[:3, :3].T + T[:3, 3], obs.K, obs.T_cam_world)[0]
    kp = uv + rng.normal(0, noise, uv.shape)
    centre = np.nanmean(uv[1], axis=0)
    kp[1] = _similar(kp[1] - centre, scale, angle, np.array([dx, -dx])) + centre
    obs = MultiViewKeypoints(kp, obs.visible, obs.K, obs.T_cam_world)
    raw = model_point_errors(obs, P, T)
    r = similarity_residuals(obs, P, T, obs.usable())
    assert r.shape == raw.shape
    for v in range(3):
        assert 0.75 * noise < residual_scale(r[v]) < 1.25 * noise
    # outliers left out of the fit do not move it
    out = obs.usable() & (rng.random(raw.shape) < 0.2)
    kp2 = kp.copy()
    kp2[out] += rng.uniform(30, 60, (out.sum(), 2))
    obs2 = MultiViewKeypoints(kp2, obs.visible, obs.K, obs.T_cam_world)
    r2 = similarity_residuals(obs2, P, T, obs.usable() & ~out)
    keep = obs.usable() & ~out
    assert np.median(r2[keep]) < 1.3 * np.median(r[keep]) + 0.05


def test_similarity_residuals_mark_unusable_and_underdetermined_views():
    case = simulate_case(SimulationConfig(num_views=3, num_points=64, dropout=0.3),
                         np.random.default_rng(2))
    obs, P, T = case.obs, case.model_points, case.T_world_obj
    fit = obs.usable().copy()
    fit[2, np.flatnonzero(fit[2])[2:]] = False  # two fitted points in view 2
    r = similarity_residuals(obs, P, T, fit)
    assert np.all(np.isinf(r[:2][~obs.usable()[:2]]))
    assert np.all(np.isfinite(r[:2][obs.usable()[:2]]))
    assert np.all(np.isinf(r[2]))  # too few fitted points: nothing to say
