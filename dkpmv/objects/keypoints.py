"""FPS keypoints on an object's surface, cached in memory and on disk.

Keypoints are a pure function of (mesh content, n, seed): ``dense`` points are sampled
uniformly by area on the surface with ``numpy.random.default_rng(seed)``, then farthest
point sampling picks ``n`` of them, starting from the dense point farthest from the mesh's
bounding-box centre. For an object with a discrete symmetry group the FPS picks whole
orbits (:func:`~dkpmv.geometry.sampling.orbit_farthest_point_sampling`): the keypoint set
is mapped onto itself by every symmetry element (up to the ``n mod |G|`` plain picks that
complete the count), so relabelling SAT keypoints between views (matching, the solver's
per-view symmetry resolution) permutes keypoints exactly instead of to a nearest
neighbour 1-2 mm away. The disk cache lives in ``$DKPMV_CACHE/keypoints`` (default
``~/.cache/dkpmv/keypoints``), one atomically written ``.npy`` per key.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dkpmv.geometry.sampling import (
    farthest_point_sampling,
    orbit_farthest_point_sampling,
    sample_surface_points,
)
from dkpmv.io import atomic_path

if TYPE_CHECKING:
    from dkpmv.objects.catalog import ObjectModel

__all__ = [
    "KEYPOINT_COUNTS",
    "DENSE_POINTS",
    "cache_dir",
    "clear_memory_cache",
    "compute_keypoints",
    "keypoint_symmetries",
    "object_keypoints",
]

#: Keypoint counts used in the paper's experiments (others are accepted too).
KEYPOINT_COUNTS = (32, 64, 128, 256, 512)
#: Dense surface sample size FPS picks from.
DENSE_POINTS = 20000
#: Part of every cache key: bump it whenever :func:`compute_keypoints` changes what it
#: returns, or caches written by the older code are read back as if they were current
#: (v2: caches written while the orbit FPS was being developed shared the v1 key).
ALGORITHM_VERSION = 2

_MEMORY: dict[tuple, np.ndarray] = {}


def clear_memory_cache() -> None:
    """Forget the keypoints held in memory (the disk cache is kept): the next
    :func:`object_keypoints` reads ``cache_dir()`` again, e.g. after ``$DKPMV_CACHE`` changed."""
    _MEMORY.clear()


def cache_dir() -> Path:
    """Keypoint cache folder: ``$DKPMV_CACHE/keypoints`` or ``~/.cache/dkpmv/keypoints``."""
    root = os.environ.get("DKPMV_CACHE") or str(Path.home() / ".cache" / "dkpmv")
    return Path(root).expanduser() / "keypoints"


def compute_keypoints(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int = 0,
                      dense: int = DENSE_POINTS, symmetries: np.ndarray | None = None
                      ) -> np.ndarray:
    """(n, 3) FPS keypoints on the surface of a mesh (vertices (V, 3), faces (F, 3)).

    ``symmetries``: optional (M, 4, 4) symmetry group of the mesh (identity first, object
    frame, mm); with M > 1 whole orbits are sampled (see the module docstring).
    """
    if int(n) < 1 or int(n) > dense:
        raise ValueError(f"n: expected 1 <= n <= {dense}, got {n}")
    rng = np.random.default_rng(seed)
    points, _ = sample_surface_points(vertices, faces, dense, rng)
    vertices = np.asarray(vertices, dtype=np.float64)
    centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
    start = int(np.argmax(np.sum((points - centre) ** 2, axis=1)))
    if symmetries is not None and len(symmetries) > 1:
        return orbit_farthest_point_sampling(points, symmetries, int(n), start_index=start)[0]
    return points[farthest_point_sampling(points, int(n), start_index=start)]


def keypoint_symmetries(obj: ObjectModel) -> np.ndarray | None:
    """The group whose orbits the keypoints of ``obj`` are sampled in: its discrete
    symmetries (M, 4, 4), identity first; None without discrete symmetries or with a
    continuous one (a continuous orbit cannot be sampled by a finite set)."""
    if not obj.symmetries_discrete or obj.symmetries_continuous:
        return None
    return obj.symmetry_transforms()


def object_keypoints(obj: ObjectModel, n: int, seed: int = 0, use_disk: bool = True
                     ) -> np.ndarray:
    """Cached :func:`compute_keypoints` for ``obj``; returns a fresh (n, 3) float64 copy."""
    if isinstance(n, bool) or int(n) != n or int(n) < 1:
        raise ValueError(f"n: expected a positive integer number of keypoints, got {n!r}")
    n = int(n)
    G = keypoint_symmetries(obj)
    tag = "" if G is None else "_orbit" + hashlib.sha1(
        np.round(G, 9).tobytes()).hexdigest()[:8]
    key = (obj.name, obj.mesh_hash, n, int(seed), DENSE_POINTS, tag, ALGORITHM_VERSION)
    if key in _MEMORY:
        return _MEMORY[key].copy()
    path = cache_dir() / (f"{obj.name}_{obj.mesh_hash}_n{n}_s{int(seed)}_d{DENSE_POINTS}"
                          f"{tag}_v{ALGORITHM_VERSION}.npy")
    kp = None
    if use_disk and path.is_file():
        try:
            loaded = np.load(path)
            if loaded.shape == (n, 3) and np.isfinite(loaded).all():
                kp = loaded.astype(np.float64)
        except (OSError, ValueError):
            kp = None  # corrupt cache entry: recompute and overwrite
    if kp is None:
        kp = compute_keypoints(obj.mesh.vertices, obj.mesh.faces, n, seed=seed, symmetries=G)
        if use_disk:
            _atomic_save(path, kp)
    _MEMORY[key] = kp
    return kp.copy()


def _atomic_save(path: Path, array: np.ndarray) -> None:
    """Write the cache entry atomically; a read-only cache location keeps only the
    in-memory result."""
    try:
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.save(f, array)
    except OSError:
        pass
