import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.pose import SolverConfig, estimate_pose
from dkpmv.pose.noise import chi_median, residual_scale, truncated_second_moment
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
    ("loss_on", "l2"), ("sampson", "cubed"),
])
def test_bad_noise_fields_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"SolverConfig.{field}"):
        SolverConfig(**{field: value})
    with pytest.raises(ValueError, match="sigma_max_px"):
        SolverConfig(sigma_min_px=5.0, sigma_max_px=2.0)
