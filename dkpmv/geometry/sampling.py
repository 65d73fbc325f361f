"""Point sampling on triangle meshes and farthest point sampling (FPS). NumPy only.

Used for the model keypoints of KeypointNet-SAT: a dense, seeded, area-uniform sample of
the mesh surface, then FPS picks N well-spread points from it (DESIGN.md §4).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "farthest_point_sampling",
    "orbit_farthest_point_sampling",
    "sample_surface_points",
    "triangle_areas",
]


def triangle_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Areas (F,) of the triangles ``faces`` (F, 3) int over ``vertices`` (V, 3)."""
    vertices, faces = _check_mesh(vertices, faces)
    tri = vertices[faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def sample_surface_points(
    vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Sample ``n`` points uniformly by area on a triangle mesh.

    Args:
        vertices: (V, 3) vertex positions.
        faces: (F, 3) vertex indices per triangle.
        n: number of points, >= 1.
        rng: explicit random generator (the sample is a pure function of its state).

    Returns:
        points (n, 3) float64 on the surface and face_index (n,) int64, the triangle each
        point lies on.
    """
    vertices, faces = _check_mesh(vertices, faces)
    if int(n) < 1:
        raise ValueError(f"n: expected a positive number of points, got {n}")
    areas = triangle_areas(vertices, faces)
    total = areas.sum()
    if not total > 0:
        raise ValueError("faces: the mesh has zero surface area")
    cdf = np.cumsum(areas) / total
    face_index = np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right")
    face_index = np.minimum(face_index, len(faces) - 1).astype(np.int64)
    # Uniform barycentric coordinates by reflecting the unit square onto the triangle.
    uv = rng.random((n, 2))
    flip = uv.sum(axis=1) > 1.0
    uv[flip] = 1.0 - uv[flip]
    tri = vertices[faces[face_index]]
    points = tri[:, 0] + uv[:, :1] * (tri[:, 1] - tri[:, 0]) + uv[:, 1:] * (tri[:, 2] - tri[:, 0])
    return points, face_index


def farthest_point_sampling(points: np.ndarray, n: int, start_index: int = 0) -> np.ndarray:
    """Greedy farthest point sampling.

    Starting at ``points[start_index]``, repeatedly adds the point whose distance to the
    already selected set is largest. O(M·n) time, O(M) memory, one vectorised distance
    update per step. Deterministic (ties resolve to the lowest index), and the first k of
    the n indices are exactly the FPS result for k.

    Args:
        points: (M, 3) candidate points (any units).
        n: number of points to select, 1 <= n <= M.
        start_index: index of the first selected point.

    Returns:
        indices (n,) int64 into ``points``, all distinct.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points: expected shape (M, 3), got {points.shape}")
    m = points.shape[0]
    n = int(n)
    if not 1 <= n <= m:
        raise ValueError(f"n: expected 1 <= n <= M = {m}, got {n}")
    if not 0 <= int(start_index) < m:
        raise ValueError(f"start_index: expected 0 <= start_index < {m}, got {start_index}")
    indices = np.empty(n, dtype=np.int64)
    indices[0] = int(start_index)
    min_sq = np.sum((points - points[indices[0]]) ** 2, axis=1)
    for k in range(1, n):
        nxt = int(np.argmax(min_sq))
        indices[k] = nxt
        np.minimum(min_sq, np.sum((points - points[nxt]) ** 2, axis=1), out=min_sq)
    return indices


def orbit_farthest_point_sampling(
    points: np.ndarray, transforms: np.ndarray, n: int, start_index: int = 0,
    merge_tol: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray]:
    """Farthest point sampling of whole orbits of a symmetry group.

    Greedy FPS over the candidate ``points`` in which every pick adds the pick's full orbit
    ``{S_m p}`` under the M rigid ``transforms`` (the object's symmetry group, identity
    included), so the selected set is mapped onto itself by every element and each
    element permutes it exactly. Orbits are added while they fit in ``n``; the remaining
    ``n mod |orbit|`` points are plain FPS picks (orbit id -1), which no non-identity element
    permutes exactly. Coincident orbit points (a pick on a symmetry axis or plane) are
    merged within ``merge_tol``.

    Args:
        points: (D, 3) candidate points on the surface (any units; orbit points S_m p are
            added as computed, so they are on the surface when the symmetry is exact).
        transforms: (M, 4, 4) rigid transforms in the points' frame, identity first.
        n: number of points, 1 <= n <= D.
        start_index: the first pick (later picks maximise the smaller of the distance to
            the selected set and the distance to the pick's own nearest image).
        merge_tol: distance below which two orbit points are one.

    Returns:
        ``(selected, orbit_id)``: (n, 3) points, orbit by orbit (orbit members in the
        order of ``transforms``), and (n,) int64 orbit index, -1 for the plain picks.
    """
    points = np.asarray(points, dtype=np.float64)
    G = np.asarray(transforms, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points: expected shape (D, 3), got {points.shape}")
    if G.ndim != 3 or G.shape[1:] != (4, 4) or len(G) < 1:
        raise ValueError(f"transforms: expected shape (M, 4, 4) with M >= 1, got {G.shape}")
    n = int(n)
    if not 1 <= n <= points.shape[0]:
        raise ValueError(f"n: expected 1 <= n <= D = {points.shape[0]}, got {n}")
    selected: list[np.ndarray] = []
    orbit_ids: list[np.ndarray] = []
    count = 0
    min_sq = np.full(points.shape[0], np.inf)
    # A pick adds its orbit, whose members are as close to each other as the pick is to
    # its nearest image: score = min(distance to the selected set, to its own images)²,
    # so picks near a mirror plane or an axis (near-duplicate keypoints) are avoided.
    images = points @ G[1:, :3, :3].transpose(0, 2, 1) + G[1:, None, :3, 3]  # (M-1, D, 3)
    self_sq = (np.sum((images - points) ** 2, axis=2).min(axis=0) if len(G) > 1
               else np.full(points.shape[0], np.inf))
    pick = int(start_index)
    n_orbits = 0
    while count < n:
        orbit = points[pick] @ G[:, :3, :3].transpose(0, 2, 1) + G[:, :3, 3]  # (M, 3)
        keep = [0]
        for m in range(1, len(orbit)):  # M <= a few dozen: merge coincident members
            if np.min(np.linalg.norm(orbit[keep] - orbit[m], axis=1)) > merge_tol:
                keep.append(m)
        orbit = orbit[keep]
        if count + len(orbit) > n:  # the orbit does not fit: plain FPS for the rest
            rest = np.empty(n - count, dtype=np.int64)
            for k in range(len(rest)):
                rest[k] = pick if k == 0 else int(np.argmax(min_sq))
                np.minimum(min_sq, np.sum((points - points[rest[k]]) ** 2, axis=1),
                           out=min_sq)
            selected.append(points[rest])
            orbit_ids.append(np.full(len(rest), -1, dtype=np.int64))
            break
        selected.append(orbit)
        orbit_ids.append(np.full(len(orbit), n_orbits, dtype=np.int64))
        n_orbits += 1
        count += len(orbit)
        d_sq = np.sum((points[:, None, :] - orbit[None]) ** 2, axis=2).min(axis=1)
        np.minimum(min_sq, d_sq, out=min_sq)
        pick = int(np.argmax(np.minimum(min_sq, self_sq)))
    return np.concatenate(selected)[:n], np.concatenate(orbit_ids)[:n]


def _check_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices: expected shape (V, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"faces: expected shape (F, 3) with F >= 1, got {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"faces: expected integer indices, got dtype {faces.dtype}")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise ValueError(f"faces: indices must lie in [0, {len(vertices)}), got "
                         f"[{faces.min()}, {faces.max()}]")
    return vertices, faces
