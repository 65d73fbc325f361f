"""Readers for ROBI's two on-disk layouts (DESIGN.md §5 and the pitfalls of §7).

Test layout (real ROBI and our multi-view renders)::

    <root>/<Obj>/Scene_<k>/GT_world2obj.json          {"Object_1": [16 floats], ...}
    <root>/<Obj>/Scene_<k>/Ensenso/list.txt           one view stem per line
    <root>/<Obj>/Scene_<k>/Ensenso/Stereo/LEFT_<stem>.bmp / .json
    <root>/<Obj>/Scene_<k>/RealSense/list.txt
    <root>/<Obj>/Scene_<k>/RealSense/Color/RGB_<stem>.bmp / .json
    <root>/<Obj>/Scene_<k>/<Sensor>/Mask/MASK_<stem>.png   (DKPMV extension, optional)
    <root>/<Obj>/Scene_<k>/<Sensor>/Depth/DEPTH_<stem>.png (uint16, x 0.03125 = mm, optional)

A view JSON is plain JSON ``{"cam_pose": [16 floats], ...}`` or JSON Lines (line 1
``{"cam_pose": ...}``, then one ``{"object_<i>_visibility": v}`` per line). ``cam_pose``
is the camera pose in the world (camera -> world); it is inverted here, once, into
``T_cam_world``. GT keys are ``Object_<i>``, visibility keys ``object_<i>_visibility``;
both give the instance id ``i``. An optional ``"cam_K"`` (9 floats, row-major) overrides
the sensor's full-resolution intrinsics (our writer stores it for scaled renders).

Synthetic training layout::

    <root>/<Obj>_synthetic/<stem>.json, <stem>_Left.png, <stem>_Depth.png, <stem>_Mask.png

JSON: ``"T_world2cam"`` (despite the name, camera -> world, like ``cam_pose``), optional
``"cam_K"``, and ``"Object_<k>": {"visibility", "mask_id", "T_world2obj"}`` with keys that
may start at 2. Masks hold the instance's ``mask_id`` in channel 2 as OpenCV loads the PNG
(its red channel), 0 = background. A frame is complete iff its JSON exists and parses (the
writer writes the JSON last, atomically), so frames are listed by their JSON.

All lengths are mm. Malformed or missing files raise
:class:`~dkpmv.data.robi_files.RobiFormatError` (a ``ValueError``) naming the path and what
was expected; the single-file parsers live in :mod:`dkpmv.data.robi_files`.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from dkpmv.data.robi_files import (
    DEPTH_DIR,
    DEPTH_PREFIX,
    GT_FILENAME,
    GT_KEY,
    LIST_FILENAME,
    MASK_DIR,
    MASK_PREFIX,
    RobiFormatError,
    as_intrinsics,
    as_transform,
    load_depth_file,
    load_image_file,
    load_mask_file,
    parse_json_or_jsonl,
    read_gt_file,
    read_list_file,
    read_view_file,
)
from dkpmv.data.sensors import SensorSpec, sensor_spec
from dkpmv.geometry.transforms import invert_transform

_SCENE_NUM = re.compile(r"(\d+)$")

__all__ = [
    "RobiView",
    "RobiInstance",
    "RobiScene",
    "read_robi_scene",
    "list_robi_scenes",
    "select_view_indices",
    "SyntheticInstance",
    "SyntheticFrame",
    "list_synthetic_frames",
    "read_synthetic_frame",
]

# --------------------------------------------------------------------------- test layout


@dataclass(frozen=True, eq=False)
class RobiInstance:
    """A ground-truth instance: id ``i`` of ``Object_i`` and its pose T_world_obj (4, 4) mm."""

    instance_id: int
    T_world_obj: np.ndarray


@dataclass(frozen=True, eq=False)
class RobiView:
    """One view of a test scene.

    Fields:
        stem: the view's stem in ``list.txt`` (e.g. ``"view_3"``).
        image_path: the image file.
        K: (3, 3) intrinsics in px (``cam_K`` when stored, else the sensor's).
        T_cam_world: (4, 4) world -> camera, mm (inverse of the stored ``cam_pose``).
        visibility: instance id -> visibility fraction (empty for plain-JSON views).
        mask_path: instance mask (DKPMV extension) or None.
        grayscale: whether :meth:`load_image` returns (H, W) (the sensor's kind).
        depth_path: depth PNG (``<Sensor>/Depth/DEPTH_<stem>.png``) or None.
    """

    stem: str
    image_path: Path
    K: np.ndarray
    T_cam_world: np.ndarray
    visibility: dict[int, float]
    mask_path: Path | None
    grayscale: bool = True
    depth_path: Path | None = None

    @property
    def T_world_cam(self) -> np.ndarray:
        """(4, 4) camera -> world."""
        return invert_transform(self.T_cam_world)

    def load_image(self) -> np.ndarray:
        """(H, W) uint8 for grayscale sensors, (H, W, 3) RGB uint8 for colour ones."""
        return load_image_file(self.image_path, self.grayscale)

    def load_mask(self) -> np.ndarray | None:
        """(H, W) int32 instance ids (0 = background), or None when the view has no mask."""
        return None if self.mask_path is None else load_mask_file(self.mask_path)

    def load_depth(self) -> np.ndarray | None:
        """(H, W) float32 depth along the optical axis, mm (0 = none), or None when the
        view has no depth image."""
        return None if self.depth_path is None else load_depth_file(self.depth_path)


def _scene_number(scene_dir: Path) -> int:
    m = _SCENE_NUM.search(Path(scene_dir).name)
    return int(m.group(1)) if m else 0


def select_view_indices(num_views: int, n: int, seed: int, scene_number: int = 0) -> np.ndarray:
    """The view subset rule: ``n`` of ``num_views`` indices, sorted ascending.

    ``rng = np.random.default_rng([seed, scene_number])``; ``rng.choice(num_views, n,
    replace=False)``, sorted so views keep their ``list.txt`` order. ``scene_number`` is
    ``k`` of ``Scene_<k>``, so scenes get different but reproducible subsets without
    hashing strings.
    """
    if not (1 <= n <= num_views):
        raise ValueError(f"n: expected 1 <= n <= {num_views} (views in the scene), got {n}")
    if seed < 0 or scene_number < 0:
        raise ValueError(f"seed and scene_number must be >= 0, got {seed}, {scene_number}")
    rng = np.random.default_rng([int(seed), int(scene_number)])
    return np.sort(rng.choice(num_views, size=n, replace=False))


@dataclass(frozen=True, eq=False)
class RobiScene:
    """A multi-view test scene of one object type and one sensor.

    Fields:
        object_name: ROBI folder name (e.g. ``"Gear"``).
        scene_dir: the ``Scene_<k>`` directory.
        sensor: the sensor whose views these are.
        views: the views, in ``list.txt`` order (a subset after :meth:`select_views`).
        instances: ground-truth instances, by id.
        selection: ``(n, seed)`` of the :meth:`select_views` call that made this subset,
            or None for all views.
    """

    object_name: str
    scene_dir: Path
    sensor: SensorSpec
    views: list[RobiView]
    instances: list[RobiInstance]
    selection: tuple[int, int] | None = field(default=None)

    @property
    def view_stems(self) -> list[str]:
        """Stems of :attr:`views` (record these with results)."""
        return [v.stem for v in self.views]

    @property
    def scene_number(self) -> int:
        """``k`` of ``Scene_<k>`` (0 when the folder name has no trailing number)."""
        return _scene_number(self.scene_dir)

    @property
    def K(self) -> np.ndarray:
        """(V, 3, 3) intrinsics of the views."""
        return np.stack([v.K for v in self.views])

    @property
    def T_cam_world(self) -> np.ndarray:
        """(V, 4, 4) world -> camera of the views."""
        return np.stack([v.T_cam_world for v in self.views])

    @property
    def T_world_obj(self) -> np.ndarray:
        """(M, 4, 4) ground-truth poses of the instances ((0, 4, 4) for unlabelled scenes)."""
        if not self.instances:
            return np.zeros((0, 4, 4))
        return np.stack([i.T_world_obj for i in self.instances])

    def visibility(self, instance_id: int) -> np.ndarray:
        """(V,) visibility of an instance in each view, NaN where a view does not give it."""
        return np.array([v.visibility.get(instance_id, np.nan) for v in self.views])

    def select_views(self, n: int, seed: int) -> RobiScene:
        """A scene with ``n`` of these views chosen by :func:`select_view_indices`.

        The rule depends only on ``(seed, scene number, number of views)``; the chosen
        stems are :attr:`view_stems` of the result.
        """
        idx = select_view_indices(len(self.views), n, seed, self.scene_number)
        return replace(self, views=[self.views[i] for i in idx], selection=(int(n), int(seed)))


def _resolve_sensor(sensor: object) -> SensorSpec:
    """A spec, a sensor name, or a mapping of :class:`SensorSpec` fields (a checkpoint's
    ``crop_config["sensor"]``) as a :class:`SensorSpec`."""
    return sensor_spec(sensor)


def read_robi_scene(scene_dir: Path, sensor: str | SensorSpec, require_gt: bool = True
                    ) -> RobiScene:
    """Read a test-layout scene ``<root>/<Obj>/Scene_<k>`` for one sensor.

    Every view in ``<sensor folder>/list.txt`` must have its image and JSON; a view with
    a ``cam_K`` uses it, otherwise the sensor's full-resolution intrinsics. With
    ``require_gt=False`` a scene without ``GT_world2obj.json`` (an unlabelled capture in
    the same layout) is read with no instances.
    """
    scene_dir = Path(scene_dir)
    spec = _resolve_sensor(sensor)
    if not scene_dir.is_dir():
        raise RobiFormatError(f"{scene_dir}: scene directory not found")
    gt_path = scene_dir / GT_FILENAME
    gt = read_gt_file(gt_path) if require_gt or gt_path.exists() else {}
    sensor_dir = scene_dir / spec.folder
    stems = read_list_file(sensor_dir / LIST_FILENAME)
    image_dir = sensor_dir / spec.image_dir
    mask_dir = sensor_dir / MASK_DIR
    depth_dir = sensor_dir / DEPTH_DIR
    views = []
    for stem in stems:
        image_path = image_dir / f"{spec.image_prefix}{stem}{spec.image_ext}"
        json_path = image_dir / f"{spec.image_prefix}{stem}.json"
        rec = read_view_file(json_path)
        if not image_path.is_file():
            raise RobiFormatError(f"{image_path}: image of view {stem!r} listed in "
                                  f"{sensor_dir / LIST_FILENAME} not found")
        unknown = sorted(set(rec.visibility) - set(gt))
        if unknown and gt:
            raise RobiFormatError(f"{json_path}: visibility given for instances {unknown} "
                                  f"that {scene_dir / GT_FILENAME} does not list")
        mask_path = mask_dir / f"{MASK_PREFIX}{stem}.png"
        depth_path = depth_dir / f"{DEPTH_PREFIX}{stem}.png"
        views.append(RobiView(
            stem=stem,
            image_path=image_path,
            K=rec.K if rec.K is not None else spec.K(),
            T_cam_world=invert_transform(rec.T_world_cam),
            visibility=rec.visibility,
            mask_path=mask_path if mask_path.is_file() else None,
            grayscale=spec.grayscale,
            depth_path=depth_path if depth_path.is_file() else None,
        ))
    instances = [RobiInstance(i, T) for i, T in gt.items()]
    return RobiScene(object_name=scene_dir.parent.name, scene_dir=scene_dir, sensor=spec,
                     views=views, instances=instances)


def _robi_folder(object_name: str) -> str:
    """ROBI folder name for a short or ROBI object name (unknown names pass through)."""
    try:
        from dkpmv.objects import OBJECT_NAMES
    except ImportError:  # catalogue not importable: accept the folder name as given
        return object_name
    if object_name in OBJECT_NAMES:
        return OBJECT_NAMES[object_name]
    return object_name


def list_robi_scenes(root: Path, object_name: str, sensor: str | SensorSpec) -> list[Path]:
    """``Scene_*`` directories of ``<root>/<Obj>`` that have ``<sensor folder>/list.txt``.

    ``object_name`` is a short (``gear``) or ROBI (``Gear``) name. Sorted by scene number.
    """
    spec = _resolve_sensor(sensor)
    obj_dir = Path(root) / _robi_folder(object_name)
    if not obj_dir.is_dir():
        raise RobiFormatError(f"{obj_dir}: object directory not found (expected "
                              f"<root>/<ROBI object name>/Scene_<k>/)")
    scenes = [d for d in obj_dir.iterdir()
              if d.is_dir() and d.name.startswith("Scene")
              and (d / spec.folder / LIST_FILENAME).is_file()]
    return sorted(scenes, key=lambda d: (_scene_number(d), d.name))


# --------------------------------------------------------------------------- synthetic


@dataclass(frozen=True, eq=False)
class SyntheticInstance:
    """One instance of a synthetic frame.

    Fields:
        key: its JSON key (``"Object_2"``).
        instance_id: the number in the key.
        mask_id: its value in channel 2 of the mask PNG.
        visibility: visible pixels / pixels of its unoccluded silhouette, [0, 1].
        T_world_obj: (4, 4) object -> world, mm.
    """

    key: str
    instance_id: int
    mask_id: int
    visibility: float
    T_world_obj: np.ndarray


@dataclass(frozen=True, eq=False)
class SyntheticFrame:
    """One synthetic training frame.

    Fields:
        stem: file stem. image_path, depth_path, mask_path: ``<stem>_Left/_Depth/_Mask.png``.
        K: (3, 3) intrinsics (``cam_K`` when stored, else the given sensor's).
        T_world_cam: (4, 4) camera -> world (stored ``T_world2cam``).
        T_cam_world: (4, 4) world -> camera.
        instances: by instance id.
    """

    stem: str
    image_path: Path
    depth_path: Path
    mask_path: Path
    K: np.ndarray
    T_world_cam: np.ndarray
    T_cam_world: np.ndarray
    instances: list[SyntheticInstance]

    def load_image(self, grayscale: bool | None = None) -> np.ndarray:
        """(H, W) uint8 or (H, W, 3) RGB uint8 (as stored unless ``grayscale`` is given)."""
        return load_image_file(self.image_path, grayscale)

    def load_mask(self) -> np.ndarray:
        """(H, W) int32 mask ids (channel 2 of the PNG as OpenCV loads it), 0 = background."""
        return load_mask_file(self.mask_path)

    def T_cam_obj(self) -> np.ndarray:
        """(M, 4, 4) object -> camera of the instances."""
        if not self.instances:
            return np.zeros((0, 4, 4))
        return self.T_cam_world @ np.stack([i.T_world_obj for i in self.instances])


def _natural_key(s: str):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


def list_synthetic_frames(obj_dir: Path) -> list[str]:
    """Stems of the complete frames of ``<root>/<Obj>_synthetic`` (JSON exists and parses).

    Sorted naturally (``2`` before ``10``). Hidden files and temporaries are ignored.
    """
    obj_dir = Path(obj_dir)
    if not obj_dir.is_dir():
        raise RobiFormatError(f"{obj_dir}: synthetic object directory not found")
    stems = []
    for p in obj_dir.glob("*.json"):
        if p.name.startswith("."):
            continue
        try:
            data = json.loads(p.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            continue
        if isinstance(data, dict) and "T_world2cam" in data:
            stems.append(p.stem)
    return sorted(stems, key=_natural_key)


def read_synthetic_frame(obj_dir: Path, stem: str,
                         sensor: str | SensorSpec = "ensenso") -> SyntheticFrame:
    """Read frame ``stem`` of a synthetic-layout directory.

    Args:
        sensor: intrinsics used when the JSON has no ``cam_K``.
    """
    obj_dir = Path(obj_dir)
    path = obj_dir / f"{stem}.json"
    data = parse_json_or_jsonl(path)
    if "T_world2cam" not in data:
        raise RobiFormatError(f"{path}: missing 'T_world2cam' (16 floats, camera -> world)")
    T_world_cam = as_transform(data["T_world2cam"], path, "T_world2cam")
    K = as_intrinsics(data["cam_K"], path) if "cam_K" in data else _resolve_sensor(sensor).K()
    instances = []
    for key, value in data.items():
        m = GT_KEY.match(key)
        if m is None:
            continue
        if not isinstance(value, dict) or not {"visibility", "mask_id", "T_world2obj"} <= set(
                value):
            raise RobiFormatError(f"{path}: {key!r} must be an object with 'visibility', "
                                  f"'mask_id' and 'T_world2obj', got {value!r:.120}")
        try:
            visibility = float(value["visibility"])
            mask_id = int(value["mask_id"])
        except (TypeError, ValueError):
            raise RobiFormatError(f"{path}: {key!r}: 'visibility' must be a number and "
                                  f"'mask_id' an integer, got {value!r:.120}") from None
        if not (np.isfinite(visibility) and mask_id >= 0):
            raise RobiFormatError(f"{path}: {key!r}: visibility {visibility} / mask_id "
                                  f"{mask_id} out of range")
        instances.append(SyntheticInstance(
            key=key, instance_id=int(m.group(1)), mask_id=mask_id, visibility=visibility,
            T_world_obj=as_transform(value["T_world2obj"], path, f"{key}.T_world2obj")))
    instances.sort(key=lambda i: i.instance_id)
    return SyntheticFrame(
        stem=stem,
        image_path=obj_dir / f"{stem}_Left.png",
        depth_path=obj_dir / f"{stem}_Depth.png",
        mask_path=obj_dir / f"{stem}_Mask.png",
        K=K,
        T_world_cam=T_world_cam,
        T_cam_world=invert_transform(T_world_cam),
        instances=instances,
    )
