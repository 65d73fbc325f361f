"""ROBI files, one at a time (DESIGN.md §5, §7): view JSON / JSON Lines, ground-truth and
list files, images, masks and depth PNGs, each parsed and checked, raising
:class:`RobiFormatError` (a ``ValueError``) naming the path and what was expected. The
scene and frame readers of :mod:`dkpmv.data.robi` are built on these.

A view JSON is plain JSON ``{"cam_pose": [16 floats], ...}`` or JSON Lines (line 1
``{"cam_pose": ...}``, then one ``{"object_<i>_visibility": v}`` per line); ``cam_pose`` is
camera -> world (returned as ``T_world_cam``; :mod:`dkpmv.data.robi` inverts it, once).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dkpmv.data.synthetic.writers import DEPTH_UNIT_MM

__all__ = [
    "RobiFormatError",
    "parse_json_or_jsonl",
    "read_view_file",
    "ViewRecord",
    "read_gt_file",
    "read_list_file",
    "load_image_file",
    "load_mask_file",
    "load_depth_file",
    "as_transform",
    "as_intrinsics",
    "GT_KEY",
    "GT_FILENAME",
    "LIST_FILENAME",
    "MASK_DIR",
    "MASK_PREFIX",
    "DEPTH_DIR",
    "DEPTH_PREFIX",
]

GT_FILENAME = "GT_world2obj.json"
LIST_FILENAME = "list.txt"
#: DKPMV extension: instance masks of test views at ``<Sensor folder>/Mask/MASK_<stem>.png``.
MASK_DIR = "Mask"
MASK_PREFIX = "MASK_"
#: Depth images of test views (ROBI's own layout; our writer adds them for renders).
DEPTH_DIR = "Depth"
DEPTH_PREFIX = "DEPTH_"

GT_KEY = re.compile(r"^Object_(\d+)$")
_VIS_KEY = re.compile(r"^object_(\d+)_visibility$", re.IGNORECASE)
#: Tolerance on R^T R = I and the last row (0, 0, 0, 1) of stored poses.
_RIGID_TOL = 1e-3


class RobiFormatError(ValueError):
    """A ROBI-layout file is missing or does not hold what the layout specifies."""


# --------------------------------------------------------------------------- parsing


def parse_json_or_jsonl(path: Path) -> dict:
    """Merge the objects of a plain-JSON or JSON Lines file into one dict.

    ROBI's own loader uses ``json.load`` in a bare ``except`` and silently returns nothing
    for JSON Lines; here the whole text is tried first, then every non-empty line.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise RobiFormatError(f"{path}: file not found (expected a JSON / JSON Lines file)"
                              ) from None
    except (OSError, UnicodeDecodeError) as e:
        raise RobiFormatError(f"{path}: cannot read as text ({e})") from e
    try:
        data = json.loads(text)
    except json.JSONDecodeError:
        data = _parse_json_lines(text, path)
    if not isinstance(data, dict) or not data:
        raise RobiFormatError(f"{path}: expected a non-empty JSON object, got {data!r:.80}")
    return data


def _parse_json_lines(text: str, path: Path) -> dict:
    merged: dict = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line:
            continue
        try:
            obj = json.loads(line)
            what = f"(got {type(obj).__name__})"
        except json.JSONDecodeError as e:
            obj, what = None, f"({e.msg})"
        if not isinstance(obj, dict):
            raise RobiFormatError(f"{path}:{lineno}: not valid JSON, nor a JSON Lines file of "
                                  f"one object per line {what}")
        merged.update(obj)
    return merged


def _finite_matrix(value, path: Path, key: str, n: int) -> np.ndarray:
    """An (n, n) float matrix from n*n row-major floats (or a nested list), else an error."""
    try:
        M = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        M = None
    if M is None or M.size != n * n or not np.all(np.isfinite(M)):
        raise RobiFormatError(f"{path}: {key!r} must be {n * n} finite floats "
                              f"(row-major {n}x{n}), got {value!r:.120}")
    return M.reshape(n, n)


def as_transform(value, path: Path, key: str) -> np.ndarray:
    """A rigid (4, 4) transform from 16 row-major floats (or a nested 4x4 list)."""
    T = _finite_matrix(value, path, key, 4)
    R = T[:3, :3]
    if (np.abs(T[3] - [0, 0, 0, 1]).max() > _RIGID_TOL
            or np.abs(R.T @ R - np.eye(3)).max() > _RIGID_TOL or np.linalg.det(R) < 0):
        raise RobiFormatError(f"{path}: {key!r} is not a rigid transform "
                              f"(rotation orthonormal, last row 0 0 0 1): {T.tolist()}")
    T[3] = [0.0, 0.0, 0.0, 1.0]
    return T


def as_intrinsics(value, path: Path, key: str = "cam_K") -> np.ndarray:
    K = _finite_matrix(value, path, key, 3)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or np.abs(K[2] - [0, 0, 1]).max() > 1e-9:
        raise RobiFormatError(f"{path}: {key!r} is not a pinhole intrinsic matrix: {K.tolist()}")
    return K


@dataclass(frozen=True, eq=False)
class ViewRecord:
    """Contents of one test-layout view JSON.

    Fields:
        T_world_cam: (4, 4) camera -> world (``cam_pose`` as stored).
        visibility: instance id -> visibility fraction in [0, 1].
        K: (3, 3) intrinsics from ``cam_K`` or None when absent.
    """

    T_world_cam: np.ndarray
    visibility: dict[int, float]
    K: np.ndarray | None


def read_view_file(path: Path) -> ViewRecord:
    """Parse a test-layout view JSON (plain JSON or JSON Lines)."""
    path = Path(path)
    data = parse_json_or_jsonl(path)
    if "cam_pose" not in data:
        raise RobiFormatError(f"{path}: missing 'cam_pose' (16 floats, camera -> world)")
    T_world_cam = as_transform(data["cam_pose"], path, "cam_pose")
    visibility = {}
    for key, value in data.items():
        m = _VIS_KEY.match(key)
        if m is None:
            continue
        try:
            v = float(value)
        except (TypeError, ValueError):
            v = float("nan")
        if not np.isfinite(v):
            raise RobiFormatError(f"{path}: {key!r} must be a finite number, got {value!r}")
        visibility[int(m.group(1))] = v
    K = as_intrinsics(data["cam_K"], path) if "cam_K" in data else None
    return ViewRecord(T_world_cam=T_world_cam, visibility=visibility, K=K)


def read_gt_file(path: Path) -> dict[int, np.ndarray]:
    """``GT_world2obj.json`` -> {instance id: T_world_obj (4, 4)}, ordered by id."""
    path = Path(path)
    data = parse_json_or_jsonl(path)
    poses = {}
    for key, value in data.items():
        m = GT_KEY.match(key)
        if m is None:
            continue
        poses[int(m.group(1))] = as_transform(value, path, key)
    if not poses:
        raise RobiFormatError(f"{path}: expected keys 'Object_<i>' with 16 floats each, "
                              f"found keys {list(data)[:8]}")
    return dict(sorted(poses.items()))


def read_list_file(path: Path) -> list[str]:
    """View stems of ``list.txt``, one per non-empty line, in file order (not contiguous)."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise RobiFormatError(f"{path}: file not found (expected one view stem per line)"
                              ) from None
    stems = [s.strip() for s in lines if s.strip()]
    if not stems:
        raise RobiFormatError(f"{path}: expected one view stem per line, file is empty")
    dup = sorted({s for s in stems if stems.count(s) > 1})
    if dup:
        raise RobiFormatError(f"{path}: duplicate view stems {dup}")
    return stems


# --------------------------------------------------------------------------- images


def load_image_file(path: Path, grayscale: bool | None = None) -> np.ndarray:
    """Read an image: (H, W) uint8 when ``grayscale`` (or stored so and ``None``), else RGB.

    Args:
        grayscale: True -> (H, W) (colour files converted); False -> (H, W, 3) RGB
            (gray files repeated); None -> as stored.
    """
    img = _read_unchanged(path, "image")
    if img.dtype != np.uint8:
        raise RobiFormatError(f"{path}: expected an 8-bit image, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim == 3:
        if grayscale:
            return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        return np.ascontiguousarray(img[..., ::-1])
    if grayscale is False:
        return np.repeat(img[..., None], 3, axis=2)
    return img


def _read_unchanged(path: Path, kind: str) -> np.ndarray:
    """The image file as stored (cv2.IMREAD_UNCHANGED); errors name the file and ``kind``."""
    path = Path(path)
    if not path.is_file():
        raise RobiFormatError(f"{path}: {kind} file not found")
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise RobiFormatError(f"{path}: cannot decode as an image")
    return img


def load_mask_file(path: Path) -> np.ndarray:
    """Instance-id mask (H, W) int32: channel 2 as OpenCV loads a colour PNG, else the plane."""
    m = _read_unchanged(path, "mask")
    if m.ndim == 3:
        if m.shape[2] < 3:
            raise RobiFormatError(f"{path}: expected a 1-, 3- or 4-channel mask, got {m.shape}")
        m = m[..., 2]
    return m.astype(np.int32)


def load_depth_file(path: Path) -> np.ndarray:
    """Depth image (H, W) float32 mm from a uint16 PNG in ROBI units (x ``DEPTH_UNIT_MM``)."""
    d = _read_unchanged(path, "depth")
    if d.ndim != 2 or d.dtype != np.uint16:
        raise RobiFormatError(f"{path}: expected a single-channel uint16 depth PNG, got "
                              f"{d.shape} {d.dtype}")
    return d.astype(np.float32) * np.float32(DEPTH_UNIT_MM)
