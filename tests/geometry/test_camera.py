"""The one world -> pixel projection (dkpmv.geometry.camera): batched vs single, per-view
vs shared points, agreement with the camera-frame projection, shape errors."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.geometry.camera import make_intrinsics, project_points, project_world_points
from dkpmv.geometry.transforms import make_transform, random_rotation, transform_points


def _views(rng, V):
    K = np.stack([make_intrinsics(*rng.uniform(800, 1200, 2), *rng.uniform(300, 600, 2))
                  for _ in range(V)])
    K[:, 0, 1] = rng.uniform(-2, 2, V)  # a skew, so every entry of K counts
    T = make_transform(random_rotation(rng, V), rng.uniform(-50, 50, (V, 3)) + [0, 0, 600])
    return K, T


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 5), st.integers(1, 3))
def test_batched_shared_and_per_view_agree_with_single_view_camera_frame(seed, V, B):
    rng = np.random.default_rng(seed)
    K, T = _views(rng, V)
    X = rng.uniform(-80, 80, (B, 7, 3))
    uv, z = project_world_points(X, K, T)
    assert uv.shape == (B, V, 7, 2) and z.shape == (B, V, 7)
    for b in range(B):
        for v in range(V):
            ref, zr = project_points(K[v], transform_points(T[v], X[b]))
            np.testing.assert_allclose(uv[b, v], ref, rtol=1e-10, atol=1e-8)
            np.testing.assert_allclose(z[b, v], zr, rtol=1e-12, atol=1e-9)
    Xv = rng.uniform(-80, 80, (B, V, 7, 3))
    uvp, zp = project_world_points(Xv, K, T, per_view=True)
    for v in range(V):
        one, zo = project_world_points(Xv[:, v], K[v:v + 1], T[v:v + 1])
        np.testing.assert_allclose(uvp[:, v], one[:, 0], rtol=1e-10, atol=1e-8)
        np.testing.assert_allclose(zp[:, v], zo[:, 0], rtol=1e-12, atol=1e-9)


def test_points_behind_or_unknown_get_nan_pixels():
    K = make_intrinsics(1000, 1000, 320, 240)[None]
    X = np.array([[0.0, 0.0, 500.0], [0.0, 0.0, -500.0], [np.nan, 0.0, 1.0], [1.0, 2.0, 0.0]])
    uv, z = project_world_points(X, K, np.eye(4)[None])
    np.testing.assert_allclose(uv[0, 0], [320, 240])
    assert np.isnan(uv[0, 1:]).all() and z[0, 1] == -500.0


def test_shape_errors_name_the_argument():
    K, T = make_intrinsics(1, 1, 0, 0)[None], np.eye(4)[None]
    with pytest.raises(ValueError, match="x_world"):
        project_world_points(np.zeros((4, 2)), K, T)
    with pytest.raises(ValueError, match="per_view"):
        project_world_points(np.zeros((2, 4, 3)), K, T, per_view=True)
    with pytest.raises(ValueError, match="K and T_cam_world"):
        project_world_points(np.zeros((4, 3)), np.stack([K[0]] * 2), T)
    with pytest.raises(ValueError, match="x_cam"):
        project_points(K[0], np.zeros((4, 2)))
