import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.geometry.camera import make_intrinsics, project_world_points
from dkpmv.geometry.epipolar import fundamental_from_cameras, sampson_distance, skew
from dkpmv.geometry.transforms import invert_transform, make_transform


def _cameras(rng, V):
    """V cameras ~500 mm above the origin looking roughly down at it."""
    Ts = []
    for _ in range(V):
        c = np.array([*rng.uniform(-200, 200, 2), rng.uniform(350, 600)])
        z = -c / np.linalg.norm(c)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        Ts.append(invert_transform(make_transform(np.stack([x, np.cross(z, x), z], 1), c)))
    K = np.stack([make_intrinsics(1083.0, 1083.0, 640.0, 512.0)] * V)
    return K, np.stack(Ts)


def test_skew_is_cross_product():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 5, 3))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", skew(a), b), np.cross(a, b), atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_sampson_zero_for_true_correspondences(seed):
    rng = np.random.default_rng(seed)
    K, T = _cameras(rng, 2)
    X = rng.uniform(-50, 50, (40, 3))
    uv, _ = project_world_points(X, K, T)
    F = fundamental_from_cameras(K[0], T[0], K[1], T[1])
    d = sampson_distance(F, uv[0], uv[1])
    assert np.all(d < 1e-6)
    # A point moved 5 px off its epipolar line has a clearly positive distance.
    lines = np.concatenate([uv[0], np.ones((40, 1))], axis=1) @ F.T
    normal = lines[:, :2] / np.linalg.norm(lines[:, :2], axis=1, keepdims=True)
    assert np.all(sampson_distance(F, uv[0], uv[1] + 5.0 * normal) > 1.0)


def test_fundamental_batched_and_shape_errors():
    rng = np.random.default_rng(1)
    K, T = _cameras(rng, 3)
    F = fundamental_from_cameras(K[:2], T[:2], K[1:], T[1:])
    assert F.shape == (2, 3, 3)
    np.testing.assert_allclose(F[1], fundamental_from_cameras(K[1], T[1], K[2], T[2]))
    with pytest.raises(ValueError, match="K_a"):
        fundamental_from_cameras(np.eye(2), T[0], K[1], T[1])
    with pytest.raises(ValueError, match="x_a, x_b"):
        sampson_distance(F[0], np.zeros((4, 2)), np.zeros((5, 2)))


def test_pairwise_sampson_matches_the_elementwise_form():
    from dkpmv.geometry.epipolar import pairwise_sampson_distance

    rng = np.random.default_rng(3)
    F = rng.normal(size=(3, 3))
    xa = rng.uniform(0, 640, (4, 7, 2))
    xb = rng.uniform(0, 640, (5, 7, 2))
    D = pairwise_sampson_distance(F, xa, xb)
    ref = sampson_distance(F, np.broadcast_to(xa[:, None], (4, 5, 7, 2)),
                           np.broadcast_to(xb[None], (4, 5, 7, 2)))
    np.testing.assert_allclose(D, ref, rtol=1e-10)
    with pytest.raises(ValueError, match="x_a, x_b"):
        pairwise_sampson_distance(F, xa, xb[:, :3])
