import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.geometry.transforms import rotation_angle_deg
from dkpmv.pose import MultiViewKeypoints, SolverConfig, estimate_pose
from dkpmv.pose.noise import (
    chi_median,
    residual_scale,
    truncated_second_moment,
    view_residual_scales,
)
from dkpmv.pose.refine import (
    model_point_errors,
    noise_scale,
    round_setup,
    stage3_scales,
    view_noise_weights,
)
from dkpmv.pose.simulation import SimulationConfig, simulate_case


def test_chi_constants():
    assert chi_median(2) == pytest.approx(np.sqrt(2 * np.log(2)))  # Rayleigh
    # E[r² | r < c] -> E[r²] = dof (unit scale) as the cut grows.
    assert truncated_second_moment(2, 50.0) == pytest.approx(1.0)
    assert truncated_second_moment(3, 3.0) < 1.0


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.3, 8.0), st.floats(0.0, 0.5),
       st.sampled_from([2, 3]))
def test_scale_recovered_despite_gross_outliers(seed, sigma, outlier_ratio, dof):
    rng = np.random.default_rng(seed)
    n = 800
    n_out = int(outlier_ratio * n)
    inl = np.linalg.norm(rng.normal(0, sigma, (n - n_out, dof)), axis=1)
    out = np.linalg.norm(rng.uniform(-80, 80, (n_out, dof)), axis=1)  # a broad background
    e = rng.permutation(np.concatenate([inl, out]))
    s = residual_scale(e, dof=dof)
    # The background inside 3 sigma inflates the estimate a little at large sigma.
    assert 0.85 * sigma < s < 1.15 * sigma + 0.02 * n_out / n * 80


def test_scale_ignores_non_finite_and_needs_enough_residuals():
    e = np.array([1.0, 2.0, np.inf, np.nan])
    assert np.isnan(residual_scale(e))
    rng = np.random.default_rng(0)
    e = np.concatenate([np.linalg.norm(rng.normal(0, 2, (300, 2)), axis=1), [np.inf] * 100])
    assert residual_scale(e) == pytest.approx(2.0, rel=0.15)
    assert residual_scale(np.zeros(10)) == 0.0
    w = np.ones(len(e))
    assert residual_scale(e, weights=w) == pytest.approx(residual_scale(e))


@pytest.mark.parametrize("noise", [0.7, 2.0, 4.0])
def test_estimate_reports_the_noise_scale(noise):
    case = simulate_case(SimulationConfig(num_views=4, num_points=128, noise_px=noise,
                                          outlier_ratio=0.3), np.random.default_rng(5))
    est = estimate_pose(case.obs, case.model_points)
    assert est.success
    assert 0.8 * noise < est.sigma_px < 1.25 * noise
    # Inliers are gated at gate_sigmas * sigma: most true inliers, few outliers.
    assert est.inliers[case.true_inliers].mean() > 0.95
    assert est.inliers[case.obs.visible & ~case.true_inliers].mean() < 0.2
    fixed = estimate_pose(case.obs, case.model_points, SolverConfig(noise_adaptive=False))
    assert np.isnan(fixed.sigma_px)


def test_noise_adaptive_beats_fixed_thresholds_on_noisy_keypoints():
    sim = SimulationConfig(num_views=4, num_points=128, noise_px=4.0, outlier_ratio=0.3)
    rng = np.random.default_rng(7)
    err = {True: [], False: []}
    for _ in range(6):
        case = simulate_case(sim, rng)
        for adaptive in (True, False):
            T = estimate_pose(case.obs, case.model_points,
                              SolverConfig(noise_adaptive=adaptive)).T_world_obj
            err[adaptive].append(np.linalg.norm(T[:3, 3] - case.T_world_obj[:3, 3]))
    assert np.median(err[True]) < np.median(err[False])


@pytest.mark.parametrize("field, value", [
    ("gate_sigmas", 0.0), ("f_scale_sigmas", -1.0), ("sigma_cut", 0.0),
    ("sigma_min_px", 0.0), ("tau2_sigmas", 0.0), ("first_gate_factor", 0.0),
    ("loss_on", "l2"), ("sampson", "cubed"), ("view_prior_count", -1.0),
])
def test_bad_noise_fields_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"SolverConfig.{field}"):
        SolverConfig(**{field: value})
    with pytest.raises(ValueError, match="sigma_max_px"):
        SolverConfig(sigma_min_px=5.0, sigma_max_px=2.0)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.lists(st.floats(0.5, 6.0), min_size=2, max_size=8),
       st.floats(0.0, 0.3))
def test_view_scales_recovered_per_view(seed, sigmas, outlier_ratio):
    rng = np.random.default_rng(seed)
    V, N = len(sigmas), 400
    e = np.linalg.norm(rng.normal(0, 1, (V, N, 2)), axis=2) * np.array(sigmas)[:, None]
    out = rng.random((V, N)) < outlier_ratio
    e[out] = np.linalg.norm(rng.uniform(-80, 80, (out.sum(), 2)), axis=1)
    e[rng.random((V, N)) < 0.1] = np.nan  # unusable observations
    sv = view_residual_scales(e, sigma=2.0, prior_count=0.0)
    assert np.all(sv > 0.85 * np.array(sigmas))
    assert np.all(sv < 1.15 * np.array(sigmas) + 0.02 * outlier_ratio * 80)


def test_view_scales_shrink_to_the_common_scale():
    rng = np.random.default_rng(1)
    e = np.linalg.norm(rng.normal(0, 1, (3, 200, 2)), axis=2) * np.array([1.0, 2.0, 4.0])[:, None]
    e[2, 3:] = np.nan  # three residuals: too few to say anything about view 2
    own = view_residual_scales(e, sigma=2.0, prior_count=0.0)
    pooled = view_residual_scales(e, sigma=2.0, prior_count=200.0)
    assert own[2] == 2.0 and pooled[2] == 2.0
    assert own[0] < pooled[0] < 2.0
    # Half weight to the view's own estimate at n_v = n0: sigma_v² halfway.
    assert pooled[0] ** 2 == pytest.approx(0.5 * (own[0] ** 2 + 4.0), rel=1e-9)
    # A view that is off as a whole gets its own (large) scale, not the common one.
    far = np.full((1, 50), 30.0)
    assert view_residual_scales(far, sigma=2.0, prior_count=0.0)[0] == pytest.approx(
        residual_scale(far[0]))
    assert view_residual_scales(far, sigma=2.0)[0] > 10.0


@pytest.mark.parametrize("kwargs, match", [
    ({"residuals": np.ones(5), "sigma": 1.0}, "residuals: expected shape"),
    ({"residuals": np.ones((2, 5)), "sigma": 0.0}, "sigma: expected"),
    ({"residuals": np.ones((2, 5)), "sigma": 1.0, "prior_count": -1.0}, "prior_count"),
])
def test_view_scales_reject_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        view_residual_scales(**kwargs)


def _with_view_noise(case, rng, view_noise_px):
    """The case's exact projections plus Gaussian noise of view_noise_px[v] in view v."""
    from dkpmv.geometry.camera import project_world_points

    T = case.T_world_obj
    uv = project_world_points(case.model_points @ T[:3, :3].T + T[:3, 3], case.obs.K,
                              case.obs.T_cam_world)[0]
    kp = uv + rng.normal(0, 1, uv.shape) * np.asarray(view_noise_px)[:, None, None]
    return MultiViewKeypoints(kp, case.obs.visible, case.obs.K, case.obs.T_cam_world)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1), st.lists(st.floats(1.0, 3.5), min_size=3, max_size=6))
def test_view_weights_are_the_relative_inverse_variances(seed, view_noise):
    rng = np.random.default_rng(seed)
    case = simulate_case(SimulationConfig(num_views=len(view_noise), num_points=512,
                                          noise_px=0.0), rng)
    obs = _with_view_noise(case, rng, view_noise)
    w = view_noise_weights(obs, case.model_points, case.T_world_obj, obs.usable(),
                           SolverConfig(view_prior_count=0.0))
    expected = 1.0 / np.square(view_noise)
    ratio = (w / w.sum()) / (expected / expected.sum())
    # each scale is estimated from a few hundred residuals: ~5 % error each, so the
    # relative weights are good to ~20 % (the bound allows ~3 standard errors)
    assert np.all((ratio > 0.7) & (ratio < 1.4)), ratio


def test_per_view_noise_weighs_noisier_views_down():
    sim = SimulationConfig(num_views=4, num_points=128, noise_px=0.0)
    rng = np.random.default_rng(11)
    err = {False: [], True: []}
    for _ in range(16):
        case = simulate_case(sim, rng)
        obs = _with_view_noise(case, rng, [5.0, 5.0, 1.0, 1.0])
        for per_view in (False, True):
            est = estimate_pose(obs, case.model_points, SolverConfig(per_view_noise=per_view))
            assert est.success
            err[per_view].append(np.linalg.norm(est.T_world_obj[:3, 3] - case.T_world_obj[:3, 3]))
    assert np.median(err[True]) < 0.75 * np.median(err[False])


def test_per_view_noise_keeps_the_weight_of_a_misregistered_view():
    """A per-view pose error moves a view's keypoints as a whole: that view is not noisier,
    and averaging over the views is what removes such errors."""
    sim = SimulationConfig(num_views=4, num_points=256, noise_px=2.0, structured_rot_deg=3.0,
                           structured_trans_mm=3.0)
    case = simulate_case(sim, np.random.default_rng(4))
    e = model_point_errors(case.obs, case.model_points, case.T_world_obj)
    w = view_noise_weights(case.obs, case.model_points, case.T_world_obj, e < 40.0,
                           SolverConfig())
    raw = view_residual_scales(e, residual_scale(e), prior_count=16.0)
    assert np.ptp(raw) > 0.5 * raw.min()  # the raw per-view scales differ a lot ...
    assert np.all((w > 0.7) & (w < 1.4))  # ... the noise after the similarity does not


def test_per_view_noise_changes_little_where_every_view_is_alike():
    sim = SimulationConfig(num_views=4, num_points=256, noise_px=2.0, outlier_ratio=0.2)
    rng = np.random.default_rng(3)
    for _ in range(4):
        case = simulate_case(sim, rng)
        a = estimate_pose(case.obs, case.model_points, SolverConfig(per_view_noise=False))
        b = estimate_pose(case.obs, case.model_points, SolverConfig(per_view_noise=True))
        assert np.linalg.norm(a.T_world_obj[:3, 3] - b.T_world_obj[:3, 3]) < 0.3
        assert rotation_angle_deg(a.T_world_obj[:3, :3], b.T_world_obj[:3, :3]) < 0.3


@pytest.mark.parametrize("first", [True, False])
def test_round_setup_is_the_common_gate_with_or_without_view_weights(first):
    case = simulate_case(SimulationConfig(num_views=4, num_points=64, noise_px=2.0),
                         np.random.default_rng(0))
    obs, P, T = case.obs, case.model_points, case.T_world_obj
    e = model_point_errors(obs, P, T)
    off = SolverConfig(per_view_noise=False)
    a = round_setup(obs, P, T, off, first)
    assert np.array_equal(a.errors, e) and a.view_weights is None
    assert a.sigma_px == noise_scale(obs, P, T, off, e)
    assert (a.tau_px, a.f_scale_px) == stage3_scales(off, a.sigma_px, first)
    assert np.array_equal(a.observations, e < a.tau_px)
    b = round_setup(obs, P, T, SolverConfig(), first)
    assert np.array_equal(b.observations, a.observations) and b.f_scale_px == a.f_scale_px
    assert np.array_equal(b.view_weights,
                          view_noise_weights(obs, P, T, a.observations, SolverConfig()))
    fixed = round_setup(obs, P, T, SolverConfig(noise_adaptive=False), first)
    assert np.isnan(fixed.sigma_px) and fixed.view_weights is None
    tau1 = SolverConfig().tau1_px
    assert fixed.tau_px == (2 * tau1 if first else tau1)
