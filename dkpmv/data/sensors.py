"""ROBI sensors: where their files live in a scene and their intrinsics (DESIGN.md §5).

One source of truth: :data:`SENSORS` below is the one place the two ROBI sensors' values
are written. ``configs/sensor/<name>.yaml`` only selects them (its defaults list names the
``sensor/<name>_spec`` node :func:`register_configs` stores, a mutable schema with these
values as defaults), so the composed ``cfg.sensor`` is a full, typed :class:`SensorSpec`
node (``sensor.cx=380`` reaches the run; ``sensor.cxx=1`` fails at composition) and
:func:`sensor_spec` turns it into the frozen spec. Code that needs a sensor by name (data
writers, renderers) calls :func:`get_sensor`, which reads no file: it works from an
installed package without the repository's ``configs/`` folder.

Why Python defaults and not the YAMLs as package data: the readers and writers live in the
NumPy layer and need the spec without Hydra; reading YAML package data would need a
second loader plus a ``package-data`` rule, and Hydra would still not see those files
without a search-path entry in every primary config.

Resolution scaling keeps pixel centres at integer coordinates: an image resized by ``s``
maps pixel ``u`` to ``(u + 0.5) * s - 0.5``, so ``f' = s f`` and ``c' = (c + 0.5) s - 0.5``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from dkpmv.configs import mutable_schema, typed_config
from dkpmv.geometry.camera import make_intrinsics
from dkpmv.io import to_container

__all__ = ["SensorSpec", "SENSORS", "SENSOR_NAMES", "get_sensor", "sensor_spec",
           "scale_intrinsics", "register_configs"]

@dataclass(frozen=True)
class SensorSpec:
    """A ROBI camera: file layout inside a scene and full-resolution pinhole intrinsics.

    Fields: the ``configs/sensor`` node's (``cfg.sensor``). Images of a view with stem ``s`` are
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


#: The two ROBI sensors (DESIGN.md §5): the one place their values are written.
SENSORS: dict[str, SensorSpec] = {
    # Ensenso N35 left camera (grayscale 1280x1024)
    "ensenso": SensorSpec(name="ensenso", folder="Ensenso", image_dir="Stereo",
                          image_prefix="LEFT_", image_ext=".bmp", grayscale=True,
                          width=1280, height=1024, fx=1083.097046, fy=1083.097046,
                          cx=379.326874, cy=509.437195),
    # Intel RealSense D415 colour camera (RGB 1280x720)
    "realsense": SensorSpec(name="realsense", folder="RealSense", image_dir="Color",
                            image_prefix="RGB_", image_ext=".bmp", grayscale=False,
                            width=1280, height=720, fx=923.844666, fy=923.844666,
                            cx=644.324097, cy=361.015259),
}
#: Sensors of ROBI, in the order of its folders.
SENSOR_NAMES = tuple(SENSORS)


def get_sensor(name: str | SensorSpec) -> SensorSpec:
    """The :class:`SensorSpec` for ``"ensenso"`` or ``"realsense"`` (case-insensitive); a
    spec is returned as is.

    Raises:
        ValueError: unknown name (lists the valid ones).
    """
    if isinstance(name, SensorSpec):
        return name
    key = str(name).lower()
    if key not in SENSORS:
        raise ValueError(f"sensor: unknown name {name!r}; expected one of {list(SENSOR_NAMES)}")
    return SENSORS[key]


def sensor_spec(node: Any) -> SensorSpec:
    """The frozen :class:`SensorSpec` of a composed ``cfg.sensor`` node (a mapping of its
    fields, e.g. with ``sensor.cx=...`` applied), a spec, or a sensor name.

    Raises:
        ValueError: a missing or unknown field, naming it.
    """
    if isinstance(node, (str, SensorSpec)):
        return get_sensor(node)
    values = to_container(node)
    if not isinstance(values, Mapping):
        raise ValueError(f"sensor: expected a configs/sensor node, got {type(node).__name__}")
    missing = [f.name for f in fields(SensorSpec) if f.name not in values]
    if missing:
        raise ValueError(f"sensor: missing fields {missing}")
    return typed_config(SensorSpec, values, "sensor")


def _schema(spec: SensorSpec) -> type:
    """A mutable dataclass with :class:`SensorSpec`'s fields and ``spec``'s values as
    defaults: the Hydra node of ``configs/sensor/<name>.yaml``."""
    return mutable_schema(
        SensorSpec, f"{spec.name.capitalize()}SensorNode",
        defaults={f.name: getattr(spec, f.name) for f in fields(SensorSpec)}, module=__name__,
        doc=f"Schema of configs/sensor/{spec.name}.yaml (SENSORS values).")


def register_configs() -> None:
    """Store ``sensor/<name>_spec`` for every sensor (what configs/sensor/*.yaml select);
    every app composing the ``sensor`` group calls this first."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    for name, spec in SENSORS.items():
        cs.store(group="sensor", name=f"{name}_spec", node=_schema(spec))
