"""Typed configuration of the synthetic scene engine (physics, cameras, rendering).

All lengths in mm, angles in degrees. These dataclasses are also the Hydra schema of
``configs/render_synthetic.yaml`` (see :mod:`dkpmv.data.synthetic.render_synthetic`), so a
typo in a key fails at composition.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any

from dkpmv.data.sensors import SensorSpec

__all__ = ["SceneConfig", "CameraConfig", "RenderConfig", "EngineConfig", "SPLIT_BASE_SEED",
           "SPLIT_VIEWS", "merge_engine_overrides"]

#: Scene i of a split is rendered from seed ``SPLIT_BASE_SEED[split] + i``: the test piles
#: (100000+) never repeat training piles (0+). The one definition of the test split's seed.
SPLIT_BASE_SEED = {"train": 0, "test": 100_000}
#: Views per pile when not configured: one frame each of 4 for training, 8 for test scenes.
SPLIT_VIEWS = {"train": 4, "test": 8}


@dataclass
class SceneConfig:
    """A bin (floor + 4 walls) and a physics pile of one object type.

    Attributes:
        min_instances, max_instances: number of instances per scene, drawn uniformly
            (inclusive).
        bin_units: "diameter" (bin sizes below are multiples of the part's diameter, so
            every part gets a similarly dense pile) or "mm".
        bin_inner_x, bin_inner_y: inner size of the bin floor.
        bin_wall_height: wall height. bin_wall_thickness: wall thickness (always mm).
        drop_batch: instances released together; the next batch falls once the
            previous one has settled (keeps interpenetration and step counts low).
        drop_height: height above the bin rim of the lowest instance of a batch (mm).
        time_step: physics step (s). max_steps_per_batch: hard cap per batch.
        settle_speed: a batch has settled when every body moves slower than this
            (mm/s) and spins slower than ``settle_spin`` (rad/s).
        decomposition: "vhacd" (pybullet's V-HACD, cached per mesh) for concave parts
            or "hull" (one convex hull, fast, for tests).
        friction, restitution: contact parameters of parts and bin.
    """

    min_instances: int = 3
    max_instances: int = 20
    bin_units: str = "diameter"
    bin_inner_x: float = 4.0
    bin_inner_y: float = 3.2
    bin_wall_height: float = 1.5
    bin_wall_thickness: float = 8.0
    drop_batch: int = 5
    drop_height: float = 30.0
    time_step: float = 1.0 / 240.0
    max_steps_per_batch: int = 600
    settle_speed: float = 5.0
    settle_spin: float = 0.2
    decomposition: str = "vhacd"
    friction: float = 0.5
    restitution: float = 0.05

    def __post_init__(self) -> None:
        if not 1 <= self.min_instances <= self.max_instances:
            raise ValueError(
                f"SceneConfig: need 1 <= min_instances <= max_instances, got "
                f"{self.min_instances}, {self.max_instances}"
            )
        if self.decomposition not in ("vhacd", "hull"):
            raise ValueError(
                f"SceneConfig.decomposition: expected 'vhacd' or 'hull', got {self.decomposition!r}"
            )
        if self.bin_units not in ("diameter", "mm"):
            raise ValueError(
                f"SceneConfig.bin_units: expected 'diameter' or 'mm', got {self.bin_units!r}")
        if self.drop_batch < 1:
            raise ValueError(f"SceneConfig.drop_batch: expected >= 1, got {self.drop_batch}")


@dataclass
class CameraConfig:
    """Views on a spherical cap above the bin, looking at (a jittered point near) its centre.

    Attributes:
        min_distance, max_distance: camera-to-target distance (mm).
        max_tilt: largest angle between the viewing ray and the vertical (deg).
        target_jitter: uniform jitter of the look-at point in x/y (mm).
        max_roll: uniform roll about the optical axis in [-max_roll, max_roll] (deg).
    """

    min_distance: float = 300.0
    max_distance: float = 600.0
    max_tilt: float = 40.0
    target_jitter: float = 30.0
    max_roll: float = 180.0

    def __post_init__(self) -> None:
        if not 0 < self.min_distance <= self.max_distance:
            raise ValueError(
                f"CameraConfig: need 0 < min_distance <= max_distance, got "
                f"{self.min_distance}, {self.max_distance}"
            )
        if not 0 <= self.max_tilt < 90:
            raise ValueError(f"CameraConfig.max_tilt: expected [0, 90) deg, got {self.max_tilt}")


@dataclass
class RenderConfig:
    """Appearance randomisation and image resolution.

    Attributes:
        scale: resolution factor relative to the sensor (0.5 halves width and height; the
            intrinsics written to "cam_K" are scaled to match).
        metal_probability: chance a scene's parts are metal (else plastic).
        metal_roughness, metal_metalness, plastic_roughness: uniform ranges.
        base_gray: range of the parts' base colour (grey level in [0, 1]).
        bin_gray: range of the bin's grey level.
        num_lights: inclusive range of point lights above the bin.
        light_intensity: range of point-light intensity (pyrender units at mm scale).
        ambient: range of ambient light level.
        noise_std: range of additive Gaussian noise std (grey levels, 0..255).
        blur_probability: chance of a 3x3 Gaussian blur (defocus).
        table: put a large plane (random grey) under the bin instead of a black void.
        depth_tolerance: relative depth tolerance (fraction) to call a pixel of an
            instance's solo render visible in the full scene.
    """

    scale: float = 1.0
    metal_probability: float = 0.7
    metal_roughness: tuple[float, float] = (0.15, 0.5)
    metal_metalness: tuple[float, float] = (0.6, 1.0)
    plastic_roughness: tuple[float, float] = (0.3, 0.8)
    base_gray: tuple[float, float] = (0.45, 0.9)
    bin_gray: tuple[float, float] = (0.15, 0.6)
    num_lights: tuple[int, int] = (1, 3)
    light_intensity: tuple[float, float] = (2.0e5, 8.0e5)
    ambient: tuple[float, float] = (0.05, 0.3)
    noise_std: tuple[float, float] = (0.0, 4.0)
    blur_probability: float = 0.3
    table: bool = True
    depth_tolerance: float = 1.0e-4

    def __post_init__(self) -> None:
        if not self.scale > 0:
            raise ValueError(f"RenderConfig.scale: expected > 0, got {self.scale}")


@dataclass
class EngineConfig:
    """Everything one scene needs besides the object mesh and the seed.

    Attributes:
        sensor: the camera: a :class:`~dkpmv.data.sensors.SensorSpec` (a run's
            ``sensor_spec(cfg.sensor)``, so ``sensor.cx=...`` reaches the rendered
            ``cam_K``) or a sensor name ("ensenso" grayscale, "realsense" RGB).
        views: views rendered per pile (test scenes: the V views of one scene; training:
            each view becomes its own frame stem).
    """

    sensor: SensorSpec | str = "ensenso"
    views: int = 1
    scene: SceneConfig = field(default_factory=SceneConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    render: RenderConfig = field(default_factory=RenderConfig)


def merge_engine_overrides(engine: EngineConfig, overrides: Mapping[str, Any] | None,
                           where: str) -> EngineConfig:
    """``engine`` with ``overrides`` (nested mappings of :class:`EngineConfig` fields, e.g.
    ``{"scene": {"min_instances": 2}}``) merged on; the sub-configs are type-checked by
    OmegaConf. The sensor is not overridable here (it is the run's ``cfg.sensor``).

    Raises:
        ValueError: an unknown key or ``sensor``, named by its path under ``where``.
    """
    from omegaconf import OmegaConf

    overrides = dict(overrides or {})
    names = {f.name for f in fields(EngineConfig)} - {"sensor"}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; valid keys: {sorted(names)} "
                         "(the sensor is the run's cfg.sensor)")
    changes: dict[str, Any] = {}
    for key, value in overrides.items():
        current = getattr(engine, key)
        if is_dataclass(current):
            merged = OmegaConf.merge(OmegaConf.structured(current), value)
            changes[key] = OmegaConf.to_object(merged)
        else:  # views
            changes[key] = int(value)
    return replace(engine, **changes)
