import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import pdist

from dkpmv.geometry.sampling import (
    farthest_point_sampling,
    orbit_farthest_point_sampling,
    sample_surface_points,
    triangle_areas,
)

# Unit cube [0, 1]^3 as 12 triangles.
_CUBE_V = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
_CUBE_F = np.array([
    [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
    [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],
])


def test_fps_picks_extremes_on_a_line():
    pts = np.zeros((11, 3))
    pts[:, 0] = np.arange(11.0)
    idx = farthest_point_sampling(pts, 3, start_index=5)
    assert idx[0] == 5
    assert set(idx[1:]) == {0, 10}


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(2, 60))
def test_fps_unique_prefix_and_spread(seed, n):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(400, 3))
    idx = farthest_point_sampling(pts, n)
    assert idx.shape == (n,) and idx.dtype == np.int64
    assert len(np.unique(idx)) == n
    # Greedy FPS: the first k of n are the k-point result.
    k = max(1, n // 2)
    np.testing.assert_array_equal(farthest_point_sampling(pts, k), idx[:k])
    # Each newly added point is the farthest from the set selected before it, so the
    # minimum pairwise distance among the selection equals the last covering radius and
    # every point lies within it of the selection.
    d_sel = pdist(pts[idx]).min()
    cover = np.sqrt(((pts[:, None] - pts[idx][None]) ** 2).sum(-1)).min(1).max()
    assert cover <= d_sel + 1e-9


def test_fps_spreads_more_than_random_subsets():
    rng = np.random.default_rng(0)
    pts = rng.uniform(size=(3000, 3))
    n = 64
    d_fps = pdist(pts[farthest_point_sampling(pts, n)]).min()
    d_rand = [pdist(pts[rng.choice(3000, n, replace=False)]).min() for _ in range(20)]
    assert d_fps > max(d_rand)


def test_fps_argument_errors():
    pts = np.zeros((5, 3))
    with pytest.raises(ValueError, match="points"):
        farthest_point_sampling(np.zeros((5, 2)), 2)
    with pytest.raises(ValueError, match="n"):
        farthest_point_sampling(pts, 6)
    with pytest.raises(ValueError, match="start_index"):
        farthest_point_sampling(pts, 2, start_index=5)


def test_surface_samples_lie_on_the_cube_and_are_area_uniform():
    rng = np.random.default_rng(1)
    pts, face = sample_surface_points(_CUBE_V, _CUBE_F, 60000, rng)
    assert pts.shape == (60000, 3) and face.shape == (60000,)
    # On the surface: inside the cube with one coordinate at 0 or 1.
    assert pts.min() >= -1e-12 and pts.max() <= 1 + 1e-12
    on_face = np.minimum(pts, 1 - pts).min(axis=1)
    assert on_face.max() < 1e-12
    # Area-uniform: every cube face (2 triangles) gets ~1/6 of the points; within each
    # face the points are uniform (quadrant counts ~1/4).
    counts = np.bincount(face // 2, minlength=6) / 60000
    np.testing.assert_allclose(counts, 1 / 6, atol=0.01)
    top = pts[pts[:, 2] > 1 - 1e-9]
    quad = np.bincount((top[:, 0] > 0.5) * 2 + (top[:, 1] > 0.5), minlength=4) / len(top)
    np.testing.assert_allclose(quad, 0.25, atol=0.02)


def test_surface_sampling_is_seeded():
    a, _ = sample_surface_points(_CUBE_V, _CUBE_F, 100, np.random.default_rng(7))
    b, _ = sample_surface_points(_CUBE_V, _CUBE_F, 100, np.random.default_rng(7))
    c, _ = sample_surface_points(_CUBE_V, _CUBE_F, 100, np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_triangle_areas_and_mesh_errors():
    np.testing.assert_allclose(triangle_areas(_CUBE_V, _CUBE_F), 0.5)
    with pytest.raises(ValueError, match="faces"):
        sample_surface_points(_CUBE_V, _CUBE_F + 8, 10, np.random.default_rng(0))
    with pytest.raises(ValueError, match="vertices"):
        sample_surface_points(_CUBE_V[:, :2], _CUBE_F, 10, np.random.default_rng(0))


# ------------------------------------------------------------------ orbit FPS


def _cyclic_group(k: int, dihedral: bool) -> np.ndarray:
    a = 2 * np.pi * np.arange(k) / k
    R = np.zeros((k, 3, 3))
    R[:, 0, 0] = R[:, 1, 1] = np.cos(a)
    R[:, 0, 1], R[:, 1, 0] = -np.sin(a), np.sin(a)
    R[:, 2, 2] = 1.0
    if dihedral:
        R = np.concatenate([R, R @ np.diag([1.0, -1.0, -1.0])])
    T = np.tile(np.eye(4), (len(R), 1, 1))
    T[:, :3, :3] = R
    return T


@settings(max_examples=25, deadline=None)
@given(k=st.integers(2, 8), dihedral=st.booleans(), orbits=st.integers(1, 6),
       extra=st.integers(0, 3), seed=st.integers(0, 2**16))
def test_orbit_fps_is_closed_under_the_group(k, dihedral, orbits, extra, seed):
    G = _cyclic_group(k, dihedral)
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(400, 3)) * [20.0, 20.0, 5.0]
    n = orbits * len(G) + min(extra, len(G) - 1)
    sel, orbit_id = orbit_farthest_point_sampling(pts, G, n)
    assert sel.shape == (n, 3) and orbit_id.shape == (n,)
    closed = orbit_id >= 0
    assert closed.sum() == orbits * len(G)  # generic points: full orbits of |G| members
    # Every element maps the orbit part onto itself.
    P = sel[closed]
    for S in G:
        moved = P @ S[:3, :3].T + S[:3, 3]
        d = np.linalg.norm(moved[:, None] - P[None], axis=-1).min(axis=1)
        assert d.max() < 1e-9
    assert len(np.unique(np.round(sel, 9), axis=0)) == n


def test_orbit_fps_with_identity_only_is_plain_fps():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(300, 3))
    sel, orbit_id = orbit_farthest_point_sampling(pts, np.eye(4)[None], 20, start_index=7)
    np.testing.assert_array_equal(sel, pts[farthest_point_sampling(pts, 20, start_index=7)])
    np.testing.assert_array_equal(orbit_id, np.arange(20))


def test_orbit_fps_errors():
    with pytest.raises(ValueError, match="transforms"):
        orbit_farthest_point_sampling(np.zeros((5, 3)), np.eye(3), 2)
    with pytest.raises(ValueError, match="n:"):
        orbit_farthest_point_sampling(np.zeros((5, 3)), np.eye(4)[None], 6)
