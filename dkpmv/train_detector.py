"""Training the built-in CenterNet detector on synthetic renders (scripts/train_detector.py).

One detector per object (one heatmap class), trained on the object's synthetic training set
(``<data.root>/<Obj>_synthetic``, DESIGN.md §5, rendered first when missing, as
:func:`dkpmv.train.ensure_training_set` does for the keypoint network). Whole scenes (piles)
are held out for validation (:func:`dkpmv.data.crops.split_frames`).

Training samples (:class:`DetectionFrameDataset`): one frame, warped by a random similarity
(scale, in-plane rotation, flips) onto a ``data.train_size`` canvas centred, most of the
time, inside the pile; boxes are recomputed from the warped instance mask
(:func:`dkpmv.data.boxes.boxes_from_mask`), so truncation and rotation are exact. An instance
is a positive when its visibility x the fraction of its mask kept by the crop is at least
``data.min_visibility`` and it keeps ``data.min_mask_pixels`` pixels; every other instance
with pixels becomes an *ignore region* of the heatmap loss (heavily occluded or cut parts
are neither positives nor negatives). Photometric augmentation: contrast, brightness,
gamma, blur, noise, specular highlights and cut-out occluders. Item ``i`` of epoch ``e``
draws from ``default_rng([seed, e, i])``.

Validation runs the detector on the full held-out views at their native resolution and
scores it with :mod:`dkpmv.eval.detection_metrics`: pooled AP50, recall and precision of
the valid objects (visibility > ``data.valid_visibility``); ``best.pt`` maximises AP50.

Schedule, checkpoints and resume follow :mod:`dkpmv.train`: AdamW, warm-up + cosine
(:func:`~dkpmv.train.warmup_cosine_factor`; with ``trainer.max_time_min`` it follows the
elapsed budget fraction, :func:`~dkpmv.train.budget_step`, so a time-stopped run ends
annealed), :class:`~dkpmv.train.ResumableBatchSampler` (batch b is a function of (seed, b)),
every RNG state in the checkpoint, atomic writes. A checkpoint holds ``model``,
``model_config``, ``preprocess``, ``object``, ``class_id`` (what
:class:`dkpmv.detection.learned.LearnedDetector` needs) plus the optimiser state, step,
RNGs, data split and the resolved config. Single process (no DDP).
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from dkpmv.data.boxes import boxes_from_mask
from dkpmv.detection.centernet import (
    CenterNet,
    CenterNetConfig,
    PreprocessConfig,
    centernet_loss,
    checkpoint_entries,
    config_dict,
    decode_output,
    encode_targets,
    preprocess_images,
)
from dkpmv.eval.detection_metrics import DetectionAccumulator, DetectionSummary, valid_gt_mask
from dkpmv.train import DataConfig, ensure_training_set, training_set_dir
from dkpmv.train_utils import (
    EpochItems,
    ResumableBatchSampler,
    budget_step,
    log_scalars,
    make_dataclass,
    resolve_device,
    resolve_run_dir,
    resume_path,
    rng_state,
    save_checkpoint_atomic,
    seed_everything,
    set_rng_state,
    to_container,
    warmup_cosine_factor,
)

__all__ = [
    "DetectorAugmentConfig",
    "DetectorDataConfig",
    "DetectorTrainerConfig",
    "TrainDetectorConfig",
    "DetectorTrainResult",
    "DetectionFrameDataset",
    "CanvasSample",
    "photometric_augment",
    "frame_ground_truth",
    "evaluate_detector",
    "draw_detection_panels",
    "train_detector",
    "register_configs",
]

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------
# Typed configs (they back configs/train_detector.yaml through the ConfigStore)
# --------------------------------------------------------------------------------------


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
class DetectorDataConfig:
    """Where the training frames come from and how samples are made.

    Attributes:
        root: folder holding ``<Obj>_synthetic`` (``<Obj>_synthetic_<sensor>`` for a sensor
            other than the Ensenso).
        models_root: real ``<Obj>.stl`` meshes for rendering a missing set; None = CAD.
        val_fraction: fraction of the scenes held out (at least one).
        train_size: (W, H) of the training canvas, multiples of 32.
        min_visibility: positives need visibility x kept-mask fraction >= this; weaker
            instances are ignore regions.
        min_mask_pixels: positives need this many mask pixels on the canvas.
        valid_visibility: validation counts objects with visibility > this (the protocol's
            0.75); the others are ignore regions of the metrics.
        augment: :class:`DetectorAugmentConfig`; augmentation on/off with ``augment_on``.
        augment_on: False trains on un-augmented canvases (still randomly placed).
        render_if_missing, render_scenes, render_views, render_scale, render_workers,
        render_engine: the small set rendered when the folder has no frame (as
            ``dkpmv.train.DataConfig``).
    """

    root: str = "data/synthetic"
    models_root: str | None = None
    val_fraction: float = 0.1
    train_size: tuple[int, int] = (256, 256)
    min_visibility: float = 0.3
    min_mask_pixels: int = 20
    valid_visibility: float = 0.75
    augment: DetectorAugmentConfig = field(default_factory=DetectorAugmentConfig)
    augment_on: bool = True
    render_if_missing: bool = True
    render_scenes: int = 20
    render_views: int = 4
    render_scale: float = 0.5
    render_workers: int = 2
    render_engine: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if isinstance(self.augment, Mapping) or hasattr(self.augment, "keys"):
            self.augment = make_dataclass(DetectorAugmentConfig, self.augment, "data.augment")
        self.train_size = tuple(int(x) for x in self.train_size)
        if len(self.train_size) != 2 or any(x < 32 or x % 32 for x in self.train_size):
            raise ValueError(f"data.train_size: expected [W, H], multiples of 32, got "
                             f"{self.train_size}")
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"data.val_fraction: expected in (0, 1), got {self.val_fraction}")
        if not 0.0 <= self.min_visibility <= 1.0:
            raise ValueError(f"data.min_visibility: expected in [0, 1], got "
                             f"{self.min_visibility}")


@dataclass
class DetectorTrainerConfig:
    """Optimisation, logging and checkpointing of a detector run.

    Attributes:
        max_steps: optimiser steps of the run (defines the LR schedule).
        batch_size: canvases per step.
        lr, weight_decay, betas: AdamW.
        warmup_steps, min_lr_ratio: linear warm-up, then cosine to ``min_lr_ratio * lr``.
        grad_clip: max global gradient norm (<= 0: off).
        amp: bfloat16 autocast on CUDA (ignored on CPU).
        num_workers: DataLoader workers (0 = main process).
        num_threads: torch intra-op threads; None = torch's default.
        log_every, val_every, ckpt_every: steps between scalar logs, validations (and best.pt
            updates) and last.pt writes; 0 = only at the end.
        max_time_min: wall-clock budget of the training loop (minutes), None = none.
        time_schedule: with a budget, the LR follows the larger of the step and the elapsed
            budget fraction (:func:`dkpmv.train.budget_step`).
        stop_at_step: end this invocation after this step (continue with resume=true).
        seed: model init, data order and augmentation.
        device: "auto" (cuda when present), "cpu", "cuda" or "cuda:<i>".
        val_max_views: cap on validation views (None = all held-out views).
        val_score_threshold: score threshold of the reported recall / precision (AP uses
            every detection above ``val_min_score``).
        val_min_score: decoding threshold during validation.
        val_nms_iou: box NMS during validation (None = none).
        num_panels: validation views drawn to TensorBoard (GT green, ignored yellow,
            predictions red).
        deterministic: torch deterministic algorithms.
    """

    max_steps: int = 6000
    batch_size: int = 8
    lr: float = 2e-3
    weight_decay: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    warmup_steps: int = 200
    min_lr_ratio: float = 0.02
    grad_clip: float = 10.0
    amp: bool = True
    num_workers: int = 2
    num_threads: int | None = None
    log_every: int = 20
    val_every: int = 500
    ckpt_every: int = 500
    max_time_min: float | None = None
    time_schedule: bool = True
    stop_at_step: int | None = None
    seed: int = 0
    device: str = "auto"
    val_max_views: int | None = None
    val_score_threshold: float = 0.3
    val_min_score: float = 0.05
    val_nms_iou: float | None = 0.7
    num_panels: int = 4
    deterministic: bool = False

    def __post_init__(self) -> None:
        for name in ("max_steps", "batch_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"trainer.{name}: expected >= 1, got {getattr(self, name)}")
        for name in ("warmup_steps", "num_workers", "log_every", "val_every", "ckpt_every",
                     "num_panels"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"trainer.{name}: expected >= 0, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"trainer.lr: expected > 0, got {self.lr}")
        if not 0.0 <= self.min_lr_ratio <= 1.0:
            raise ValueError(f"trainer.min_lr_ratio: expected in [0, 1], got {self.min_lr_ratio}")
        if self.device != "auto" and not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ValueError("trainer.device: expected 'auto', 'cpu', 'cuda' or 'cuda:<i>', "
                             f"got {self.device!r}")
        if self.stop_at_step is not None and int(self.stop_at_step) < 1:
            raise ValueError(f"trainer.stop_at_step: expected >= 1 or null, got "
                             f"{self.stop_at_step}")


@dataclass
class TrainDetectorConfig:
    """Schema of configs/train_detector.yaml (object / sensor are their groups' nodes).

    Attributes:
        object: the ``configs/object`` node (``name`` = short object name).
        sensor: the ``configs/sensor`` node (which training folder, intrinsics fallback).
        model: :class:`~dkpmv.detection.centernet.CenterNetConfig` fields.
        resume: false, true (``<run_dir>/last.pt``) or a checkpoint path.
        run_dir: stable output folder; None = the Hydra run dir.
    """

    object: Any = None
    sensor: Any = None
    model: CenterNetConfig = field(default_factory=CenterNetConfig)
    resume: Any = False
    run_dir: str | None = None
    trainer: DetectorTrainerConfig = field(default_factory=DetectorTrainerConfig)
    data: DetectorDataConfig = field(default_factory=DetectorDataConfig)


def register_configs() -> None:
    """Register :class:`TrainDetectorConfig` as ``train_detector_schema``."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.data.sensors import register_configs as register_sensors

    ConfigStore.instance().store(name="train_detector_schema", node=TrainDetectorConfig)
    register_sensors()


# --------------------------------------------------------------------------------------
# Samples
# --------------------------------------------------------------------------------------


def photometric_augment(image: np.ndarray, rng: np.random.Generator,
                        cfg: DetectorAugmentConfig) -> np.ndarray:
    """Photometric augmentation of a (H, W) or (H, W, 3) uint8 canvas; returns uint8."""
    x = image.astype(np.float32)
    H, W = x.shape[:2]
    if rng.random() < cfg.contrast_prob:
        mean = float(x.mean())
        x = (x - mean) * rng.uniform(*cfg.contrast) + mean
    if rng.random() < cfg.brightness_prob:
        x = x + rng.uniform(*cfg.brightness)
    if rng.random() < cfg.gamma_prob:
        x = 255.0 * (np.clip(x, 0, 255) / 255.0) ** rng.uniform(*cfg.gamma)
    if rng.random() < cfg.highlight_prob:
        n = int(rng.integers(1, cfg.highlights + 1))
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        centres = rng.uniform([0, 0], [W, H], (n, 2))
        radii = rng.uniform(*cfg.highlight_radius, (n, 2))
        gains = rng.uniform(*cfg.highlight_gain, n)
        for (cx, cy), (rx, ry), g in zip(centres, radii, gains):
            blob = np.exp(-0.5 * (((xx - cx) / rx) ** 2 + ((yy - cy) / ry) ** 2))
            x = x + (g * blob)[..., None] if x.ndim == 3 else x + g * blob
    if rng.random() < cfg.cutout_prob:
        n = int(rng.integers(1, cfg.cutout_holes + 1))
        for _ in range(n):
            h, w = np.maximum(1, np.round(rng.uniform(*cfg.cutout_size, 2) * [H, W])).astype(int)
            y0, x0 = int(rng.integers(0, H)), int(rng.integers(0, W))
            x[y0:y0 + h, x0:x0 + w] = rng.uniform(0, 255)
    if rng.random() < cfg.blur_prob:
        x = cv2.GaussianBlur(x, (0, 0), sigmaX=float(rng.uniform(*cfg.blur_sigma)))
    if rng.random() < cfg.noise_prob:
        x = x + rng.normal(0.0, rng.uniform(*cfg.noise_std), x.shape).astype(np.float32)
    return np.clip(np.round(x), 0, 255).astype(np.uint8)


def _similarity(rng: np.random.Generator, image_size: tuple[int, int],
                canvas: tuple[int, int], focus_box: np.ndarray | None,
                cfg: DetectorAugmentConfig) -> np.ndarray:
    """Random (2, 3) affine image px -> canvas px (scale, rotation, flips, placement)."""
    W, H = image_size
    cw, ch = canvas
    s = float(np.exp(rng.uniform(np.log(cfg.scale[0]), np.log(cfg.scale[1]))))
    theta = (np.deg2rad(rng.uniform(-cfg.rotation_deg, cfg.rotation_deg))
             if rng.random() < cfg.rotation_prob else 0.0)
    fx = -1.0 if rng.random() < cfg.hflip_prob else 1.0
    fy = -1.0 if rng.random() < cfg.vflip_prob else 1.0
    if focus_box is not None and rng.random() < cfg.focus_prob:
        c = rng.uniform(focus_box[:2], focus_box[2:])
    else:
        c = rng.uniform([-0.5, -0.5], [W - 0.5, H - 0.5])
    cos, sin = np.cos(theta), np.sin(theta)
    A = s * np.array([[cos, -sin], [sin, cos]]) @ np.diag([fx, fy])
    t = np.array([(cw - 1) / 2.0, (ch - 1) / 2.0]) - A @ c
    return np.concatenate([A, t[:, None]], axis=1)


def frame_ground_truth(mask: np.ndarray, instances: Sequence[Any]
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Boxes (G, 4) xyxy px (NaN: no pixels), visibility (G,), mask ids (G,) and mask pixel
    counts (G,) of a frame's instances with ``mask_id`` > 0."""
    inst = [i for i in instances if i.mask_id > 0]
    ids = np.array([i.mask_id for i in inst], dtype=np.int64)
    vis = np.array([i.visibility for i in inst], dtype=np.float64)
    if not len(ids):
        return np.zeros((0, 4)), vis, ids, np.zeros(0, np.int64)
    counts = np.bincount(np.clip(mask.ravel(), 0, None), minlength=int(ids.max()) + 1)[ids]
    return boxes_from_mask(mask, ids), vis, ids, counts


@dataclass
class CanvasSample:
    """One training canvas before target encoding.

    Fields:
        canvas: (H, W) or (H, W, 3) uint8 (H, W from ``data.train_size``).
        boxes: (P, 4) positive boxes, canvas px, by ascending visibility.
        ignore_boxes: (Q, 4) boxes of the instances treated as ignore regions.
        affine: (2, 3) image px -> canvas px.
    """

    canvas: np.ndarray
    boxes: np.ndarray
    ignore_boxes: np.ndarray
    affine: np.ndarray


class DetectionFrameDataset(torch.utils.data.Dataset):
    """Augmented training canvases of synthetic frames with CenterNet targets.

    Args:
        frames: ``(obj_dir, SyntheticFrame)`` pairs (:func:`dkpmv.data.crops.load_frames`).
        data: :class:`DetectorDataConfig` (canvas size, visibility rules, augmentation).
        model: the :class:`CenterNetConfig` whose targets are encoded.
        preprocess: the network-input normalisation.
        seed: base seed of the per-item generators.

    Items (dict of tensors; (W, H) = ``data.train_size``, Hf = H / 4, Wf = W / 4):
        image float32 (C, H, W); heatmap, weight float32 (num_classes, Hf, Wf); size,
        offset float32 (2, Hf, Wf); reg_mask float32 (Hf, Wf); boxes float32 (32, 4) the
        first 32 positive boxes (NaN padding, for drawing); index int64 ().
    """

    MAX_BOXES = 32

    def __init__(self, frames: Sequence[tuple[Path, Any]], data: DetectorDataConfig,
                 model: CenterNetConfig, preprocess: PreprocessConfig, seed: int = 0) -> None:
        self.frames = list(frames)
        self.data = data
        self.model = model
        self.preprocess = preprocess
        self.seed = int(seed)
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.frames)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def item_rng(self, index: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, self.epoch, int(index)])

    def sample(self, index: int) -> CanvasSample:
        """The augmented canvas of item ``index`` in the current epoch, with its boxes."""
        rng = self.item_rng(index)
        _, frame = self.frames[index]
        image = frame.load_image(grayscale=self.preprocess.grayscale)
        mask = frame.load_mask()
        if mask.shape != image.shape[:2]:
            raise ValueError(f"{frame.mask_path}: mask shape {mask.shape} differs from image "
                             f"shape {image.shape[:2]} of {frame.image_path}")
        boxes, vis, ids, counts = frame_ground_truth(mask, frame.instances)
        present = np.all(np.isfinite(boxes), axis=1)
        focus = None
        if present.any():
            b = boxes[present]
            focus = np.concatenate([b[:, :2].min(0), b[:, 2:].max(0)])
        cw, ch = self.data.train_size
        A = _similarity(rng, (image.shape[1], image.shape[0]), (cw, ch), focus,
                        self.data.augment)
        canvas = cv2.warpAffine(image, A, (cw, ch), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE)
        warped = cv2.warpAffine(mask.astype(np.uint16), A, (cw, ch), flags=cv2.INTER_NEAREST,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0).astype(np.int32)
        if self.data.augment_on:
            canvas = photometric_augment(canvas, rng, self.data.augment)
        if not len(ids):
            return CanvasSample(canvas, np.zeros((0, 4)), np.zeros((0, 4)), A)
        s2 = abs(float(np.linalg.det(A[:, :2])))
        kept = np.bincount(warped.ravel(), minlength=int(ids.max()) + 1)[ids]
        frac = np.clip(kept / np.maximum(counts * s2, 1e-9), 0.0, 1.0)
        wboxes = boxes_from_mask(warped, ids)
        has = np.all(np.isfinite(wboxes), axis=1)
        pos = has & (vis * frac >= self.data.min_visibility) & (
            kept >= self.data.min_mask_pixels)
        order = np.flatnonzero(pos)[np.argsort(vis[pos], kind="stable")]
        return CanvasSample(canvas, wboxes[order], wboxes[has & ~pos], A)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        sample = self.sample(index)
        canvas, pos, ign = sample.canvas, sample.boxes, sample.ignore_boxes
        t = encode_targets(pos, self.data.train_size, self.model, ignore_boxes=ign)
        boxes = np.full((self.MAX_BOXES, 4), np.nan, np.float32)
        boxes[:min(len(pos), self.MAX_BOXES)] = pos[:self.MAX_BOXES]
        return {
            "image": preprocess_images([canvas], self.preprocess, scale=1.0).tensor[0],
            "heatmap": torch.from_numpy(t.heatmap),
            "weight": torch.from_numpy(t.weight),
            "size": torch.from_numpy(t.size),
            "offset": torch.from_numpy(t.offset),
            "reg_mask": torch.from_numpy(t.reg_mask),
            "boxes": torch.from_numpy(boxes),
            "index": torch.tensor(index, dtype=torch.int64),
        }


# --------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------


@torch.no_grad()
def evaluate_detector(model: CenterNet, frames: Sequence[tuple[Path, Any]],
                      preprocess: PreprocessConfig, *, valid_visibility: float = 0.75,
                      score_threshold: float = 0.3, min_score: float = 0.05,
                      nms_iou: float | None = 0.7, max_views: int | None = None,
                      panels: int = 0, device: torch.device | str | None = None
                      ) -> tuple[DetectionSummary, np.ndarray | None]:
    """Pooled AP50 / recall / precision of ``model`` on full synthetic views.

    Args:
        model: the detector (run in eval mode, its mode restored afterwards).
        frames: ``(obj_dir, SyntheticFrame)`` pairs; ground truth from their masks.
        preprocess: input normalisation (no resizing: views at their native size).
        valid_visibility: objects with visibility > this are the positives; the others
            are ignore regions (:mod:`dkpmv.eval.detection_metrics`).
        score_threshold: of the reported recall / precision.
        min_score: decoding threshold (AP ranks every detection above it).
        nms_iou: box NMS after decoding (None = none).
        max_views: evaluate at most this many views.
        panels: also draw the first ``panels`` views (:func:`draw_detection_panels`).

    Returns:
        (summary, (P, H, W, 3) uint8 panels or None).
    """
    was_training = model.training
    model.eval()
    if device is None:
        device = next(model.parameters()).device
    acc = DetectionAccumulator(visibility_threshold=valid_visibility,
                               score_threshold=score_threshold)
    drawn = []
    try:
        for k, (_, frame) in enumerate(frames):
            if max_views is not None and k >= max_views:
                break
            image = frame.load_image(grayscale=preprocess.grayscale)
            gt, vis, _, _ = frame_ground_truth(frame.load_mask(), frame.instances)
            batch = preprocess_images([image], preprocess, scale=1.0)
            out = model(batch.tensor.to(device))
            det = decode_output(out, score_threshold=min_score, nms_iou=nms_iou,
                                image_size=batch.sizes[0])[0]
            acc.add_view(det.boxes, det.scores, gt, vis)
            if len(drawn) < panels:
                keep = det.scores >= score_threshold
                drawn.append(draw_detection_panels(
                    image, gt, valid_gt_mask(vis, valid_visibility), det.boxes[keep],
                    det.scores[keep]))
    finally:
        model.train(was_training)
    if acc.summary().num_views == 0:
        raise ValueError("frames: no validation views to evaluate")
    return acc.summary(), (np.stack(drawn) if drawn else None)


def draw_detection_panels(image: np.ndarray, gt_boxes: np.ndarray, gt_valid: np.ndarray,
                          boxes: np.ndarray, scores: np.ndarray) -> np.ndarray:
    """One view with ground-truth boxes (green valid, yellow ignored) and detections (red,
    score printed); returns (H, W, 3) uint8 RGB."""
    rgb = image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2)
    canvas = np.ascontiguousarray(rgb.copy())

    def rect(b, colour, thick):
        p0 = (int(round(b[0] + 0.5)), int(round(b[1] + 0.5)))
        p1 = (int(round(b[2] - 0.5)), int(round(b[3] - 0.5)))
        cv2.rectangle(canvas, p0, p1, colour, thick)

    for b, ok in zip(np.asarray(gt_boxes).reshape(-1, 4), np.asarray(gt_valid).reshape(-1)):
        if np.all(np.isfinite(b)):
            rect(b, (0, 220, 0) if ok else (230, 230, 0), 1)
    for b, s in zip(np.asarray(boxes).reshape(-1, 4), np.asarray(scores).reshape(-1)):
        rect(b, (255, 40, 40), 1)
        cv2.putText(canvas, f"{s:.2f}", (int(b[0]), max(int(b[1]) - 2, 8)),
                    cv2.FONT_HERSHEY_PLAIN, 0.7, (255, 40, 40), 1, cv2.LINE_AA)
    return canvas


# --------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------


@dataclass
class DetectorTrainResult:
    """What a detector training run produced.

    Attributes:
        run_dir: output folder (``last.pt``, ``best.pt``, ``tb/``, ``metrics.json``).
        last_checkpoint, best_checkpoint: ``run_dir/last.pt`` and ``best.pt`` (None if
            never validated).
        step: optimiser steps in total; start_step: where this invocation began.
        stopped_early: max_time_min or stop_at_step ended it before max_steps.
        best_ap50: validation AP50 of best.pt.
        final_metrics: validation at the last step.
        last_loss: training loss of the last step; last_lr: its learning rate.
        images_per_second: training canvases per second of this invocation.
        wall_time_s: wall time of this invocation.
    """

    run_dir: Path
    last_checkpoint: Path
    best_checkpoint: Path | None
    step: int
    start_step: int
    stopped_early: bool
    best_ap50: float | None
    final_metrics: DetectionSummary | None
    last_loss: float
    last_lr: float
    images_per_second: float
    wall_time_s: float


@dataclass
class _Built:
    data: DetectorDataConfig
    model_config: CenterNetConfig
    preprocess: PreprocessConfig
    obj: Any
    train_set: DetectionFrameDataset
    val_frames: list
    split: dict[str, list[str]]


def _build(cfg: Any, tcfg: DetectorTrainerConfig,
           split: Mapping[str, list[str]] | None) -> _Built:
    from dkpmv.data.crops import load_frames, split_frames
    from dkpmv.objects import get_object

    data = make_dataclass(DetectorDataConfig, cfg.get("data"), "data")
    model_config = make_dataclass(CenterNetConfig, cfg.get("model"), "model")
    obj_node = cfg.get("object")
    obj_name = obj_node.get("name") if hasattr(obj_node, "get") else obj_node
    if not obj_name:
        raise ValueError("object: expected an object config with a 'name' (e.g. object=gear)")
    models_root = data.models_root
    if models_root is None and hasattr(obj_node, "get"):
        models_root = obj_node.get("models_root")
    obj = get_object(str(obj_name), models_root)
    sensor_node = cfg.get("sensor")
    sensor = str(sensor_node.get("name", "ensenso")) if hasattr(sensor_node, "get") else "ensenso"
    render = DataConfig(root=data.root, models_root=models_root,
                        render_if_missing=data.render_if_missing,
                        render_scenes=data.render_scenes, render_views=data.render_views,
                        render_scale=data.render_scale, render_workers=data.render_workers,
                        render_engine=dict(to_container(data.render_engine) or {}))
    ensure_training_set(render, obj, sensor, data_seed=tcfg.seed)
    obj_dir = training_set_dir(render, obj, sensor)
    frames = load_frames(obj_dir, sensor)
    if split is None:
        train_frames, val_frames = split_frames(frames, data.val_fraction, seed=tcfg.seed)
    else:
        by_stem = {f.stem: (o, f) for o, f in frames}
        missing = sorted((set(split["train"]) | set(split["val"])) - set(by_stem))
        if missing:
            raise FileNotFoundError(f"{obj_dir}: frames of the resumed run's data split are "
                                    f"missing: {missing[:5]}")
        train_frames = [by_stem[s] for s in split["train"]]
        val_frames = [by_stem[s] for s in split["val"]]
    if not train_frames or not val_frames:
        raise ValueError(f"{obj_dir}: {len(train_frames)} training / {len(val_frames)} "
                         f"validation frames (whole scenes are held out, data.val_fraction="
                         f"{data.val_fraction}); render more scenes")
    grayscale = model_config.in_channels == 1
    width = int(train_frames[0][1].load_image().shape[1])
    preprocess = PreprocessConfig(grayscale=grayscale, size_divisor=model_config.size_divisor,
                                  train_width=width)
    train_set = DetectionFrameDataset(train_frames, data, model_config, preprocess, tcfg.seed)
    return _Built(data, model_config, preprocess, obj, train_set, val_frames,
                  {"train": [f.stem for _, f in train_frames],
                   "val": [f.stem for _, f in val_frames]})


def _write_metrics_json(path: Path, step: int, best: float | None,
                        metrics: DetectionSummary | None) -> None:
    payload = {"step": step, "best_ap50": best,
               "final": metrics.scalars() if metrics is not None else None}
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(payload, indent=2, allow_nan=True))
    os.replace(tmp, path)


def train_detector(cfg: Any, *, run_dir: str | os.PathLike | None = None) -> DetectorTrainResult:
    """Train the CenterNet detector for one object as configured by configs/train_detector.yaml.

    Args:
        cfg: the composed Hydra config (or a plain mapping of the same shape).
        run_dir: output folder; default ``cfg.run_dir``, else the Hydra run dir.

    Writes ``last.pt`` / ``best.pt`` (see the module docstring), ``tb/`` TensorBoard
    events (train/loss terms, lr, val/ap50, val/recall, ..., val/detections images) and
    ``metrics.json``.
    """
    from omegaconf import OmegaConf
    from torch.utils.tensorboard import SummaryWriter
    from tqdm.auto import tqdm

    if not OmegaConf.is_config(cfg):
        cfg = OmegaConf.create(cfg)
    run_path = resolve_run_dir(cfg, run_dir)
    tcfg = make_dataclass(DetectorTrainerConfig, cfg.get("trainer"), "trainer")
    device = resolve_device(tcfg.device, 0)
    t_start = time.monotonic()
    if tcfg.num_threads is not None:
        torch.set_num_threads(int(tcfg.num_threads))
    if tcfg.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
    seed_everything(tcfg.seed)
    resume_from = resume_path(cfg.get("resume"), run_path)
    ckpt = (torch.load(resume_from, map_location="cpu", weights_only=True)
            if resume_from is not None else None)
    b = _build(cfg, tcfg, ckpt.get("data_split") if ckpt else None)
    cfg_dict = OmegaConf.to_container(cfg, resolve=True)

    model = CenterNet(b.model_config).to(device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, betas=tuple(tcfg.betas),
                                  weight_decay=tcfg.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: warmup_cosine_factor(s, tcfg.max_steps, tcfg.warmup_steps,
                                                  tcfg.min_lr_ratio))
    use_amp = bool(tcfg.amp) and device.type == "cuda" and torch.cuda.is_bf16_supported()
    step, best = 0, None
    if ckpt is not None:
        if ckpt.get("model_config") != config_dict(b.model_config):
            raise ValueError(f"resume={resume_from}: the checkpoint's model_config "
                             f"{ckpt.get('model_config')} differs from this run's "
                             f"{config_dict(b.model_config)}")
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        step, best = int(ckpt["step"]), ckpt.get("best_ap50")
        set_rng_state(ckpt["rng"])
        log.info("resumed from %s at step %d", resume_from, step)
    start_step = step

    sampler = ResumableBatchSampler(len(b.train_set), tcfg.batch_size, tcfg.seed,
                                    start_batch=step, with_epoch=True)
    loader = torch.utils.data.DataLoader(
        EpochItems(b.train_set), batch_sampler=sampler, num_workers=tcfg.num_workers,
        pin_memory=device.type == "cuda", generator=torch.Generator().manual_seed(tcfg.seed),
        prefetch_factor=2 if tcfg.num_workers > 0 else None)
    run_path.mkdir(parents=True, exist_ok=True)
    writer = SummaryWriter(str(run_path / "tb"), purge_step=step + 1 if step else None)
    if step == 0:
        writer.add_text("config", "```\n" + OmegaConf.to_yaml(cfg_dict) + "\n```", 0)
    log.info("training the %s detector: %d train / %d val views, canvas %s, device %s -> %s",
             b.obj.name, len(b.train_set), len(b.val_frames), b.data.train_size, device,
             run_path)

    def validate(at_step: int) -> DetectionSummary:
        summary, panels = evaluate_detector(
            model, b.val_frames, b.preprocess, valid_visibility=b.data.valid_visibility,
            score_threshold=tcfg.val_score_threshold, min_score=tcfg.val_min_score,
            nms_iou=tcfg.val_nms_iou, max_views=tcfg.val_max_views, panels=tcfg.num_panels,
            device=device)
        log_scalars(writer, {f"val/{k}": v for k, v in summary.scalars().items()}, at_step)
        if panels is not None:
            writer.add_images("val/detections_gt_green_pred_red", panels, at_step,
                              dataformats="NHWC")
        return summary

    def checkpoint(at_step: int, name: str) -> Path:
        payload = {
            **checkpoint_entries(model, b.preprocess, b.obj.name, b.obj.obj_id - 1),
            "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
            "step": int(at_step), "best_ap50": best, "rng": rng_state(),
            "data_split": b.split, "config": cfg_dict,
        }
        return save_checkpoint_atomic(payload, run_path / name)

    stop_at = min(tcfg.max_steps, tcfg.stop_at_step or tcfg.max_steps)
    bar = tqdm(total=tcfg.max_steps, initial=step, desc=f"detector {b.obj.name}",
               dynamic_ncols=True, unit="step")
    model.train()
    it = iter(loader)
    last_loss = last_lr = float("nan")
    metrics = None
    stopped_early = False
    seen = 0
    t_loop = t_log = time.monotonic()
    seen_since_log = 0
    time_schedule = tcfg.max_time_min is not None and tcfg.time_schedule
    keys = ("heatmap", "weight", "size", "offset", "reg_mask")
    while step < stop_at:
        batch = next(it)
        images = batch["image"].to(device, non_blocking=True)
        targets = {k: batch[k].to(device, non_blocking=True) for k in keys}
        with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=use_amp):
            out = model(images)
        losses = centernet_loss(out, targets, b.model_config)
        if not torch.isfinite(losses.total):
            raise FloatingPointError(f"non-finite training loss at step {step + 1}: "
                                     f"{losses.as_dict()}")
        optimizer.zero_grad(set_to_none=True)
        losses.total.backward()
        if tcfg.grad_clip > 0:
            grad_norm = float(torch.nn.utils.clip_grad_norm_(model.parameters(), tcfg.grad_clip))
        else:
            grad_norm = float("nan")
        if time_schedule:
            pos = budget_step(step, time.monotonic() - t_loop, tcfg.max_steps, tcfg.max_time_min)
            factor = warmup_cosine_factor(pos, tcfg.max_steps, tcfg.warmup_steps,
                                          tcfg.min_lr_ratio)
            for group in optimizer.param_groups:
                group["lr"] = tcfg.lr * factor
        last_lr = optimizer.param_groups[0]["lr"]
        optimizer.step()
        scheduler.step()
        step += 1
        n = images.shape[0]
        seen += n
        seen_since_log += n
        bar.update(1)
        if step % max(tcfg.log_every, 1) == 0 or step == stop_at:
            now = time.monotonic()
            last_loss = float(losses.total.detach())
            scalars = losses.as_dict("train/")
            scalars.update({"train/lr": last_lr, "train/grad_norm": grad_norm,
                            "train/objects_per_image": losses.num_objects / n,
                            "train/images_per_s": seen_since_log / max(now - t_log, 1e-9)})
            log_scalars(writer, scalars, step)
            bar.set_postfix(loss=f"{last_loss:.3f}", lr=f"{last_lr:.2e}")
            t_log, seen_since_log = now, 0
        out_of_time = (tcfg.max_time_min is not None
                       and time.monotonic() - t_loop > 60.0 * tcfg.max_time_min)
        final = step == stop_at or out_of_time
        if final or (tcfg.val_every and step % tcfg.val_every == 0):
            metrics = validate(step)
            ap = metrics.ap50 if math.isfinite(metrics.ap50) else -1.0  # no valid objects
            improved = best is None or ap > best
            if improved:
                best = ap
            writer.flush()
            log.info("step %d: val AP50 %.3f, recall %.3f, precision %.3f (best AP50 %.3f)",
                     step, metrics.ap50, metrics.recall, metrics.precision, best)
            if improved:
                checkpoint(step, "best.pt")
        if final or (tcfg.ckpt_every and step % tcfg.ckpt_every == 0):
            checkpoint(step, "last.pt")
        if out_of_time and step < stop_at:
            stopped_early = True
            log.info("max_time_min=%s reached at step %d; last.pt written", tcfg.max_time_min,
                     step)
            break
    stopped_early = stopped_early or step < tcfg.max_steps
    bar.close()
    loop_time = time.monotonic() - t_loop
    if step == start_step:
        checkpoint(step, "last.pt")
    if metrics is None:
        metrics = validate(step)
    writer.close()
    _write_metrics_json(run_path / "metrics.json", step, best, metrics)
    best_path = run_path / "best.pt"
    return DetectorTrainResult(
        run_dir=run_path, last_checkpoint=run_path / "last.pt",
        best_checkpoint=best_path if best_path.is_file() else None, step=step,
        start_step=start_step, stopped_early=stopped_early, best_ap50=best,
        final_metrics=metrics, last_loss=last_loss, last_lr=last_lr,
        images_per_second=seen / max(loop_time, 1e-9),
        wall_time_s=time.monotonic() - t_start)
