import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.geometry.camera import make_intrinsics, project_world_points
from dkpmv.geometry.transforms import invert_transform, make_transform, random_rotation
from dkpmv.geometry.triangulation import triangulate_multiview, triangulate_two_view


def _cameras(rng, V):
    Ts = []
    for _ in range(V):
        c = np.array([*rng.uniform(-250, 250, 2), rng.uniform(350, 600)])
        z = (rng.normal(0, 20, 3) - c)
        z /= np.linalg.norm(z)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        Ts.append(invert_transform(make_transform(np.stack([x, np.cross(z, x), z], 1), c)))
    K = np.stack([make_intrinsics(1083.1, 1080.0, 379.3, 509.4)] * V)
    return K, np.stack(Ts)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 8))
def test_noise_free_triangulation_is_exact(seed, V):
    rng = np.random.default_rng(seed)
    K, T = _cameras(rng, V)
    X = rng.uniform(-60, 60, (50, 3))
    uv, _ = project_world_points(X, K, T)
    two = triangulate_two_view(K[0], T[0], uv[0], K[1], T[1], uv[1])
    assert two.valid.all()
    np.testing.assert_allclose(two.points, X, atol=1e-6)
    mask = rng.random((V, 50)) < 0.7
    mask[:2] = True
    res = triangulate_multiview(K, T, uv, mask=mask, weights=rng.uniform(0.1, 1, (V, 50)))
    assert res.valid.all()
    np.testing.assert_allclose(res.points, X, atol=1e-6)


def test_two_view_batched_over_pairs():
    rng = np.random.default_rng(3)
    K, T = _cameras(rng, 4)
    X = rng.uniform(-60, 60, (20, 3))
    uv, _ = project_world_points(X, K, T)
    a, b = np.array([0, 1, 2]), np.array([1, 2, 3])
    res = triangulate_two_view(K[a], T[a], uv[a], K[b], T[b], uv[b])
    assert res.points.shape == (3, 20, 3)
    np.testing.assert_allclose(res.points, np.broadcast_to(X, (3, 20, 3)), atol=1e-6)


def test_masks_weights_and_invalid_points():
    rng = np.random.default_rng(4)
    K, T = _cameras(rng, 3)
    X = rng.uniform(-60, 60, (6, 3))
    uv, _ = project_world_points(X, K, T)
    uv[2, 0] += 80.0  # an outlier in view 2 for point 0 ...
    mask = np.ones((3, 6), bool)
    mask[2, 0] = False  # ... masked out: exact again
    mask[1:, 1] = False  # point 1: one view only -> invalid
    uv[:, 2] = np.nan  # point 2: not finite anywhere -> invalid
    res = triangulate_multiview(K, T, uv, mask=mask)
    assert res.valid.tolist() == [True, False, False, True, True, True]
    np.testing.assert_allclose(res.points[res.valid], X[res.valid], atol=1e-6)
    assert np.isnan(res.points[~res.valid]).all()
    # Zero weight acts like a mask.
    w = np.ones((3, 6))
    w[2, 0] = 0.0
    res_w = triangulate_multiview(K, T, uv, weights=w)
    np.testing.assert_allclose(res_w.points[0], X[0], atol=1e-6)


def test_parallel_rays_are_invalid():
    K = np.stack([make_intrinsics(1000, 1000, 320, 240)] * 2)
    T = np.stack([np.eye(4), np.eye(4)])
    x = np.array([[[300.0, 200.0]], [[300.0, 200.0]]])
    assert not triangulate_two_view(K[0], T[0], x[0], K[1], T[1], x[1]).valid.any()
    res = triangulate_multiview(K, T, x)  # one ray seen twice: a singular system
    assert not res.valid.any() and np.isnan(res.points).all()


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 8))
def test_multiview_is_invariant_to_the_world_frame(seed, V):
    """Moving the world by a rigid H (cameras T_cam_world H^-1) moves every noisy
    triangulated point by H: the solution does not depend on where the world origin is."""
    rng = np.random.default_rng(seed)
    K, T = _cameras(rng, V)
    X = rng.uniform(-60, 60, (40, 3))
    uv, _ = project_world_points(X, K, T)
    uv = uv + rng.normal(0, 1.5, uv.shape)
    mask = rng.random((V, 40)) < 0.8
    mask[:2] = True
    w = rng.uniform(0.1, 1, (V, 40))
    R = random_rotation(rng)
    H = make_transform(R, rng.uniform(-2000, 2000, 3))
    ref = triangulate_multiview(K, T, uv, mask=mask, weights=w)
    moved = triangulate_multiview(K, T @ invert_transform(H), uv, mask=mask, weights=w)
    assert (moved.valid == ref.valid).all()
    np.testing.assert_allclose(moved.points, ref.points @ R.T + H[:3, 3], atol=1e-6)


def test_shape_errors():
    rng = np.random.default_rng(5)
    K, T = _cameras(rng, 3)
    with pytest.raises(ValueError, match="x:"):
        triangulate_multiview(K, T, np.zeros((2, 5, 2)))
    with pytest.raises(ValueError, match="mask"):
        triangulate_multiview(K, T, np.zeros((3, 5, 2)), mask=np.ones((3, 4), bool))
    with pytest.raises(ValueError, match="weights"):
        triangulate_multiview(K, T, np.zeros((3, 5, 2)), weights=np.ones(5))
    with pytest.raises(ValueError, match="x_a, x_b"):
        triangulate_two_view(K[0], T[0], np.zeros((4, 2)), K[1], T[1], np.zeros((3, 2)))


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 6))
def test_summed_normal_matrices_are_the_multiview_dlt(seed, V):
    """The incremental building blocks (per-view normal matrices, summed, solved) give the
    points of :func:`triangulate_multiview`, with and without noise."""
    from dkpmv.geometry.triangulation import dlt_normal_matrices, solve_normal_equations

    rng = np.random.default_rng(seed)
    K, T = _cameras(rng, V)
    X = rng.uniform(-60, 60, (2, 20, 3))  # a leading batch of two point sets
    uv, _ = project_world_points(X, K, T)  # (2, V, 20, 2)
    vis = rng.random((2, V, 20)) < 0.8
    vis[..., :2, :] = True
    Q = sum(dlt_normal_matrices(K[v], T[v], uv[:, v], vis[:, v]) for v in range(V))
    np.testing.assert_allclose(solve_normal_equations(Q), X, atol=1e-6)
    # With noise the two solves (inhomogeneous here, preconditioned homogeneous there)
    # weigh the algebraic residuals differently; at small noise they agree to first order.
    noisy = uv + rng.normal(0, 0.01, uv.shape)
    Q = sum(dlt_normal_matrices(K[v], T[v], noisy[:, v], vis[:, v]) for v in range(V))
    for b in range(2):
        ref = triangulate_multiview(K, T, noisy[b], mask=vis[b])
        err = np.linalg.norm(ref.points - X[b], axis=-1)
        diff = np.linalg.norm(solve_normal_equations(Q[b]) - ref.points, axis=-1)
        assert np.all(diff <= 0.5 * err + 1e-3), (diff.max(), err.max())
