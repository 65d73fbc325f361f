"""Training targets of CenterNet (:func:`encode_targets`) and the loss against them
(:func:`centernet_loss`); the conventions are in :mod:`dkpmv.detection.centernet`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from dkpmv.detection.centernet.config import OUTPUT_STRIDE, CenterNetConfig
from dkpmv.detection.centernet.network import CenterNetOutput

__all__ = ["CenterNetLosses", "CenterNetTargets", "centernet_loss", "encode_targets"]


@dataclass
class CenterNetTargets:
    """Dense training targets of one image (or a batch, with a leading B).

    Fields:
        heatmap: (C, Hf, Wf) float32, Gaussian peaks (exactly 1 at object centres).
        weight: (C, Hf, Wf) float32 heatmap-loss weight (0 in ignore regions, else 1).
        size: (2, Hf, Wf) float32 log(w / R), log(h / R) of the cell's object (0 where
            reg_mask is 0).
        offset: (2, Hf, Wf) float32 vector from the cell to its object's centre, cells.
        reg_mask: (Hf, Wf) float32 regression weight: the object's Gaussian where it is
            >= ``reg_level`` (1 at centre cells), else 0.
        num_objects: objects encoded (positives), int.
        shift: (2, Hf, Wf) float32 the cell's object's visible-box centre minus its peak
            point, cells (0 with ``center="box"``, where the two coincide).
    """

    heatmap: np.ndarray
    weight: np.ndarray
    size: np.ndarray
    offset: np.ndarray
    reg_mask: np.ndarray
    num_objects: int
    shift: np.ndarray | None = None


def _gaussians(centres: np.ndarray, sigma: np.ndarray, grid: tuple[int, int]) -> np.ndarray:
    """(M, Hf, Wf) separable Gaussians with peaks 1 at integer cells ``centres`` (M, 2)."""
    Hf, Wf = grid
    gx = np.exp(-((np.arange(Wf)[None] - centres[:, :1]) ** 2) / (2 * sigma[:, :1] ** 2))
    gy = np.exp(-((np.arange(Hf)[None] - centres[:, 1:]) ** 2) / (2 * sigma[:, 1:] ** 2))
    return (gy[:, :, None] * gx[:, None, :]).astype(np.float32)


def encode_targets(boxes_xyxy: np.ndarray, image_size: tuple[int, int], config: CenterNetConfig,
                   labels: np.ndarray | None = None, ignore_boxes: np.ndarray | None = None,
                   ignore_labels: np.ndarray | None = None, centres: np.ndarray | None = None,
                   ignore_centres: np.ndarray | None = None) -> CenterNetTargets:
    """Heatmap / size / offset targets of one image.

    Args:
        boxes_xyxy: (M, 4) object boxes in input px (continuous extents), finite, inside
            the image.
        image_size: (W, H) of the network input (multiples of the stride).
        config: gives sigma, the ignore level and the number of classes.
        labels: (M,) class indices (default 0).
        ignore_boxes: (K, 4) boxes of objects to ignore (heavily occluded); ignore_labels
            their classes (default 0).
        centres, ignore_centres: (M, 2) / (K, 2) the points the peaks mark, input px (the
            projected object origins), required with ``config.center == "origin"`` (clipped
            into the image; the box sizes, the Gaussians' widths and the shift targets
            still come from the boxes), ignored with "box".

    Where two objects' Gaussians are equally high (e.g. a shared centre cell) the later one
    in ``boxes_xyxy`` owns the cell (order them by increasing priority).
    """
    W, H = int(image_size[0]), int(image_size[1])
    R = OUTPUT_STRIDE
    if W % R or H % R:
        raise ValueError(f"image_size: expected multiples of {R}, got {(W, H)}")
    Hf, Wf, C = H // R, W // R, config.num_classes
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    M = len(boxes)
    labels = np.zeros(M, np.int64) if labels is None else np.asarray(labels, np.int64)
    if labels.shape != (M,) or (M and not (0 <= labels.min() and labels.max() < C)):
        raise ValueError(f"labels: expected ({M},) class indices in [0, {C}), got {labels}")
    if M and not np.all(np.isfinite(boxes)):
        raise ValueError("boxes_xyxy: expected finite boxes")
    heat = np.zeros((C, Hf, Wf), np.float32)
    weight = np.ones((C, Hf, Wf), np.float32)
    size = np.zeros((2, Hf, Wf), np.float32)
    offset = np.zeros((2, Hf, Wf), np.float32)
    reg = np.zeros((Hf, Wf), np.float32)

    origin = config.center == "origin"

    def peak_points(b: np.ndarray, c: np.ndarray | None, name: str) -> np.ndarray:
        if not origin:
            return (b[:, :2] + b[:, 2:]) / 2
        c = None if c is None else np.asarray(c, dtype=np.float64).reshape(-1, 2)
        if c is None or len(c) != len(b) or not np.all(np.isfinite(c)):
            raise ValueError(f"{name}: expected finite ({len(b)}, 2) projected origins (px) "
                             f"with CenterNetConfig.center='origin', got "
                             f"{None if c is None else c.shape}")
        return np.clip(c, -0.5, [W - 0.5, H - 0.5])

    def cells(b: np.ndarray, c: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        f = (c + 0.5) / R                                                # (M, 2) grid coords
        p = np.clip(np.floor(f), 0, [Wf - 1, Hf - 1]).astype(np.int64)
        wh = np.maximum(b[:, 2:] - b[:, :2], 1e-3) / R                  # cells
        sigma = np.maximum(config.gaussian_alpha * wh / 6.0, config.min_sigma)
        return f, p, wh, sigma

    shift = np.zeros((2, Hf, Wf), np.float32)
    if M:
        points = peak_points(boxes, centres, "centres")
        f, p, wh, sigma = cells(boxes, points)
        g = _gaussians(p, sigma, (Hf, Wf))                               # (M, Hf, Wf)
        for c in np.unique(labels):
            heat[c] = g[labels == c].max(axis=0)
        heat[labels, p[:, 1], p[:, 0]] = 1.0
        g[np.arange(M), p[:, 1], p[:, 0]] = 1.0
        owner = M - 1 - np.argmax(g[::-1], axis=0)                       # later wins ties
        level = np.take_along_axis(g, owner[None], axis=0)[0]
        reg = np.where(level >= config.reg_level, level, 0.0).astype(np.float32)
        on = reg > 0
        size[:, on] = np.log(wh[owner[on]]).T
        grid = np.stack(np.meshgrid(np.arange(Wf), np.arange(Hf)), axis=0)   # (2, Hf, Wf) x, y
        offset[:, on] = f[owner[on]].T - grid[:, on]
        if origin:
            d = ((boxes[:, :2] + boxes[:, 2:]) / 2 - points) / R         # (M, 2) cells
            shift[:, on] = d[owner[on]].T
    if ignore_boxes is not None and len(np.asarray(ignore_boxes).reshape(-1, 4)):
        ib = np.asarray(ignore_boxes, dtype=np.float64).reshape(-1, 4)
        il = (np.zeros(len(ib), np.int64) if ignore_labels is None
              else np.asarray(ignore_labels, np.int64).reshape(-1))
        _, ip, _, isig = cells(ib, peak_points(ib, ignore_centres, "ignore_centres"))
        gi = _gaussians(ip, isig, (Hf, Wf))
        for c in np.unique(il):
            region = (gi[il == c].max(axis=0) > config.ignore_level) & (heat[c] < 1.0)
            weight[c][region] = 0.0
    return CenterNetTargets(heatmap=heat, weight=weight, size=size, offset=offset,
                            reg_mask=reg, num_objects=M, shift=shift)


@dataclass
class CenterNetLosses:
    """Loss terms of a batch (scalars; ``total`` carries the gradient)."""

    total: torch.Tensor
    heatmap: torch.Tensor
    size: torch.Tensor
    offset: torch.Tensor
    num_objects: int
    shift: torch.Tensor | None = None

    def as_dict(self, prefix: str = "") -> dict[str, float]:
        keys = ("total", "heatmap", "size", "offset") + (("shift",) if self.shift is not None
                                                          else ())
        return {f"{prefix}{k}": float(getattr(self, k).detach()) for k in keys}


def centernet_loss(out: CenterNetOutput, targets: dict[str, torch.Tensor],
                   config: CenterNetConfig) -> CenterNetLosses:
    """Penalty-reduced focal loss + L1 size / offset (see :mod:`dkpmv.detection.centernet`).

    Args:
        out: the network outputs (B, C / 2 / 2, Hf, Wf).
        targets: batched :class:`CenterNetTargets` fields ("heatmap", "weight", "size",
            "offset", "reg_mask", and "shift" when the network has a shift head; (B, ...)
            tensors) on the same device.
    """
    logits = out.heatmap.float()
    gt = targets["heatmap"]
    if gt.shape != logits.shape:
        raise ValueError(f"targets['heatmap']: expected shape {tuple(logits.shape)}, got "
                         f"{tuple(gt.shape)}")
    w = targets["weight"]
    pos = (gt >= 1.0).float()
    prob = torch.sigmoid(logits)
    a, b = config.focal_alpha, config.focal_beta
    pos_term = F.logsigmoid(logits) * (1 - prob) ** a * pos
    neg_term = F.logsigmoid(-logits) * prob ** a * (1 - gt) ** b * (1 - pos)
    n_pos = pos.sum().clamp_min(1.0)
    heat_loss = -((pos_term + neg_term) * w).sum() / n_pos
    reg = targets["reg_mask"][:, None]
    n_reg = reg.sum().clamp_min(1.0)
    size_loss = (torch.abs(out.size.float() - targets["size"]) * reg).sum() / n_reg
    off_loss = (torch.abs(out.offset.float() - targets["offset"]) * reg).sum() / n_reg
    total = (config.heatmap_weight * heat_loss + config.size_weight * size_loss
             + config.offset_weight * off_loss)
    shift_loss = None
    if out.shift is not None:
        if "shift" not in targets:
            raise ValueError("targets: expected a 'shift' entry for a network with a shift "
                             "head (CenterNetConfig.center='origin')")
        shift_loss = (torch.abs(out.shift.float() - targets["shift"]) * reg).sum() / n_reg
        total = total + config.shift_weight * shift_loss
    return CenterNetLosses(total=total, heatmap=heat_loss, size=size_loss, offset=off_loss,
                           num_objects=int(pos.sum().item()), shift=shift_loss)
