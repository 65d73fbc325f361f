"""Writers of the two ROBI layouts (DESIGN.md §5) plus DKPMV's extensions.

Synthetic training layout, one frame per stem::

    <root>/<Obj>_synthetic/<stem>.json        written LAST: the frame is complete iff it exists
    <root>/<Obj>_synthetic/<stem>_Left.png    uint8 grayscale (Ensenso) or RGB (RealSense)
    <root>/<Obj>_synthetic/<stem>_Depth.png   uint16, depth mm / 0.03125 (0 = no surface)
    <root>/<Obj>_synthetic/<stem>_Mask.png    instance mask_id in channel 2 as OpenCV loads it

    JSON: {"T_world2cam": [16] camera -> world, "cam_K": [9],
           "Object_<k>": {"visibility", "mask_id", "T_world2obj": [16] object -> world,
                          "bbox_visible": [4] xyxy px, "bbox_full": [4] xyxy px}}

Test layout (multi-view scene)::

    <root>/<Obj>/Scene_<k>/GT_world2obj.json            {"Object_<i>": [16] object -> world}
    <root>/<Obj>/Scene_<k>/<Sensor>/list.txt            view stems, written last
    <root>/<Obj>/Scene_<k>/<Sensor>/<image_dir>/<prefix><stem>.bmp + .json (JSON Lines:
        {"cam_pose": [16] camera -> world, "cam_K": [9]} then {"object_<i>_visibility": v})
    <root>/<Obj>/Scene_<k>/<Sensor>/Mask/MASK_<stem>.png    (extension, like _Mask.png)
    <root>/<Obj>/Scene_<k>/<Sensor>/Depth/DEPTH_<stem>.png  (uint16, mm / 0.03125)

A test scene is assembled in a hidden sibling ``.Scene_<k>.<Sensor>.tmp`` and renamed into
place, so a ``Scene_<k>/<Sensor>`` directory is always complete. Every file is written to a
temporary name and ``os.replace``-d.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dkpmv.data.sensors import SensorSpec
from dkpmv.io import atomic_write_bytes, atomic_write_json, atomic_write_text

__all__ = [
    "DEPTH_UNIT_MM",
    "SyntheticInstanceRecord",
    "write_png",
    "write_synthetic_frame",
    "synthetic_dir_name",
    "TestViewRecord",
    "write_test_scene",
    "test_scene_complete",
    "scene_dir_name",
]

#: ROBI depth PNGs store depth in units of 1/32 mm.
DEPTH_UNIT_MM = 0.03125


def write_png(path: Path, image: np.ndarray) -> None:
    """Atomically write an image; (H, W, 3) arrays are RGB (converted to OpenCV's BGR).

    The format follows the suffix (.png, .bmp).
    """
    import cv2

    image = np.asarray(image)
    if image.ndim == 3:
        if image.shape[2] != 3:
            raise ValueError(f"image: expected (H, W) or (H, W, 3), got {image.shape}")
        image = image[..., ::-1]
    elif image.ndim != 2:
        raise ValueError(f"image: expected (H, W) or (H, W, 3), got {image.shape}")
    ok, buf = cv2.imencode(Path(path).suffix, np.ascontiguousarray(image))
    if not ok:
        raise OSError(f"{path}: OpenCV could not encode the image")
    atomic_write_bytes(path, buf.tobytes())


def depth_to_png16(depth_mm: np.ndarray) -> np.ndarray:
    """(H, W) depth in mm -> uint16 in ROBI units (mm / 0.03125), clipped, 0 stays 0."""
    d = np.rint(np.asarray(depth_mm, dtype=np.float64) / DEPTH_UNIT_MM)
    return np.clip(d, 0, np.iinfo(np.uint16).max).astype(np.uint16)


def mask_to_png(mask: np.ndarray) -> np.ndarray:
    """(H, W) ids -> (H, W, 3) RGB uint8 with the id in R (channel 2 of OpenCV's BGR)."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask: expected (H, W), got {mask.shape}")
    if mask.size and mask.max() > 255:
        raise ValueError(f"mask: ids above 255 do not fit the 8-bit PNG ({mask.max()})")
    out = np.zeros((*mask.shape, 3), np.uint8)
    out[..., 0] = mask
    return out


def _floats(a: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(a, dtype=np.float64).ravel()]


def _box(b: np.ndarray) -> list[float] | None:
    b = np.asarray(b, dtype=np.float64)
    return None if not np.all(np.isfinite(b)) else _floats(b)


@dataclass
class SyntheticInstanceRecord:
    """One instance of a synthetic frame (``Object_<instance_id>`` in its JSON).

    Attributes:
        instance_id: JSON key number (>= 1). mask_id: its value in the mask PNG.
        visibility: visible / unoccluded silhouette pixels, [0, 1].
        T_world_obj: (4, 4) object -> world, mm.
        bbox_visible, bbox_full: (4,) xyxy in px (NaN = none).
    """

    instance_id: int
    mask_id: int
    visibility: float
    T_world_obj: np.ndarray
    bbox_visible: np.ndarray
    bbox_full: np.ndarray


def synthetic_dir_name(robi_name: str, sensor: SensorSpec) -> str:
    """``<Obj>_synthetic`` for the Ensenso (ROBI's synthetic set), ``<Obj>_synthetic_<sensor>``
    for any other sensor."""
    return f"{robi_name}_synthetic" if sensor.name == "ensenso" else (
        f"{robi_name}_synthetic_{sensor.name}")


def write_synthetic_frame(obj_dir: Path, stem: str, image: np.ndarray, depth_mm: np.ndarray,
                          mask: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                          instances: Sequence[SyntheticInstanceRecord]) -> Path:
    """Write one synthetic-layout frame; the JSON goes last. Returns the JSON path.

    Args:
        image: (H, W) uint8 or (H, W, 3) RGB uint8. depth_mm: (H, W) mm. mask: (H, W) ids.
        K: (3, 3) intrinsics of this image. T_world_cam: (4, 4) camera -> world.
    """
    obj_dir = Path(obj_dir)
    obj_dir.mkdir(parents=True, exist_ok=True)
    if np.asarray(K).shape != (3, 3) or np.asarray(T_world_cam).shape != (4, 4):
        raise ValueError("K: expected (3, 3) and T_world_cam (4, 4)")
    write_png(obj_dir / f"{stem}_Left.png", image)
    write_png(obj_dir / f"{stem}_Depth.png", depth_to_png16(depth_mm))
    write_png(obj_dir / f"{stem}_Mask.png", mask_to_png(mask))
    data: dict = {"T_world2cam": _floats(T_world_cam), "cam_K": _floats(K)}
    for inst in instances:
        data[f"Object_{inst.instance_id}"] = {
            "visibility": float(inst.visibility),
            "mask_id": int(inst.mask_id),
            "T_world2obj": _floats(inst.T_world_obj),
            "bbox_visible": _box(inst.bbox_visible),
            "bbox_full": _box(inst.bbox_full),
        }
    path = obj_dir / f"{stem}.json"
    atomic_write_json(path, data, indent=None)
    return path


@dataclass
class TestViewRecord:
    """One view of a test scene.

    Attributes:
        stem: view stem (``view_<i>``). image: (H, W) or (H, W, 3) RGB uint8.
        depth_mm: (H, W) mm or None. mask: (H, W) instance ids (GT ``Object_<id>``) or None.
        K: (3, 3). T_world_cam: (4, 4) camera -> world.
        visibility: {instance id: fraction}.
    """

    stem: str
    image: np.ndarray
    depth_mm: np.ndarray | None
    mask: np.ndarray | None
    K: np.ndarray
    T_world_cam: np.ndarray
    visibility: dict[int, float]

    __test__ = False  # not a pytest test class despite its name


def scene_dir_name(index: int) -> str:
    """``Scene_<index + 1>``: scene indices are 0-based, ROBI scene folders 1-based."""
    return f"Scene_{index + 1}"


def test_scene_complete(scene_dir: Path, sensor: SensorSpec) -> bool:
    """True iff ``scene_dir`` holds a GT file and the sensor folder with its ``list.txt``."""
    scene_dir = Path(scene_dir)
    return (scene_dir / "GT_world2obj.json").is_file() and (
        scene_dir / sensor.folder / "list.txt").is_file()


def write_test_scene(scene_dir: Path, sensor: SensorSpec, T_world_obj: dict[int, np.ndarray],
                     views: Sequence[TestViewRecord]) -> Path:
    """Write (or add ``sensor`` to) a multi-view test scene atomically.

    Everything is first written to a hidden sibling directory and renamed into place. If
    the scene already exists for another sensor, its GT must equal ``T_world_obj`` (the
    same pile), and only the sensor folder is moved in. Returns ``scene_dir``.
    """
    scene_dir = Path(scene_dir)
    scene_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = scene_dir.parent / f".{scene_dir.name}.{sensor.folder}.tmp"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    gt = {f"Object_{i}": _floats(T) for i, T in sorted(T_world_obj.items())}
    atomic_write_json(tmp / "GT_world2obj.json", gt, indent=None)
    sdir = tmp / sensor.folder
    (sdir / sensor.image_dir).mkdir(parents=True)
    for v in views:
        base = sdir / sensor.image_dir / f"{sensor.image_prefix}{v.stem}"
        write_png(base.with_name(base.name + sensor.image_ext), v.image)
        lines = [json.dumps({"cam_pose": _floats(v.T_world_cam), "cam_K": _floats(v.K)})]
        lines += [json.dumps({f"object_{i}_visibility": float(x)})
                  for i, x in sorted(v.visibility.items())]
        atomic_write_text(base.with_name(base.name + ".json"), "\n".join(lines) + "\n")
        if v.mask is not None:
            (sdir / "Mask").mkdir(exist_ok=True)
            write_png(sdir / "Mask" / f"MASK_{v.stem}.png", mask_to_png(v.mask))
        if v.depth_mm is not None:
            (sdir / "Depth").mkdir(exist_ok=True)
            write_png(sdir / "Depth" / f"DEPTH_{v.stem}.png", depth_to_png16(v.depth_mm))
    atomic_write_text(sdir / "list.txt", "".join(f"{v.stem}\n" for v in views))

    if not scene_dir.exists():
        os.rename(tmp, scene_dir)
        return scene_dir
    existing = scene_dir / "GT_world2obj.json"
    if existing.is_file():
        old = json.loads(existing.read_text())
        if set(old) != set(gt) or not all(np.allclose(old[k], gt[k], atol=1e-6) for k in gt):
            shutil.rmtree(tmp)
            raise ValueError(f"{existing}: holds a different pile than the one being written "
                             f"(same scene index, different seed or object config?)")
    else:
        os.replace(tmp / "GT_world2obj.json", existing)
    target = scene_dir / sensor.folder
    if target.exists():
        shutil.rmtree(target)
    os.rename(sdir, target)
    shutil.rmtree(tmp)
    return scene_dir
