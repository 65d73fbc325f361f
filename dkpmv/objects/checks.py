"""Exact point-to-surface distances and symmetry checks for object meshes (NumPy only).

Used to verify that a declared symmetry S maps a mesh onto itself: surface points are
mapped by S and their exact distance to the surface is measured. Works for real meshes too
(e.g. to validate symmetries read from a models_info.json).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from dkpmv.geometry.sampling import sample_surface_points
from dkpmv.geometry.transforms import check_transforms, transform_points

__all__ = ["point_surface_distance", "SymmetryError", "symmetry_errors"]

_MAX_PAIRS = 1_000_000  # point-triangle pairs evaluated at once (memory bound)


def point_surface_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray
                           ) -> np.ndarray:
    """Exact Euclidean distance (P,) from each point (P, 3) to a triangle mesh surface
    (vertices (V, 3), faces (F, 3)).

    Candidate triangles per point come from a k-d tree over triangle centroids: the
    distance to the nearest vertex bounds the answer from above, so only triangles whose
    bounding sphere reaches within that bound can hold the closest point. The exact
    point-triangle distance is then evaluated for all candidate pairs at once.
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points: expected shape (P, 3), got {points.shape}")
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"faces: expected shape (F, 3) with F >= 1, got {faces.shape}")
    tri = vertices[faces]
    geo = _TriangleData(tri)
    centroid = tri.mean(axis=1)
    radius = np.linalg.norm(tri - centroid[:, None], axis=2).max(axis=1)
    upper, _ = cKDTree(vertices).query(points)
    best = upper**2
    # Group triangles by size (powers of two of their radius) so a few large triangles do
    # not widen the search radius for all the small ones. Per group, candidate pairs come
    # from a ball query, or all pairs (chunked) when most triangles are candidates anyway.
    level = np.floor(np.log2(np.maximum(radius, 1e-12))).astype(np.int64)
    for lv in np.unique(level):
        members = np.flatnonzero(level == lv)
        tree = cKDTree(centroid[members])
        reach = upper + radius[members].max() + 1e-9
        counts = tree.query_ball_point(points, reach, return_length=True)
        if counts.sum() > 0.25 * len(points) * len(members):
            step = max(1, _MAX_PAIRS // len(members))
            for s in range(0, len(points), step):
                p = points[s:s + step]
                d_sq = geo.sq_distance(np.repeat(p, len(members), axis=0),
                                       np.tile(members, len(p)))
                np.minimum(best[s:s + step], d_sq.reshape(len(p), -1).min(axis=1),
                           out=best[s:s + step])
        elif counts.sum() > 0:
            cand = tree.query_ball_point(points, reach)
            pid = np.repeat(np.arange(len(points)), counts)
            fid = members[np.fromiter(itertools.chain.from_iterable(cand), dtype=np.int64,
                                      count=int(counts.sum()))]
            np.minimum.at(best, pid, geo.sq_distance(points[pid], fid))
    return np.sqrt(best)


class _TriangleData:
    """Per-triangle quantities for exact point-triangle distances, computed once."""

    def __init__(self, tri: np.ndarray):
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n, axis=1)
        self.valid = norm > 1e-12
        self.normal = n / np.where(self.valid, norm, 1.0)[:, None]
        self.origin = np.stack([a, b, c], axis=1)  # (F, 3 edges, 3) edge start points
        self.edge = np.stack([b - a, c - b, a - c], axis=1)  # (F, 3, 3)
        self.inv_len_sq = 1.0 / np.maximum((self.edge**2).sum(-1), 1e-300)  # (F, 3)
        # Inward edge normals n x e: a point projects inside iff all (p - v)·(n x e) >= 0.
        self.inward = np.cross(self.normal[:, None, :], self.edge)  # (F, 3, 3)

    def sq_distance(self, p: np.ndarray, fid: np.ndarray) -> np.ndarray:
        """Squared distances (K,) between points p (K, 3) and triangles fid (K,)."""
        w = p[:, None, :] - self.origin[fid]  # (K, 3, 3)
        e = self.edge[fid]
        t = np.clip(np.einsum("kei,kei->ke", w, e) * self.inv_len_sq[fid], 0.0, 1.0)
        d = w - t[..., None] * e
        best = np.einsum("kei,kei->ke", d, d).min(axis=1)
        inside = self.valid[fid] & (np.einsum("kei,kei->ke", w, self.inward[fid]) >= 0).all(1)
        plane = np.einsum("ki,ki->k", w[:, 0], self.normal[fid]) ** 2
        return np.where(inside, np.minimum(best, plane), best)


@dataclass(frozen=True)
class SymmetryError:
    """How far a transform is from mapping a mesh onto itself.

    Attributes:
        max_mm: largest distance (mm) of a mapped surface sample to the surface.
        mean_mm: mean of those distances (mm).
    """

    max_mm: float
    mean_mm: float


def symmetry_errors(vertices: np.ndarray, faces: np.ndarray, transforms: np.ndarray,
                    n_points: int = 200, seed: int = 0) -> list[SymmetryError]:
    """For each transform (M, 4, 4), map ``n_points`` seeded surface samples and measure
    their exact distance to the surface. Because the transforms are isometries, a small
    error for every element of a group means the group maps the surface onto itself."""
    T = check_transforms(transforms, "transforms").reshape(-1, 4, 4)
    pts, _ = sample_surface_points(vertices, faces, n_points, np.random.default_rng(seed))
    out = []
    for S in T:
        d = point_surface_distance(transform_points(S, pts), vertices, faces)
        out.append(SymmetryError(max_mm=float(d.max()), mean_mm=float(d.mean())))
    return out
