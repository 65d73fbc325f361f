"""ROBI sensors: where their files live in a scene and their intrinsics (DESIGN.md §5).

One source of truth: the values are read from ``configs/sensor/<name>.yaml`` in the
repository (the same files Hydra composes), so a script's ``sensor=...`` group and the
library's :func:`get_sensor` can never disagree.

Resolution scaling keeps pixel centres at integer coordinates: an image resized by ``s``
maps pixel ``u`` to ``(u + 0.5) * s - 0.5``, so ``f' = s f`` and ``c' = (c + 0.5) s - 0.5``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import yaml

from dkpmv.geometry.camera import make_intrinsics

__all__ = ["SensorSpec", "get_sensor", "SENSOR_NAMES", "sensor_config_dir", "scale_intrinsics"]

#: Sensors of ROBI, in the order of its folders.
SENSOR_NAMES = ("ensenso", "realsense")


@dataclass(frozen=True)
class SensorSpec:
    """A ROBI camera: file layout inside a scene and full-resolution pinhole intrinsics.

    Fields mirror ``configs/sensor/<name>.yaml``. Images of a view with stem ``s`` are
    ``<scene>/<folder>/<image_dir>/<image_prefix><s><image_ext>``; the view JSON sits next
    to the image with the extension ``.json``.
    """

    name: str
    folder: str
    image_dir: str
    image_prefix: str
    image_ext: str
    grayscale: bool
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def K(self, scale: float = 1.0) -> np.ndarray:
        """Intrinsics (3, 3) for images resized by ``scale`` (1.0 = the sensor's resolution)."""
        return scale_intrinsics(make_intrinsics(self.fx, self.fy, self.cx, self.cy), scale)

    def image_size(self, scale: float = 1.0) -> tuple[int, int]:
        """``(width, height)`` in pixels of images resized by ``scale`` (rounded)."""
        _check_scale(scale)
        return int(round(self.width * scale)), int(round(self.height * scale))


def _check_scale(scale: float) -> None:
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale: expected a positive finite factor, got {scale!r}")


def scale_intrinsics(K: np.ndarray, scale: float) -> np.ndarray:
    """Intrinsics (3, 3) of an image resized by ``scale``, pixel centres at integers."""
    _check_scale(scale)
    K = np.array(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K: expected shape (3, 3), got {K.shape}")
    K[:2, :3] *= scale
    K[:2, 2] += 0.5 * scale - 0.5
    return K


def sensor_config_dir() -> Path:
    """``configs/sensor`` of the repository this package lives in."""
    return Path(__file__).resolve().parents[2] / "configs" / "sensor"


@functools.cache
def get_sensor(name: str) -> SensorSpec:
    """The :class:`SensorSpec` for ``"ensenso"`` or ``"realsense"`` (case-insensitive).

    Raises:
        ValueError: unknown name (lists the valid ones), or a missing/malformed yaml file
            (names the file and the field).
    """
    key = str(name).lower()
    if key not in SENSOR_NAMES:
        raise ValueError(f"sensor: unknown name {name!r}; expected one of {list(SENSOR_NAMES)}")
    path = sensor_config_dir() / f"{key}.yaml"
    if not path.is_file():
        raise ValueError(
            f"sensor {key!r}: expected its config at {path} (the package reads sensor "
            "intrinsics from the repository's configs/sensor/*.yaml)"
        )
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: not valid YAML ({e})") from e
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of sensor fields, got {type(data).__name__}")
    kwargs = {}
    for f in fields(SensorSpec):
        if f.name not in data:
            raise ValueError(f"{path}: missing field {f.name!r}")
        typ = {"str": str, "bool": bool, "int": int, "float": float}[str(f.type)]
        value = data[f.name]
        if typ is bool and not isinstance(value, bool):
            raise ValueError(f"{path}: field {f.name!r} must be true/false, got {value!r}")
        try:
            kwargs[f.name] = typ(value)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{path}: field {f.name!r} must be {typ.__name__}, got {value!r}"
                             ) from e
    spec = SensorSpec(**kwargs)
    if spec.name != key:
        raise ValueError(f"{path}: field 'name' is {spec.name!r}, expected {key!r}")
    return spec
