"""Point sampling on triangle meshes and farthest point sampling (FPS). NumPy only.

Used for the model keypoints of KeypointNet-SAT: a dense, seeded, area-uniform sample of
the mesh surface, then FPS picks N well-spread points from it (DESIGN.md §4).
"""

from __future__ import annotations

import numpy as np

__all__ = ["farthest_point_sampling", "sample_surface_points", "triangle_areas"]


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
