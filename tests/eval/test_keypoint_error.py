"""Symmetry-aware keypoint error on test views (dkpmv/eval/keypoint_error.py)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dkpmv.eval.keypoint_error import (
    detection_keypoint_errors,
    keypoint_error_summary,
    symmetric_keypoint_errors,
)
from dkpmv.geometry.camera import project_points
from dkpmv.geometry.transforms import make_transform, random_rotation
from dkpmv.objects.symmetry import rotation_symmetries

K = np.array([[600.0, 0, 320], [0, 600.0, 256], [0, 0, 1]])


def _scene(rng, n_obj=3, n_views=2, n_kp=12):
    P = rng.uniform(-20, 20, (n_kp, 3))
    T_world_obj = np.stack([make_transform(random_rotation(rng), rng.uniform(-40, 40, 3))
                            for _ in range(n_obj)])
    tilt = Rotation.from_rotvec(rng.normal(0, 0.2, (n_views, 3))).as_matrix()
    T_cam_world = np.stack([make_transform(R, np.array([0.0, 0.0, 500.0])) for R in tilt])
    return P, T_world_obj, T_cam_world


def _project(T_cam_obj, P):
    x = np.einsum("ij,nj->ni", T_cam_obj[:3, :3], P) + T_cam_obj[:3, 3]
    return project_points(K, x)[0]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), shift=st.floats(0.0, 5.0))
def test_recovers_a_known_shift_and_ignores_the_symmetry_element(seed, shift):
    rng = np.random.default_rng(seed)
    P, T_wo, T_cw = _scene(rng)
    G = rotation_symmetries(4)  # (4, 4, 4) about z, identity first
    kps, vis, ids = [], [], []
    for v in range(len(T_cw)):
        # each detection labelled with its own group element (a SAT network's output)
        per = [_project(T_cw[v] @ T_wo[g] @ G[(g + v) % 4], P) + [shift, 0.0]
               for g in range(len(T_wo))]
        kps.append(np.stack(per))
        vis.append(np.ones((len(T_wo), len(P)), bool))
        ids.append(np.arange(len(T_wo)))
    err = symmetric_keypoint_errors(kps, vis, ids, np.stack([K] * len(T_cw)), T_cw, T_wo, P, G)
    assert err.shape == (len(T_cw) * len(T_wo) * len(P),)
    assert np.allclose(err, shift, atol=1e-6)


def test_without_the_group_a_relabelled_detection_is_wrong():
    rng = np.random.default_rng(1)
    P, T_wo, T_cw = _scene(rng, n_obj=1, n_views=1)
    G = rotation_symmetries(4)
    kp = _project(T_cw[0] @ T_wo[0] @ G[1], P)[None]
    args = ([kp], [np.ones((1, len(P)), bool)], [np.array([0])], K[None], T_cw, T_wo, P)
    assert np.median(symmetric_keypoint_errors(*args)) > 5.0
    assert np.allclose(symmetric_keypoint_errors(*args, G), 0.0, atol=1e-6)


def test_skips_detections_without_ground_truth_and_invisible_keypoints():
    rng = np.random.default_rng(2)
    P, T_wo, T_cw = _scene(rng, n_obj=2, n_views=1)
    kp = np.stack([_project(T_cw[0] @ T_wo[g], P) for g in range(2)])
    vis = np.ones((2, len(P)), bool)
    vis[0, :5] = False
    err = symmetric_keypoint_errors([kp], [vis], [np.array([0, -1])], K[None], T_cw, T_wo, P)
    assert err.shape == (len(P) - 5,) and np.allclose(err, 0.0, atol=1e-6)
    empty = symmetric_keypoint_errors([kp], [vis], [np.array([-1, -1])], K[None], T_cw, T_wo, P)
    assert empty.shape == (0,)
    assert np.isnan(keypoint_error_summary(empty)["median"])


def test_summary_and_shape_errors():
    s = keypoint_error_summary(np.array([1.0, 2.0, 3.0, 20.0]))
    assert s["median"] == 2.5 and s["over_10px"] == 0.25 and s["count"] == 4
    with pytest.raises(ValueError, match="keypoints_3d"):
        symmetric_keypoint_errors([], [], [], K[None], np.eye(4)[None], np.eye(4)[None],
                                  np.zeros((3, 2)))
    with pytest.raises(ValueError, match="one entry per view"):
        symmetric_keypoint_errors([np.zeros((0, 3, 2))], [], [], K[None], np.eye(4)[None],
                                  np.eye(4)[None], np.zeros((3, 3)))


def test_per_detection_errors_return_the_element_and_its_labels():
    """Each detection labelled with its own element: that element is found, its labels are
    the projections under T_cam_obj @ S, and the flat function returns the same numbers."""
    rng = np.random.default_rng(4)
    P, T_wo, T_cw = _scene(rng, n_obj=4, n_views=1)
    G = rotation_symmetries(4)
    T = T_cw[0] @ T_wo  # (I, 4, 4)
    elements = np.array([0, 1, 2, 3])
    kp = np.stack([_project(T[i] @ G[e], P) for i, e in enumerate(elements)])
    kp[:, :, 1] += 2.0  # a known 2 px error
    vis = np.ones(kp.shape[:2], bool)
    vis[2, ::3] = False
    res = detection_keypoint_errors(kp, vis, T, K, P, G)
    assert res.errors.shape == vis.shape and res.labels.shape == kp.shape
    assert np.array_equal(res.element, elements)
    assert np.allclose(res.labels, kp - [0.0, 2.0], atol=1e-6)
    assert np.allclose(res.errors[vis], 2.0, atol=1e-6) and np.all(np.isnan(res.errors[~vis]))
    flat = symmetric_keypoint_errors([kp], [vis], [np.arange(4)], K[None], T_cw, T_wo, P, G)
    assert np.allclose(flat, res.scored())
    # per-detection intrinsics give the same answer as the shared one
    per_k = detection_keypoint_errors(kp, vis, T, np.repeat(K[None], 4, 0), P, G)
    assert np.allclose(per_k.errors, res.errors, equal_nan=True)


def test_per_detection_errors_without_scored_keypoints_and_bad_shapes():
    rng = np.random.default_rng(5)
    P, T_wo, T_cw = _scene(rng, n_obj=1, n_views=1)
    T = T_cw[0] @ T_wo
    kp = _project(T[0], P)[None]
    res = detection_keypoint_errors(kp, np.zeros((1, len(P)), bool), T, K, P)
    assert res.element.tolist() == [0] and np.all(np.isnan(res.errors))
    assert res.scored().shape == (0,) and np.all(np.isfinite(res.labels))
    with pytest.raises(ValueError, match="keypoints, visible, T_cam_obj"):
        detection_keypoint_errors(kp[:, :3], np.ones((1, 3), bool), T, K, P)
    with pytest.raises(ValueError, match="K: expected"):
        detection_keypoint_errors(kp, np.ones((1, len(P)), bool), T, np.eye(3)[None, :2], P)
    with pytest.raises(ValueError, match="symmetries"):
        detection_keypoint_errors(kp, np.ones((1, len(P)), bool), T, K, P, np.eye(3)[None])
