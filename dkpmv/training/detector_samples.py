"""Detector training samples: a synthetic frame warped by a random similarity onto a
training canvas, photometrically augmented, with CenterNet targets.

One frame, warped by a random similarity (scale, in-plane rotation, flips) onto a
``data.train_size`` canvas centred, most of the time, inside the pile; boxes are
recomputed from the warped instance mask (:func:`dkpmv.data.boxes.boxes_from_mask`), so
truncation and rotation are exact. An instance is a positive when its visibility x the
fraction of its mask kept by the crop is at least ``data.min_visibility`` and it keeps
``data.min_mask_pixels`` pixels; every other instance with pixels becomes an *ignore
region* of the heatmap loss (heavily occluded or cut parts are neither positives nor
negatives). Photometric augmentation: contrast, brightness, gamma, blur, noise, specular
highlights and cut-out occluders. Item ``i`` of epoch ``e`` draws from
``default_rng([seed, e, i])``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from dkpmv.data.boxes import boxes_from_mask
from dkpmv.data.frame_cache import FrameCache
from dkpmv.detection.centernet import (
    CenterNetConfig,
    PreprocessConfig,
    encode_targets,
    preprocess_images,
)
from dkpmv.training.detector_config import DetectorAugmentConfig, DetectorDataConfig

__all__ = ["CanvasSample", "DetectionFrameDataset", "frame_ground_truth", "photometric_augment"]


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


def projected_origins(frame: Any, mask_ids: np.ndarray) -> np.ndarray:
    """(G, 2) image px of the object-frame origins of the frame's instances with these mask
    ids (the order of ``mask_ids``), NaN where an origin is not in front of the camera."""
    by_id = {inst.mask_id: k for k, inst in enumerate(frame.instances)}
    if not len(mask_ids):
        return np.zeros((0, 2))
    t = frame.T_cam_obj()[[by_id[int(i)] for i in mask_ids], :3, 3]   # (G, 3) mm, camera
    uvw = t @ np.asarray(frame.K, dtype=np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = uvw[:, :2] / uvw[:, 2:]
    uv[t[:, 2] <= 0] = np.nan
    return uv


@dataclass
class CanvasSample:
    """One training canvas before target encoding.

    Fields:
        canvas: (H, W) or (H, W, 3) uint8 (H, W from ``data.train_size``).
        boxes: (P, 4) positive boxes, canvas px, by ascending visibility.
        ignore_boxes: (Q, 4) boxes of the instances treated as ignore regions.
        affine: (2, 3) image px -> canvas px.
        centres, ignore_centres: (P, 2) / (Q, 2) the same instances' projected object
            origins, canvas px (the box centre where the origin is behind the camera);
            None unless the model's peaks mark origins (``center="origin"``).
    """

    canvas: np.ndarray
    boxes: np.ndarray
    ignore_boxes: np.ndarray
    affine: np.ndarray
    centres: np.ndarray | None = None
    ignore_centres: np.ndarray | None = None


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
        offset float32 (2, Hf, Wf); reg_mask float32 (Hf, Wf); with ``model.center ==
        "origin"`` also shift float32 (2, Hf, Wf); boxes float32 (32, 4) the first 32
        positive boxes (NaN padding, for drawing); index int64 ().
    """

    MAX_BOXES = 32

    def __init__(self, frames: Sequence[tuple[Path, Any]], data: DetectorDataConfig,
                 model: CenterNetConfig, preprocess: PreprocessConfig, seed: int = 0,
                 frame_cache_mb: float = 0.0) -> None:
        self.frames = list(frames)
        # decoded image, mask and per-instance boxes of each frame (dkpmv.data.frame_cache)
        self.frame_cache = FrameCache(frame_cache_mb)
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

    def _load_frame(self, index: int) -> tuple[np.ndarray, ...]:
        """(image, mask, boxes, visibility, ids, pixel counts) of frame ``index``."""
        _, frame = self.frames[index]
        image = frame.load_image(grayscale=self.preprocess.grayscale)
        mask = frame.load_mask()
        if mask.shape != image.shape[:2]:
            raise ValueError(f"{frame.mask_path}: mask shape {mask.shape} differs from image "
                             f"shape {image.shape[:2]} of {frame.image_path}")
        return (image, mask, *frame_ground_truth(mask, frame.instances))

    def sample(self, index: int) -> CanvasSample:
        """The augmented canvas of item ``index`` in the current epoch, with its boxes."""
        rng = self.item_rng(index)
        image, mask, boxes, vis, ids, counts = self.frame_cache.get(
            index, lambda: self._load_frame(index))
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
            return CanvasSample(canvas, np.zeros((0, 4)), np.zeros((0, 4)), A,
                                np.zeros((0, 2)), np.zeros((0, 2)))
        s2 = abs(float(np.linalg.det(A[:, :2])))
        kept = np.bincount(warped.ravel(), minlength=int(ids.max()) + 1)[ids]
        frac = np.clip(kept / np.maximum(counts * s2, 1e-9), 0.0, 1.0)
        wboxes = boxes_from_mask(warped, ids)
        has = np.all(np.isfinite(wboxes), axis=1)
        pos = has & (vis * frac >= self.data.min_visibility) & (
            kept >= self.data.min_mask_pixels)
        order = np.flatnonzero(pos)[np.argsort(vis[pos], kind="stable")]
        if self.model.center != "origin":
            return CanvasSample(canvas, wboxes[order], wboxes[has & ~pos], A)
        origins = projected_origins(self.frames[index][1], ids) @ A[:, :2].T + A[:, 2]
        bad = ~np.all(np.isfinite(origins), axis=1)   # no origin in front: the box centre
        origins[bad] = (wboxes[bad, :2] + wboxes[bad, 2:]) / 2
        return CanvasSample(canvas, wboxes[order], wboxes[has & ~pos], A, origins[order],
                            origins[has & ~pos])

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        sample = self.sample(index)
        canvas, pos, ign = sample.canvas, sample.boxes, sample.ignore_boxes
        t = encode_targets(pos, self.data.train_size, self.model, ignore_boxes=ign,
                           centres=sample.centres, ignore_centres=sample.ignore_centres)
        boxes = np.full((self.MAX_BOXES, 4), np.nan, np.float32)
        boxes[:min(len(pos), self.MAX_BOXES)] = pos[:self.MAX_BOXES]
        return {
            "image": preprocess_images([canvas], self.preprocess, scale=1.0).tensor[0],
            "heatmap": torch.from_numpy(t.heatmap),
            "weight": torch.from_numpy(t.weight),
            "size": torch.from_numpy(t.size),
            "offset": torch.from_numpy(t.offset),
            "reg_mask": torch.from_numpy(t.reg_mask),
            **({"shift": torch.from_numpy(t.shift)} if self.model.center == "origin" else {}),
            "boxes": torch.from_numpy(boxes),
            "index": torch.tensor(index, dtype=torch.int64),
        }
