"""Symmetry-aware fusion: per-view SAT-canonical keypoints of a k-fold symmetric part."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shipped_solvers import SHIPPED_SOLVERS, shipped_solver

from dkpmv.geometry.transforms import (
    invert_transform,
    make_transform,
    random_rotation,
    rotation_angle_deg,
)
from dkpmv.pose import MultiViewKeypoints, SolverConfig, estimate_pose
from dkpmv.pose.refine import refine_pose
from dkpmv.pose.simulation import SimulationConfig, part_symmetries, simulate_case
from dkpmv.pose.stage1 import reprojection_errors
from dkpmv.pose.symmetry import (
    resolve_view_symmetries,
    symmetric_model_points,
    transform_model_points,
)


def _sym_errors(T_est, T_gt, G):
    """Rotation (deg) and translation (mm) errors, minimum over the symmetry group."""
    rot = [float(rotation_angle_deg((T_est @ S)[:3, :3], T_gt[:3, :3])) for S in G]
    m = int(np.argmin(rot))
    return rot[m], float(np.linalg.norm((T_est @ G[m])[:3, 3] - T_gt[:3, 3]))


def _canonical_index(R_cam_obj, G):
    """SAT element of each view, recomputed here: argmax_S trace(R_cam_obj · R_S)."""
    return np.array([int(np.argmax([np.trace(R @ S[:3, :3]) for S in G])) for R in R_cam_obj])


def _case(seed, V=4, k=6, N=96, **kw):
    case = simulate_case(SimulationConfig(num_views=V, num_points=N, symmetry_order=k, **kw),
                         np.random.default_rng(seed))
    R_cam_obj = case.obs.T_cam_world[:, :3, :3] @ case.T_world_obj[:3, :3]
    np.testing.assert_array_equal(case.view_symmetries,
                                  _canonical_index(R_cam_obj, case.symmetries))
    return case


def _has_consistent_pair(case):
    """Some two views share their SAT element (stage 1 needs such a pair)."""
    vs = case.view_symmetries[case.obs.usable().sum(axis=1) >= 3]
    return len(np.unique(vs)) < len(vs)


def _check_view_symmetries(est, case):
    """Each used view's resolved element is its true one, relative to the returned pose."""
    G = case.symmetries
    for v, m in enumerate(est.view_symmetries):
        if m < 0:
            assert not est.inliers[v].any()
            continue
        A = est.T_world_obj @ G[m]
        B = case.T_world_obj @ G[case.view_symmetries[v]]
        # Elements are >= 60 degrees apart: within 10 degrees is the right one.
        assert rotation_angle_deg(A[:3, :3], B[:3, :3]) < 10.0


def test_simulated_labels_are_per_view_canonical():
    case = _case(0, V=8, noise_px=0.0)
    assert len(np.unique(case.view_symmetries)) > 1  # the views really disagree
    G = case.symmetries
    np.testing.assert_allclose(G[1] @ G[1] @ G[1] @ G[1] @ G[1] @ G[1], np.eye(4), atol=1e-12)
    # Noise-free keypoints are the projections of each view's own S_v p_n.
    X = transform_model_points(case.view_model_points, case.T_world_obj)
    for v in range(case.obs.num_views):
        e = reprojection_errors(case.obs.K[v:v + 1], case.obs.T_cam_world[v:v + 1], X[v],
                                case.obs.keypoints[v:v + 1], case.obs.visible[v:v + 1])
        assert np.all(e[np.isfinite(e)] < 1e-6)


@pytest.mark.parametrize("refine", [True, False])
@pytest.mark.parametrize("V, k", [(4, 4), (4, 6), (8, 6)])
@pytest.mark.parametrize("seed", range(4))
def test_recovers_pose_up_to_symmetry_without_noise(seed, V, k, refine):
    case = _case(seed, V=V, k=k, noise_px=0.0)
    if not _has_consistent_pair(case):
        return  # no two views share an element: nothing to triangulate (see the docs)
    est = estimate_pose(case.obs, case.model_points, SolverConfig(refine=refine),
                        symmetries=case.symmetries)
    assert est.success, est.message
    rot, trans = _sym_errors(est.T_world_obj, case.T_world_obj, case.symmetries)
    assert rot < 1e-3 and trans < 1e-3
    assert est.reprojection_rmse_px < 1e-3
    assert est.view_symmetries.shape == (V,) and est.view_symmetries.dtype.kind == "i"
    _check_view_symmetries(est, case)
    # Inliers w.r.t. the per-view model points: every visible keypoint.
    np.testing.assert_array_equal(est.inliers, case.obs.usable())


def test_noise_and_outliers_within_noise_and_without_symmetries_worse():
    n_sym = n_plain = cases = 0
    for seed in range(12):
        case = _case(seed, V=4, N=128, noise_px=1.0, outlier_ratio=0.3, dropout=0.2)
        if not _has_consistent_pair(case) or len(np.unique(case.view_symmetries)) == 1:
            continue
        cases += 1
        oracle = refine_pose(case.obs, case.view_model_points, case.T_world_obj,
                             SolverConfig(loss="linear"), observations=case.true_inliers)
        e_ref = _sym_errors(oracle.T_world_obj, case.T_world_obj, case.symmetries)
        est = estimate_pose(case.obs, case.model_points, symmetries=case.symmetries)
        assert est.success, est.message
        rot, trans = _sym_errors(est.T_world_obj, case.T_world_obj, case.symmetries)
        assert rot < max(3 * e_ref[0], 0.5) and trans < max(3 * e_ref[1], 1.0)
        _check_view_symmetries(est, case)
        outlier = case.obs.visible & ~case.true_inliers
        assert est.inliers[outlier].mean() < 0.2
        assert est.inliers[case.true_inliers].mean() > 0.9
        n_sym += est.inliers[case.true_inliers].sum()
        plain = estimate_pose(case.obs, case.model_points)
        assert plain.view_symmetries is None
        n_plain += plain.inliers[case.true_inliers].sum()
    assert cases >= 5
    # Without the group, views with another element are outliers: far fewer inliers.
    assert n_plain < 0.8 * n_sym


def test_resolution_matches_brute_force_and_respects_weights():
    case = _case(3, V=8, N=128, noise_px=1.0, outlier_ratio=0.3)
    G = part_symmetries(12)  # a larger group than the part's (a superset of it)
    Q = symmetric_model_points(case.model_points, G)
    idx, score = resolve_view_symmetries(case.obs, Q, case.T_world_obj, 8.0, max_per_view=None)
    X = transform_model_points(Q, case.T_world_obj)
    e = reprojection_errors(case.obs.K, case.obs.T_cam_world, X, case.obs.keypoints,
                            case.obs.usable())  # (M, V, N)
    ref = np.where(e < 8.0, 1 - (e / 8.0) ** 2, 0.0).sum(axis=2).T
    np.testing.assert_allclose(score, ref, atol=1e-9)
    np.testing.assert_array_equal(G[idx][:, :3, :3],
                                  case.symmetries[case.view_symmetries][:, :3, :3])
    # The default subset decides the same; zero weights remove a view (-1).
    w = np.ones(case.obs.visible.shape)
    w[2] = 0.0
    obs_w = MultiViewKeypoints(case.obs.keypoints, case.obs.visible, case.obs.K,
                               case.obs.T_cam_world, weights=w)
    idx_w, _ = resolve_view_symmetries(obs_w, Q, case.T_world_obj, 8.0)
    assert idx_w[2] == -1
    np.testing.assert_array_equal(np.delete(idx_w, 2), np.delete(idx, 2))


def test_bad_shapes_name_the_argument():
    case = _case(0, V=3, N=24)
    with pytest.raises(ValueError, match="model_points"):
        refine_pose(case.obs, np.zeros((2, 24, 3)), case.T_world_obj, SolverConfig())
    with pytest.raises(ValueError, match="model_points"):
        refine_pose(case.obs, np.zeros((3, 23, 3)), case.T_world_obj, SolverConfig())
    with pytest.raises(ValueError, match="model_points"):
        estimate_pose(case.obs, case.view_model_points)  # the solver takes (N, 3)
    for bad in (np.eye(4), np.zeros((2, 3, 4)), np.full((2, 4, 4), np.nan),
                2 * np.tile(np.eye(4), (2, 1, 1))):
        with pytest.raises(ValueError, match="symmetries"):
            estimate_pose(case.obs, case.model_points, symmetries=bad)


@settings(max_examples=6, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_equivariant_to_world_frame_with_symmetries(seed):
    rng = np.random.default_rng(seed)
    case = _case(seed, V=8, noise_px=1.0, outlier_ratio=0.2)
    W = make_transform(random_rotation(rng), rng.uniform(-1000, 1000, 3))  # T_new_world
    obs = case.obs
    moved = MultiViewKeypoints(obs.keypoints, obs.visible, obs.K,
                               obs.T_cam_world @ invert_transform(W))
    a = estimate_pose(obs, case.model_points, symmetries=case.symmetries)
    b = estimate_pose(moved, case.model_points, symmetries=case.symmetries)
    np.testing.assert_allclose(b.T_world_obj, W @ a.T_world_obj, atol=1e-5)
    np.testing.assert_array_equal(a.inliers, b.inliers)
    np.testing.assert_array_equal(a.view_symmetries, b.view_symmetries)


def test_trivial_group_is_the_plain_solver():
    case = simulate_case(SimulationConfig(num_views=4, num_points=64, outlier_ratio=0.2),
                         np.random.default_rng(1))
    a = estimate_pose(case.obs, case.model_points)
    b = estimate_pose(case.obs, case.model_points, symmetries=np.eye(4)[None])
    np.testing.assert_array_equal(a.T_world_obj, b.T_world_obj)
    assert a.view_symmetries is None and set(b.view_symmetries) <= {0, -1}


@pytest.mark.parametrize("name", SHIPPED_SOLVERS)
def test_every_solver_takes_symmetries(name):
    if name.startswith("min3p"):
        pytest.importorskip("poselib")
    if name.startswith("pnp"):
        pytest.importorskip("cv2")
    case = _case(2, V=6, N=96, noise_px=1.0, outlier_ratio=0.2)
    assert _has_consistent_pair(case) and len(np.unique(case.view_symmetries)) > 1
    est = shipped_solver(name).estimate(case.obs, case.model_points, symmetries=case.symmetries)
    assert est.success, est.message
    rot, trans = _sym_errors(est.T_world_obj, case.T_world_obj, case.symmetries)
    tol = 3.0 if name in ("dkpmv_no_refine", "min3p", "min3p_plain", "pnp_fusion") else 1.5
    assert rot < tol and trans < tol
    _check_view_symmetries(est, case)
    assert est.inliers[case.true_inliers].mean() > 0.9


def test_no_two_views_share_an_element_relabelled_hypothesis():
    """4 views, 6 elements, all different: no view pair triangulates; the relabelled-views
    hypothesis still finds the pose. Without it the solver with the common noise scale does
    not (the per-view noise weights, the default, recover these cases on their own: a view
    resolved to a wrong element is not a 2D similarity of the right one, so it weighs
    less)."""
    found = plain_ok = 0
    for seed in range(40):
        case = _case(seed, V=4, k=6, N=128, noise_px=0.5)
        if _has_consistent_pair(case) or (case.obs.usable().sum(axis=1) < 3).any():
            continue
        found += 1
        est = estimate_pose(case.obs, case.model_points, symmetries=case.symmetries)
        rot, trans = _sym_errors(est.T_world_obj, case.T_world_obj, case.symmetries)
        assert est.success and rot < 0.5 and trans < 0.5
        _check_view_symmetries(est, case)
        off = estimate_pose(case.obs, case.model_points,
                            SolverConfig(symmetry_relabel=False, per_view_noise=False),
                            symmetries=case.symmetries)
        plain = estimate_pose(case.obs, case.model_points, SolverConfig(symmetry_relabel=False),
                              symmetries=case.symmetries)
        assert plain.success
        r_off, t_off = _sym_errors(off.T_world_obj, case.T_world_obj, case.symmetries)
        plain_ok += r_off < 0.5 and t_off < 0.5
        if found == 4:
            break
    assert found == 4 and plain_ok < found


@pytest.mark.parametrize("sampson", ["distance", "squared"])
def test_relabelling_with_either_sampson_form(sampson):
    from dkpmv.pose.symmetry import relabel_to_reference

    for seed in range(40):
        case = _case(seed, V=4, k=6, N=128, noise_px=0.5)
        if not _has_consistent_pair(case) and (case.obs.usable().sum(axis=1) >= 3).all():
            break
    sub = relabel_to_reference(case.obs, case.model_points, case.symmetries, 8.0, 2.0,
                               sampson=sampson)
    assert sub is not None
    est = estimate_pose(case.obs, case.model_points, SolverConfig(sampson=sampson),
                        symmetries=case.symmetries)
    rot, trans = _sym_errors(est.T_world_obj, case.T_world_obj, case.symmetries)
    assert est.success and rot < 1.5 and trans < 1.5


def test_project_symmetric_points_projects_every_element_of_every_pose():
    from dkpmv.geometry.camera import make_intrinsics, project_points
    from dkpmv.pose.symmetry import project_symmetric_points

    rng = np.random.default_rng(0)
    P = rng.normal(0, 20, (7, 3))
    G = part_symmetries(4)
    T = np.stack([make_transform(random_rotation(rng), np.array([0.0, 0.0, z]))
                  for z in (400.0, -400.0)])
    K = np.stack([make_intrinsics(900, 910, 320, 240), make_intrinsics(800, 800, 300, 200)])
    uv, depth = project_symmetric_points(P, G, T, K)
    assert uv.shape == (2, len(G), 7, 2) and depth.shape == (2, len(G), 7)
    for b in range(2):
        for m in range(len(G)):
            T_bm = T[b] @ G[m]
            ref, z = project_points(K[b], P @ T_bm[:3, :3].T + T_bm[:3, 3])
            np.testing.assert_allclose(uv[b, m], ref, atol=1e-9)
            np.testing.assert_allclose(depth[b, m], z, atol=1e-9)
    assert np.isnan(uv[1]).all() and np.isfinite(uv[0]).all()  # the second pose is behind
