import subprocess
import sys
import warnings

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from dkpmv.geometry.transforms import (
    invert_transform,
    make_transform,
    random_rotation,
    rotation_angle_deg,
)
from dkpmv.pose import MultiViewKeypoints, PoseEstimate, SolverConfig, estimate_pose
from dkpmv.pose.simulation import SimulationConfig, simulate_case


def _errors(T_est, T_gt):
    return (
        float(rotation_angle_deg(T_est[:3, :3], T_gt[:3, :3])),
        float(np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3])),
    )


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([2, 4, 8]), st.booleans())
def test_recovers_pose_without_noise(seed, V, refine):
    case = simulate_case(SimulationConfig(num_views=V, num_points=64, noise_px=0.0),
                         np.random.default_rng(seed))
    est = estimate_pose(case.obs, case.model_points, SolverConfig(refine=refine))
    assert est.success, est.message
    rot, trans = _errors(est.T_world_obj, case.T_world_obj)
    assert rot < 1e-3 and trans < 1e-3
    assert est.reprojection_rmse_px < 1e-3
    assert set(est.timings_ms) == {"stage1", "stage2", "stage3"}
    assert est.inliers.shape == (V, 64) and est.points_3d.shape == (64, 3)
    assert not est.inliers[~case.obs.visible].any()
    # the final pose's reprojection errors (the pipeline's solver-independent score)
    assert est.errors_px.shape == (V, 64)
    assert np.all(est.errors_px[case.obs.usable()] < 1e-3)
    assert np.all(np.isinf(est.errors_px[~case.obs.usable()]))


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_forty_percent_gross_outliers_stay_within_noise(seed):
    rng = np.random.default_rng(seed)
    sim = SimulationConfig(num_views=4, num_points=128, noise_px=0.5)
    clean = simulate_case(sim, np.random.default_rng(seed))
    sim.outlier_ratio = 0.4
    dirty = simulate_case(sim, np.random.default_rng(seed))  # same scene, same noise draw
    del rng
    e_clean = _errors(estimate_pose(clean.obs, clean.model_points).T_world_obj, clean.T_world_obj)
    est = estimate_pose(dirty.obs, dirty.model_points)
    assert est.success, est.message
    rot, trans = _errors(est.T_world_obj, dirty.T_world_obj)
    # Within the noise: the clean solution's error scale (0.5 px noise -> tenths of mm/deg),
    # widened for the 40 % fewer clean observations (sqrt(1 / 0.6) ~ 1.3x the spread).
    assert rot < max(3 * e_clean[0], 0.75) and trans < max(3 * e_clean[1], 1.0)
    # Most gross outliers are rejected.
    outlier = dirty.obs.visible & ~dirty.true_inliers
    assert est.inliers[outlier].mean() < 0.2


def test_structured_errors_and_weights():
    sim = SimulationConfig(num_views=4, num_points=128, structured_rot_deg=0.5,
                           structured_trans_mm=0.5, outlier_ratio=0.2, occlusion_prob=0.5)
    case = simulate_case(sim, np.random.default_rng(3))
    est = estimate_pose(case.obs, case.model_points)
    rot, trans = _errors(est.T_world_obj, case.T_world_obj)
    assert est.success and rot < 3 and trans < 3
    # Down-weighting the outliers (as a confidence would) does not hurt.
    w = np.where(case.true_inliers, 1.0, 0.05)
    obs_w = MultiViewKeypoints(case.obs.keypoints, case.obs.visible, case.obs.K,
                               case.obs.T_cam_world, weights=w)
    rot_w, trans_w = _errors(estimate_pose(obs_w, case.model_points).T_world_obj, case.T_world_obj)
    assert rot_w < 3 and trans_w < 3


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**32 - 1))
@example(6565125)  # LM stops 1.2e-5 mm apart in the two frames (world moved by ~1 m)
def test_equivariant_to_world_frame(seed):
    rng = np.random.default_rng(seed)
    case = simulate_case(SimulationConfig(num_views=4, num_points=96, outlier_ratio=0.2), rng)
    G = make_transform(random_rotation(rng), rng.uniform(-1000, 1000, 3))  # T_new_world
    obs = case.obs
    moved = MultiViewKeypoints(obs.keypoints, obs.visible, obs.K,
                               obs.T_cam_world @ invert_transform(G))
    a = estimate_pose(obs, case.model_points)
    b = estimate_pose(moved, case.model_points)
    # 1e-4 (mm, and rad-scale rotation entries): the optimiser's stopping tolerance, not
    # a geometric difference; the world frame moves by up to a metre
    np.testing.assert_allclose(b.T_world_obj, G @ a.T_world_obj, atol=1e-4)
    np.testing.assert_array_equal(a.inliers, b.inliers)


def test_deterministic_under_seed():
    case = simulate_case(SimulationConfig(num_views=8, outlier_ratio=0.3, occlusion_prob=0.5),
                         np.random.default_rng(11))
    a = estimate_pose(case.obs, case.model_points, SolverConfig(seed=5))
    b = estimate_pose(case.obs, case.model_points, SolverConfig(seed=5))
    np.testing.assert_array_equal(a.T_world_obj, b.T_world_obj)
    np.testing.assert_array_equal(a.inliers, b.inliers)


def test_many_views_sample_pairs():
    case = simulate_case(SimulationConfig(num_views=12, num_points=64, outlier_ratio=0.2),
                         np.random.default_rng(2))
    est = estimate_pose(case.obs, case.model_points, SolverConfig(max_view_pairs=10))
    rot, trans = _errors(est.T_world_obj, case.T_world_obj)
    assert est.success and rot < 1 and trans < 1


@pytest.mark.parametrize("loss", ["linear", "huber", "soft_l1", "cauchy"])
def test_losses_and_paper_score(loss):
    case = simulate_case(SimulationConfig(num_views=4, num_points=64), np.random.default_rng(1))
    for score in ("paper", "msac"):
        est = estimate_pose(case.obs, case.model_points, SolverConfig(loss=loss, pair_score=score))
        rot, trans = _errors(est.T_world_obj, case.T_world_obj)
        assert est.success and rot < 1 and trans < 1


# --- bad input ---------------------------------------------------------------------------

def _obs(V=3, N=10):
    case = simulate_case(SimulationConfig(num_views=V, num_points=N, noise_px=0.0),
                         np.random.default_rng(0))
    return case


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("keypoints", np.zeros((3, 10)), "keypoints"),
        ("keypoints", np.zeros((3, 10, 2), dtype=object), "keypoints"),
        ("visible", np.ones((3, 10)), "visible"),
        ("visible", np.ones((3, 9), bool), "visible"),
        ("K", np.zeros((2, 3, 3)), "K"),
        ("K", np.zeros((3, 3, 3)), "K"),
        ("T_cam_world", np.zeros((3, 3, 4)), "T_cam_world"),
        ("T_cam_world", np.full((3, 4, 4), np.nan), "T_cam_world"),
        ("weights", np.ones((3, 9)), "weights"),
        ("weights", -np.ones((3, 10)), "weights"),
        ("weights", np.full((3, 10), np.nan), "weights"),
    ],
)
def test_bad_observations_raise(field, value, match):
    o = _obs().obs
    kwargs = dict(keypoints=o.keypoints, visible=o.visible, K=o.K, T_cam_world=o.T_cam_world)
    kwargs[field] = value
    with pytest.raises(ValueError, match=match):
        MultiViewKeypoints(**kwargs)


def test_bad_model_points_and_config_raise():
    case = _obs()
    with pytest.raises(ValueError, match="model_points"):
        estimate_pose(case.obs, np.zeros((9, 3)))
    with pytest.raises(ValueError, match="model_points"):
        estimate_pose(case.obs, np.full((10, 3), np.inf))
    with pytest.raises(ValueError, match="obs"):
        estimate_pose(case.obs.keypoints, case.model_points)
    with pytest.raises(ValueError, match="loss"):
        SolverConfig(loss="l2")
    with pytest.raises(ValueError, match="tau1_px"):
        SolverConfig(tau1_px=0)
    with pytest.raises(ValueError, match="pair_score"):
        SolverConfig(pair_score="best")


def _failure_cases():
    case = _obs(V=3, N=10)
    o = case.obs
    kp_nan = o.keypoints.copy()
    kp_nan[1:] = np.nan  # only one view has finite keypoints
    vis_one_view = np.zeros_like(o.visible)
    vis_one_view[0] = True
    vis_two_points = np.zeros_like(o.visible)
    vis_two_points[:, :2] = True
    kp_inf = o.keypoints.copy()
    kp_inf[:, 2:] = np.inf
    return case, [
        MultiViewKeypoints(kp_nan, o.visible, o.K, o.T_cam_world),
        MultiViewKeypoints(o.keypoints, vis_one_view, o.K, o.T_cam_world),
        MultiViewKeypoints(o.keypoints, vis_two_points, o.K, o.T_cam_world),
        MultiViewKeypoints(kp_inf, o.visible, o.K, o.T_cam_world),
        MultiViewKeypoints(o.keypoints, o.visible, o.K, o.T_cam_world, weights=np.zeros((3, 10))),
        MultiViewKeypoints(o.keypoints[:1], o.visible[:1], o.K[:1], o.T_cam_world[:1]),
    ]


def test_degenerate_inputs_fail_cleanly_without_warnings():
    case, bad = _failure_cases()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for obs in bad:
            est = estimate_pose(obs, case.model_points)
            assert isinstance(est, PoseEstimate)
            assert not est.success and est.message
            assert np.isnan(est.T_world_obj).all()
            assert est.inliers.shape == obs.visible.shape and not est.inliers.any()


def test_nan_keypoints_count_as_not_visible():
    case = simulate_case(SimulationConfig(num_views=4, num_points=64, noise_px=0.0),
                         np.random.default_rng(4))
    kp = case.obs.keypoints.copy()
    kp[0, :20] = np.nan
    obs = MultiViewKeypoints(kp, case.obs.visible, case.obs.K, case.obs.T_cam_world)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        est = estimate_pose(obs, case.model_points)
    assert est.success and not est.inliers[0, :20].any()
    rot, trans = _errors(est.T_world_obj, case.T_world_obj)
    assert rot < 1e-3 and trans < 1e-3


def test_imports_without_torch():
    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'torch' or name.startswith('torch.'):\n"
        "            raise ImportError('torch is blocked')\n"
        "sys.meta_path.insert(0, Block())\n"
        "from dkpmv.pose import MultiViewKeypoints, SolverConfig, estimate_pose, PoseEstimate\n"
        "import dkpmv.geometry.triangulation, dkpmv.pose.simulation\n"
        "assert 'torch' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("s1, s2, complete", [(0, 0, 0), (2, 3, 2), (1, 1, 3)])
def test_refit_and_completion_options(s1, s2, complete):
    case = simulate_case(SimulationConfig(num_views=4, num_points=64, outlier_ratio=0.2),
                         np.random.default_rng(6))
    cfg = SolverConfig(stage1_refits=s1, stage2_refits=s2, stage1_complete_views=complete,
                       refine_coarse_steps=0 if s1 else 2)
    est = estimate_pose(case.obs, case.model_points, cfg)
    rot, trans = _errors(est.T_world_obj, case.T_world_obj)
    assert est.success and rot < 1 and trans < 1
    ok = ~np.isnan(est.points_3d[:, 0])
    X = case.model_points @ case.T_world_obj[:3, :3].T + case.T_world_obj[:3, 3]
    assert np.median(np.linalg.norm(est.points_3d[ok] - X[ok], axis=1)) < 2.0


@pytest.mark.parametrize("kind", ["scale", "shear", "last_row"])
def test_non_rigid_extrinsics_are_rejected_naming_the_view(kind):
    o = _obs(V=3, N=10).obs
    T = o.T_cam_world.copy()
    if kind == "scale":
        T[1, :3, :3] *= 1.05
    elif kind == "shear":
        T[1, :3, :3] = T[1, :3, :3] @ np.array([[1, 0.1, 0], [0, 1, 0], [0, 0, 1]])
    else:
        T[1, 3] = [0.0, 0.0, 0.0, 2.0]
    with pytest.raises(ValueError, match=r"T_cam_world\[view=1\]"):
        MultiViewKeypoints(o.keypoints, o.visible, o.K, T)
    # Extrinsics stored with a few decimals are still accepted.
    MultiViewKeypoints(o.keypoints, o.visible, o.K, np.round(o.T_cam_world, 6))


def test_paper_pair_score_is_eq22_over_all_pairs():
    from dkpmv.pose.stage1 import _pair_scores

    err = np.array([[[1.0, 2.0, 30.0, np.inf]]])  # one pair, one judging view, 4 points
    pairs = np.array([[0, 1]])
    tau = 8.0
    assert _pair_scores(err.copy(), pairs, tau, "paper", True)[0] == pytest.approx(2 / 34)
    assert _pair_scores(err.copy(), pairs, tau, "paper_inliers", True)[0] == pytest.approx(2 / 4)
    msac = _pair_scores(err.copy(), pairs, tau, "msac", True)[0]
    assert msac == pytest.approx((1 - 1 / 64) + (1 - 4 / 64))
