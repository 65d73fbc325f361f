"""Typed configs of detector training (they back ``configs/train_detector.yaml``).

:class:`DetectorDataConfig` and :class:`DetectorTrainerConfig` extend the shared
:class:`~dkpmv.training.config.TrainingSetConfig` / :class:`~dkpmv.training.config.
TrainerConfig` (same training set, schedule, time budget, checkpointing and resume as the
keypoint network) with the detector's own defaults and fields.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from dkpmv.configs import typed_config
from dkpmv.detection.centernet import CenterNetConfig
from dkpmv.paths import PathsConfig
from dkpmv.training.config import SYNTHETIC_ROOT, TrainerConfig, TrainingSetConfig

__all__ = ["DetectorAugmentConfig", "DetectorDataConfig", "DetectorTrainerConfig",
           "TrainDetectorConfig", "register_configs"]


def _range(value: Any, name: str) -> tuple[float, float]:
    v = tuple(float(x) for x in value)
    if len(v) != 2 or v[0] > v[1]:
        raise ValueError(f"data.augment.{name}: expected a range [lo, hi], lo <= hi, got {value}")
    return v


@dataclass
class DetectorAugmentConfig:
    """Geometric and photometric augmentation of training canvases.

    Attributes:
        scale: range of the image scale factor (drawn log-uniformly).
        rotation_prob, rotation_deg: probability and range (+-deg) of an in-plane rotation.
        hflip_prob, vflip_prob: horizontal / vertical flip probabilities.
        focus_prob: probability that the canvas centre lies inside the union of the
            objects' boxes (else anywhere in the image: bin walls and floor as negatives).
        contrast_prob, contrast: contrast factor about the mean.
        brightness_prob, brightness: additive offset, intensity units (0..255).
        gamma_prob, gamma: gamma exponent on [0, 1] intensities.
        blur_prob, blur_sigma: Gaussian blur sigma, px.
        noise_prob, noise_std: Gaussian noise std, intensity units.
        highlight_prob, highlights, highlight_radius, highlight_gain: 1..n bright elliptic
            blobs (specular glints) of radius px and peak gain (intensity units).
        cutout_prob, cutout_holes, cutout_size: 1..n grey rectangles of side fraction of the
            canvas (occluders).
    """

    scale: tuple[float, float] = (0.75, 1.33)
    rotation_prob: float = 0.5
    rotation_deg: float = 180.0
    hflip_prob: float = 0.5
    vflip_prob: float = 0.5
    focus_prob: float = 0.85
    contrast_prob: float = 0.5
    contrast: tuple[float, float] = (0.6, 1.4)
    brightness_prob: float = 0.5
    brightness: tuple[float, float] = (-40.0, 40.0)
    gamma_prob: float = 0.5
    gamma: tuple[float, float] = (0.6, 1.6)
    blur_prob: float = 0.3
    blur_sigma: tuple[float, float] = (0.3, 1.5)
    noise_prob: float = 0.5
    noise_std: tuple[float, float] = (1.0, 10.0)
    highlight_prob: float = 0.3
    highlights: int = 4
    highlight_radius: tuple[float, float] = (1.5, 6.0)
    highlight_gain: tuple[float, float] = (80.0, 220.0)
    cutout_prob: float = 0.2
    cutout_holes: int = 3
    cutout_size: tuple[float, float] = (0.03, 0.12)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name.endswith("_prob") and not 0.0 <= float(v) <= 1.0:
                raise ValueError(f"data.augment.{f.name}: expected a probability, got {v}")
            if "tuple" in str(f.type):
                setattr(self, f.name, _range(v, f.name))
        if not self.scale[0] > 0:
            raise ValueError(f"data.augment.scale: expected > 0, got {self.scale}")
        for name in ("highlights", "cutout_holes"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"data.augment.{name}: expected >= 1")


@dataclass
class DetectorDataConfig(TrainingSetConfig):
    """:class:`~dkpmv.training.config.TrainingSetConfig` (root, val_fraction of the scenes,
    the small set rendered when missing) plus how canvases are made.

    Attributes:
        train_size: (W, H) of the training canvas, multiples of 32.
        min_visibility: positives need visibility x kept-mask fraction >= this; weaker
            instances are ignore regions.
        min_mask_pixels: positives need this many mask pixels on the canvas.
        valid_visibility: validation counts objects with visibility > this (the protocol's
            0.75); the others are ignore regions of the metrics.
        augment: :class:`DetectorAugmentConfig`; augmentation on/off with ``augment_on``.
        augment_on: False trains on un-augmented canvases (still randomly placed).
    """

    train_size: tuple[int, int] = (256, 256)
    min_visibility: float = 0.3
    min_mask_pixels: int = 20
    valid_visibility: float = 0.75
    augment: DetectorAugmentConfig = field(default_factory=DetectorAugmentConfig)
    augment_on: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.augment, Mapping) or hasattr(self.augment, "keys"):
            self.augment = typed_config(DetectorAugmentConfig, self.augment, "data.augment")
        self.train_size = tuple(int(x) for x in self.train_size)
        if len(self.train_size) != 2 or any(x < 32 or x % 32 for x in self.train_size):
            raise ValueError(f"data.train_size: expected [W, H], multiples of 32, got "
                             f"{self.train_size}")
        if not 0.0 <= self.min_visibility <= 1.0:
            raise ValueError(f"data.min_visibility: expected in [0, 1], got "
                             f"{self.min_visibility}")


@dataclass
class DetectorTrainerConfig(TrainerConfig):
    """:class:`~dkpmv.training.config.TrainerConfig` with the detector's defaults (6000
    steps of 8 canvases, lr 2e-3, 200 warm-up steps, cosine to 2 %, clip at 10, 4 panels;
    ``amp`` = bfloat16 autocast on CUDA GPUs that support it), plus validation settings.

    Attributes:
        val_max_views: cap on validation views (None = all held-out views).
        val_score_threshold: score threshold of the reported recall / precision (AP uses
            every detection above ``val_min_score``).
        val_min_score: decoding threshold during validation.
        val_nms_iou: box NMS during validation (None = none).
    """

    max_steps: int = 6000
    batch_size: int = 8
    lr: float = 2e-3
    warmup_steps: int = 200
    min_lr_ratio: float = 0.02
    grad_clip: float = 10.0
    num_panels: int = 4
    val_max_views: int | None = None
    val_score_threshold: float = 0.3
    val_min_score: float = 0.05
    val_nms_iou: float | None = 0.7


@dataclass
class TrainDetectorConfig:
    """Schema of configs/train_detector.yaml (object / sensor are their groups' nodes).

    Attributes:
        object: the ``configs/object`` node (``name`` = short object name).
        sensor: the ``configs/sensor`` node (which training folder, intrinsics fallback).
        model: :class:`~dkpmv.detection.centernet.CenterNetConfig` fields.
        resume: false, true (``<run_dir>/last.pt``) or a checkpoint path.
        run_dir: stable output folder; None = the Hydra run dir.
        trainer: :class:`DetectorTrainerConfig`. data: :class:`DetectorDataConfig`
            (``root`` = ``<paths.data_root>/synthetic``).
        paths: the ``configs/paths`` node: the meshes are ``paths.models_root``.
    """

    object: Any = None
    sensor: Any = None
    model: CenterNetConfig = field(default_factory=CenterNetConfig)
    resume: Any = False
    run_dir: str | None = None
    trainer: DetectorTrainerConfig = field(default_factory=DetectorTrainerConfig)
    data: DetectorDataConfig = field(
        default_factory=lambda: DetectorDataConfig(root=SYNTHETIC_ROOT))
    paths: PathsConfig = field(default_factory=PathsConfig)


def register_configs() -> None:
    """Register :class:`TrainDetectorConfig` as ``train_detector_schema`` (and the
    ``sensor`` and ``paths`` groups' schemas)."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.data.sensors import register_configs as register_sensors
    from dkpmv.paths import register_configs as register_paths

    ConfigStore.instance().store(name="train_detector_schema", node=TrainDetectorConfig)
    register_sensors()
    register_paths()
