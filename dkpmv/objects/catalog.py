"""The ROBI object catalogue: names, meshes, symmetries, diameters and keypoints.

``get_object(name, models_root=None)`` returns an :class:`ObjectModel`. The mesh is the real
ROBI model ``<models_root>/<Obj>.stl`` (mm) when ``models_root`` is given and the file
exists, else the procedural CAD model of :mod:`dkpmv.objects.cad`. Symmetries follow the
paper's flags (Tube fitting, Chrome screw, Eye bolt, Gear and D-sub symmetric; Zigzag and
DIN not) and are exact for the procedural meshes. For a real mesh, symmetries come from
``<models_root>/models_info.json`` when it exists (BOP form, keyed by obj_id), else the
catalogue's are used with a warning (their frame may not match the real file's).
"""

from __future__ import annotations

import functools
import hashlib
import json
import warnings
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from dkpmv.geometry.transforms import make_transform
from dkpmv.objects.cad import build_procedural_mesh
from dkpmv.objects.symmetry import (
    CONTINUOUS_STEPS,
    CanonicalPose,
    canonical_pose,
    discrete_from_bop,
    enumerate_symmetries,
    rotation_symmetries,
)

__all__ = ["OBJECT_NAMES", "ObjectModel", "get_object", "resolve_name", "mesh_diameter",
           "read_models_info"]

#: Short name -> ROBI folder name, in BOP obj_id order (obj_id = position + 1).
OBJECT_NAMES: OrderedDict[str, str] = OrderedDict(
    [
        ("tube_fitting", "Tube_fitting"),
        ("chrome_screw", "Chrome_screw"),
        ("eye_bolt", "Eye_bolt"),
        ("gear", "Gear"),
        ("zigzag", "Zigzag"),
        ("din_connector", "DIN_connector"),
        ("dsub_connector", "DSub_connector"),
    ]
)

_FLIP_X = make_transform(np.diag([1.0, -1.0, -1.0]), np.zeros(3))  # 180° about x
_GEAR_TEETH = 14  # must match dkpmv.objects.cad.gear's default


def _dihedral(order: int) -> list[np.ndarray]:
    rot = rotation_symmetries(order)
    return list(rot[1:]) + list(rot @ _FLIP_X)


def _catalogue_symmetries(name: str) -> tuple[list[np.ndarray], list[dict]]:
    """Non-identity discrete symmetries and continuous ones of the procedural model."""
    if name == "tube_fitting":
        return _dihedral(6), []
    if name == "chrome_screw":
        return list(rotation_symmetries(6)[1:]), []
    if name == "eye_bolt":
        return list(rotation_symmetries(2)[1:]), []
    if name == "gear":
        return _dihedral(_GEAR_TEETH), []
    if name == "dsub_connector":
        return list(rotation_symmetries(2)[1:]), []
    return [], []


def resolve_name(name: str) -> str:
    """Short name for a short or ROBI name (case-insensitive); ValueError lists valid ones."""
    key = str(name).strip()
    low = key.lower()
    for short, robi in OBJECT_NAMES.items():
        if low in (short, robi.lower()):
            return short
    valid = ", ".join(f"{s} ({r})" for s, r in OBJECT_NAMES.items())
    raise ValueError(f"unknown object {name!r}; valid objects: {valid}")


def mesh_diameter(vertices: np.ndarray) -> float:
    """Largest distance (mm) between two vertices (on the convex hull), as BOP's diameter."""
    vertices = np.asarray(vertices, dtype=np.float64)
    try:
        hull = trimesh.convex.convex_hull(vertices).vertices
    except Exception:  # degenerate point sets: fall back to all vertices
        hull = vertices
    best = 0.0
    for s in range(0, len(hull), 1024):  # chunked: O(1024·H) memory
        d_sq = ((hull[s:s + 1024, None, :] - hull[None, :, :]) ** 2).sum(-1)
        best = max(best, float(d_sq.max()))
    return float(np.sqrt(best))


@dataclass(eq=False)
class ObjectModel:
    """One ROBI object type.

    Attributes:
        name: short name, e.g. ``"gear"``.
        robi_name: ROBI folder name, e.g. ``"Gear"``.
        obj_id: BOP object id, 1..7.
        mesh: watertight triangle mesh, mm, object frame (treat as read-only; it is
            shared by the ``get_object`` cache).
        symmetries_discrete: non-identity discrete symmetries (4, 4), object frame, mm.
        symmetries_continuous: BOP continuous symmetries ``{"axis": [3], "offset": [3]}``.
        source: ``"procedural"`` or the path of the real mesh file.
    """

    name: str
    robi_name: str
    obj_id: int
    mesh: trimesh.Trimesh
    symmetries_discrete: list[np.ndarray] = field(default_factory=list)
    symmetries_continuous: list[dict] = field(default_factory=list)
    source: str = "procedural"

    @functools.cached_property
    def diameter(self) -> float:
        """Largest distance between two mesh vertices, mm."""
        return mesh_diameter(self.mesh.vertices)

    @property
    def symmetric(self) -> bool:
        """True when the object has any (discrete or continuous) symmetry."""
        return bool(self.symmetries_discrete or self.symmetries_continuous)

    @functools.cached_property
    def mesh_hash(self) -> str:
        """Content hash of the mesh (vertices and faces), used as keypoint cache key."""
        h = hashlib.sha1()
        h.update(np.ascontiguousarray(self.mesh.vertices, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(self.mesh.faces, dtype=np.int64).tobytes())
        return h.hexdigest()[:16]

    def symmetry_transforms(self, n_continuous: int = CONTINUOUS_STEPS) -> np.ndarray:
        """The enumerated symmetry group (M, 4, 4), identity first, continuous symmetries
        discretised into ``n_continuous`` steps (BOP's {C @ D} enumeration)."""
        return enumerate_symmetries(self.symmetries_discrete, self.symmetries_continuous,
                                    n_continuous=n_continuous)

    def canonical_pose(self, T_cam_obj: np.ndarray, n_continuous: int = CONTINUOUS_STEPS
                       ) -> CanonicalPose:
        """SAT canonical pose of (4, 4) or (B, 4, 4) poses under this object's symmetries:
        the one entry point for an object's BOP symmetries (training labels, the oracle,
        tests). One continuous axis is solved in closed form over the discrete group;
        several are discretised into ``n_continuous`` steps each and searched (see
        :func:`~dkpmv.objects.symmetry.canonical_pose`). Without symmetries T_canon is T
        (float64) and S the identity, without a search, so callers need not check
        :attr:`symmetric` first."""
        if not self.symmetric:
            T = np.asarray(T_cam_obj, dtype=np.float64)
            return CanonicalPose(T_canon=T, S=np.broadcast_to(np.eye(4), T.shape).copy())
        G, continuous = self._sat_group(int(n_continuous))
        return canonical_pose(T_cam_obj, G, continuous=continuous or None)

    def _sat_group(self, n_continuous: int) -> tuple[np.ndarray, list[dict]]:
        """``(symmetries, continuous)`` arguments of ``canonical_pose``, cached per
        ``n_continuous`` (the enumerated group is reused for every label)."""
        cache = self.__dict__.setdefault("_sat_groups", {})
        if n_continuous not in cache:
            cont = list(self.symmetries_continuous)
            if len(cont) <= 1:
                cache[n_continuous] = (enumerate_symmetries(self.symmetries_discrete), cont)
            else:
                cache[n_continuous] = (enumerate_symmetries(
                    self.symmetries_discrete, cont, n_continuous=n_continuous), [])
        return cache[n_continuous]

    def keypoints(self, n: int = 256, seed: int = 0) -> np.ndarray:
        """(n, 3) float64 FPS keypoints on the mesh surface, mm, object frame.

        Deterministic in (mesh, n, seed), cached in memory and on disk (see
        :mod:`dkpmv.objects.keypoints`). The first k of n keypoints are the k keypoints
        (for a discretely symmetric object: whole orbits, so k a multiple of the group
        order; each symmetry element then permutes the keypoints exactly, up to the
        ``n mod |G|`` last ones).
        """
        from dkpmv.objects.keypoints import object_keypoints

        return object_keypoints(self, n, seed=seed)

    def models_info(self) -> dict:
        """BOP ``models_info.json`` entry: diameter, min_*, size_*, symmetries (mm)."""
        lo, hi = self.mesh.bounds
        size = hi - lo
        info: dict = {
            "diameter": self.diameter,
            "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
            "size_x": float(size[0]), "size_y": float(size[1]), "size_z": float(size[2]),
        }
        if self.symmetries_discrete:
            info["symmetries_discrete"] = [
                [float(v) for v in np.asarray(S).reshape(16)] for S in self.symmetries_discrete
            ]
        if self.symmetries_continuous:
            info["symmetries_continuous"] = [
                {"axis": [float(v) for v in s["axis"]],
                 "offset": [float(v) for v in s.get("offset", (0.0, 0.0, 0.0))]}
                for s in self.symmetries_continuous
            ]
        return info

    def __repr__(self) -> str:
        return (f"ObjectModel(name={self.name!r}, obj_id={self.obj_id}, source={self.source!r}, "
                f"faces={len(self.mesh.faces)}, diameter={self.diameter:.1f} mm, "
                f"symmetries={len(self.symmetries_discrete)}+{len(self.symmetries_continuous)}c)")


def get_object(name: str, models_root: str | Path | None = None) -> ObjectModel:
    """The :class:`ObjectModel` for a short or ROBI name (cached per name and root).

    Args:
        name: e.g. ``"gear"`` or ``"Gear"``; unknown names raise ``ValueError``.
        models_root: folder with the real ROBI meshes ``<Obj>.stl`` (mm); when None or the
            file is missing, the procedural CAD model is used.
    """
    short = resolve_name(name)
    if models_root in (None, ""):
        return _get_object_cached(short, None, None)
    root = Path(models_root).expanduser().resolve()
    # The files' state is part of the cache key: a mesh added or replaced later is seen.
    stamp = tuple(
        (p.stat().st_mtime_ns, p.stat().st_size) if p.is_file() else None
        for p in (root / f"{OBJECT_NAMES[short]}.stl", root / "models_info.json")
    )
    if stamp[0] is None:  # no real mesh there: the (shared) procedural model
        return _get_object_cached(short, None, None)
    return _get_object_cached(short, str(root), stamp)


@functools.cache
def _get_object_cached(short: str, root: str | None, stamp: tuple | None) -> ObjectModel:
    robi = OBJECT_NAMES[short]
    obj_id = list(OBJECT_NAMES).index(short) + 1
    discrete, continuous = _catalogue_symmetries(short)
    stl = None if root is None else Path(root) / f"{robi}.stl"
    if stl is not None and stl.is_file():
        mesh = _load_mesh(stl)
        info_path = Path(root) / "models_info.json"
        entry = (read_models_info(info_path, required=()).get(obj_id)
                 if info_path.is_file() else None)
        if entry is not None:
            discrete = discrete_from_bop(entry.get("symmetries_discrete", []))
            continuous = [dict(s) for s in entry.get("symmetries_continuous", [])]
        elif discrete or continuous:
            warnings.warn(
                f"{stl}: no models_info.json entry for obj_id {obj_id}; using the catalogue "
                f"symmetries of {robi}, which assume the procedural model's frame (symmetry "
                f"axis = z through the bounding-box centre)", stacklevel=3)
        return ObjectModel(short, robi, obj_id, mesh, discrete, continuous, source=str(stl))
    mesh = build_procedural_mesh(short)
    return ObjectModel(short, robi, obj_id, mesh, discrete, continuous, source="procedural")


def _load_mesh(path: Path) -> trimesh.Trimesh:
    try:
        mesh = trimesh.load(path, force="mesh", process=True)
    except Exception as err:
        raise ValueError(f"{path}: could not read a triangle mesh ({err})") from err
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path}: expected a non-empty triangle mesh in mm")
    return mesh


_INFO_SIZES = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z")


def read_models_info(path: str | Path, required: Sequence[str] = _INFO_SIZES) -> dict[int, dict]:
    """Read a BOP ``models_info.json`` into ``{obj_id: entry}``.

    Every key must be an integer obj_id, every entry hold the ``required`` fields (default:
    diameter, min_* and size_*; the catalogue itself needs only the symmetries, so it passes
    none) and every ``symmetries_discrete`` item 16 floats (row-major 4x4, mm). Raises
    ``ValueError`` naming the file and the entry.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: expected a BOP models_info.json ({err})") from err
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object keyed by obj_id")
    out: dict[int, dict] = {}
    for key, entry in data.items():
        missing = [f for f in required if not isinstance(entry, dict) or f not in entry]
        if not key.isdigit() or missing or not isinstance(entry, dict):
            raise ValueError(f"{path}: entry {key!r} must be keyed by an integer obj_id and "
                             f"hold {', '.join(required) or 'a JSON object'}; missing {missing}")
        for i, sym in enumerate(entry.get("symmetries_discrete", [])):
            if len(sym) != 16:
                raise ValueError(f"{path}: entry {key} symmetries_discrete[{i}]: expected 16 "
                                 f"floats (row-major 4x4), got {len(sym)}")
        out[int(key)] = entry
    return out
