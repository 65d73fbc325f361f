"""A small CenterNet-style detector for bins of identical parts (torch only, CPU-fast).

Conventions:

- Input: (B, C, H, W) float32 images normalised by :func:`preprocess_images` (C = 1 for
  grayscale, the Ensenso's kind; colour images are converted), H and W multiples of
  ``CenterNetConfig.size_divisor`` (32: the images are zero-padded bottom/right).
- Output grid: stride R = 4. Output cell (i, j) covers the input pixels
  [jR - 0.5, (j+1)R - 0.5) x [iR - 0.5, (i+1)R - 0.5) (pixel centres at integers, as in
  :mod:`dkpmv.data.boxes`); an image point x lies at the continuous grid coordinate
  f = (x + 0.5) / R, its cell is floor(f) and its *offset* f - floor(f) in [0, 1).
- Heads at stride 4 (:class:`CenterNetOutput`): per class a centre heatmap (logits); the
  box size as log(w / R), log(h / R); the sub-pixel offset of the centre in its cell.
- Targets (:func:`encode_targets`): one elliptical Gaussian per object, peak exactly 1 at
  its centre cell, sigma = ``gaussian_alpha`` x (box side / R) / 6 per axis (TTFNet's
  box-sized Gaussians; CenterNet's radius rule gives similar widths), element-wise max
  over objects. Size and offset are regressed, as in TTFNet, at every cell where an
  object's Gaussian is at least ``reg_level`` (the cell belongs to the object whose
  Gaussian is highest there), weighted by that Gaussian: the offset target of a cell is
  the vector from the cell to the object's centre in cells (in [0, 1) at the centre cell,
  the one decoding reads), so one object gives ~10 regression samples instead of
  CenterNet's one. Objects passed as *ignore* boxes (heavily occluded parts) zero the
  heatmap loss around their centres (where their Gaussian exceeds ``ignore_level``), so
  the network is neither rewarded nor punished for firing on them.
- Loss (:func:`centernet_loss`): CenterNet's penalty-reduced focal loss on the heatmap
  (alpha 2, beta 4) normalised by the number of objects, and L1 on log-size and offset
  weighted by the regression weights and normalised by their sum.
- Decoding (:func:`decode_output`): sigmoid, 3x3 max-pool peak NMS, top-k, score
  threshold, boxes xyxy in input pixels, optional greedy box NMS (touching parts whose
  peaks survive both) via :func:`box_nms`.

The network (:class:`CenterNet`): a stride-2 3x3 stem, four stages of depthwise-separable
residual blocks (strides 4, 8, 16, 32), a top-down FPN to stride 4 and two light head
trunks (heatmap; size + offset). About 0.12 M parameters and 0.87 GFLOP (2 x multiply-adds)
for a 640 x 512 view.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "CenterNetConfig",
    "PreprocessConfig",
    "CenterNet",
    "CenterNetOutput",
    "CenterNetTargets",
    "CenterNetLosses",
    "DecodedBoxes",
    "encode_targets",
    "collate_targets",
    "centernet_loss",
    "decode_output",
    "box_nms",
    "preprocess_images",
    "PreparedBatch",
    "config_dict",
    "checkpoint_entries",
    "load_detector_checkpoint",
    "LoadedDetector",
    "CHECKPOINT_KIND",
    "OUTPUT_STRIDE",
]

#: Stride of the output grid (input pixels per output cell).
OUTPUT_STRIDE = 4

#: ``checkpoint["kind"]`` of detector checkpoints (keypoint-network checkpoints have none).
CHECKPOINT_KIND = "dkpmv.centernet_detector"


@dataclass
class CenterNetConfig:
    """Architecture, target encoding and loss of :class:`CenterNet`.

    Attributes:
        in_channels: 1 (grayscale input) or 3 (RGB).
        num_classes: heatmap channels (1: one detector per object type).
        stem_width: channels of the stride-2 stem.
        widths: channels of the stages at strides 4, 8, 16, 32.
        depths: residual blocks per stage (the first one downsamples).
        kernel_size: depthwise kernel of the backbone blocks (odd).
        fpn_width: channels of the top-down pathway (and of the stride-4 features).
        head_width: channels of each head trunk.
        gaussian_alpha: heatmap sigma = alpha x (box side in cells) / 6, per axis.
        min_sigma: lower bound of sigma, cells.
        ignore_level: ignore boxes zero the heatmap loss where their Gaussian > this.
        reg_level: size / offset are regressed where an object's Gaussian >= this (1.0 =
            the centre cell only, as CenterNet).
        focal_alpha, focal_beta: exponents of the penalty-reduced focal loss.
        heatmap_weight, size_weight, offset_weight: loss weights.
        prior_prob: initial heatmap probability (bias init, CenterNet's -2.19 for 0.1).
        size_divisor: input H and W are padded to a multiple of this (the coarsest stride).
    """

    in_channels: int = 1
    num_classes: int = 1
    stem_width: int = 16
    widths: tuple[int, int, int, int] = (32, 64, 96, 128)
    depths: tuple[int, int, int, int] = (2, 3, 3, 2)
    kernel_size: int = 5
    fpn_width: int = 48
    head_width: int = 48
    gaussian_alpha: float = 0.54
    min_sigma: float = 0.5
    ignore_level: float = 0.05
    reg_level: float = 0.3
    focal_alpha: float = 2.0
    focal_beta: float = 4.0
    heatmap_weight: float = 1.0
    size_weight: float = 1.0
    offset_weight: float = 1.0
    prior_prob: float = 0.1
    size_divisor: int = 32

    def __post_init__(self) -> None:
        self.widths = tuple(int(w) for w in self.widths)
        self.depths = tuple(int(d) for d in self.depths)
        if self.in_channels not in (1, 3):
            raise ValueError(f"CenterNetConfig.in_channels: expected 1 or 3, got "
                             f"{self.in_channels}")
        if len(self.widths) != 4 or len(self.depths) != 4:
            raise ValueError(f"CenterNetConfig.widths / depths: expected 4 stages (strides 4, "
                             f"8, 16, 32), got {self.widths} / {self.depths}")
        if min(self.depths) < 1 or min(self.widths) < 1:
            raise ValueError(f"CenterNetConfig.depths / widths: expected >= 1, got "
                             f"{self.depths} / {self.widths}")
        if self.kernel_size < 1 or self.kernel_size % 2 == 0:
            raise ValueError(f"CenterNetConfig.kernel_size: expected odd >= 1, got "
                             f"{self.kernel_size}")
        for name in ("num_classes", "stem_width", "fpn_width", "head_width"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"CenterNetConfig.{name}: expected >= 1, got "
                                 f"{getattr(self, name)}")
        if self.size_divisor % 32:
            raise ValueError(f"CenterNetConfig.size_divisor: expected a multiple of 32 (the "
                             f"coarsest stride), got {self.size_divisor}")
        if not 0.0 < self.prior_prob < 1.0:
            raise ValueError(f"CenterNetConfig.prior_prob: expected in (0, 1), got "
                             f"{self.prior_prob}")
        if not 0.0 < self.reg_level <= 1.0:
            raise ValueError(f"CenterNetConfig.reg_level: expected in (0, 1], got "
                             f"{self.reg_level}")
        if not self.gaussian_alpha > 0 or not self.min_sigma > 0:
            raise ValueError("CenterNetConfig.gaussian_alpha / min_sigma: expected > 0")

    @classmethod
    def from_dict(cls, d: dict) -> CenterNetConfig:
        """Inverse of ``asdict`` (unknown keys raise, naming them)."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"CenterNetConfig: unknown key(s) {unknown}")
        return cls(**dict(d))


@dataclass
class PreprocessConfig:
    """How images become network input (stored in every checkpoint).

    Attributes:
        grayscale: convert RGB to gray (1 input channel); False feeds RGB (3 channels).
        mean, std: input = (intensity / 255 - mean) / std.
        size_divisor: images are zero-padded bottom/right to a multiple of this.
        train_width: image width (px) the training set was rendered at; a detector resizes
            an image of another width to it (e.g. full-resolution 1280 px ROBI views for a
            model trained on 640 px renders). None = never resize.
    """

    grayscale: bool = True
    mean: float = 0.5
    std: float = 0.25
    size_divisor: int = 32
    train_width: int | None = None

    @property
    def channels(self) -> int:
        return 1 if self.grayscale else 3


# --------------------------------------------------------------------------- network


class ConvBN(nn.Module):
    """Conv2d (no bias) + BatchNorm (+ ReLU); :meth:`fuse` folds the BN into the conv."""

    def __init__(self, cin: int, cout: int, k: int = 1, stride: int = 1, groups: int = 1,
                 act: bool = True) -> None:
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, k, stride, k // 2, groups=groups, bias=False)
        self.bn: nn.Module = nn.BatchNorm2d(cout)
        self.act = nn.ReLU(inplace=True) if act else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))

    @torch.no_grad()
    def fuse(self) -> None:
        """Fold the (eval-mode) BatchNorm into the conv's weight and a bias."""
        if not isinstance(self.bn, nn.BatchNorm2d):
            return
        bn, conv = self.bn, self.conv
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        fused = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride,
                          conv.padding, groups=conv.groups, bias=True).to(conv.weight.device)
        fused.weight.copy_(conv.weight * scale[:, None, None, None])
        fused.bias.copy_(bn.bias - bn.running_mean * scale)
        self.conv, self.bn = fused, nn.Identity()


class DSBlock(nn.Module):
    """Depthwise k x k (stride s) -> pointwise 1x1, BN + ReLU each; residual when the shape
    is kept."""

    def __init__(self, cin: int, cout: int, stride: int = 1, k: int = 5) -> None:
        super().__init__()
        self.dw = ConvBN(cin, cin, k, stride, groups=cin)
        self.pw = ConvBN(cin, cout, 1, act=False)
        self.residual = stride == 1 and cin == cout
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.pw(self.dw(x))
        return self.act(y + x if self.residual else y)


@dataclass
class CenterNetOutput:
    """Raw head outputs at stride 4 (Hf = H / 4, Wf = W / 4).

    Fields:
        heatmap: (B, num_classes, Hf, Wf) centre logits.
        size: (B, 2, Hf, Wf) log(w / R), log(h / R).
        offset: (B, 2, Hf, Wf) centre offset in its cell (x, y), nominally [0, 1).
    """

    heatmap: torch.Tensor
    size: torch.Tensor
    offset: torch.Tensor


class CenterNet(nn.Module):
    """The detector network (see the module docstring); ``forward(x) -> CenterNetOutput``."""

    def __init__(self, config: CenterNetConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or CenterNetConfig()
        k = cfg.kernel_size
        self.stem = ConvBN(cfg.in_channels, cfg.stem_width, 3, 2)
        stages, cin = [], cfg.stem_width
        for width, depth in zip(cfg.widths, cfg.depths):
            blocks = [DSBlock(cin, width, 2, k)] + [DSBlock(width, width, 1, k)
                                                    for _ in range(depth - 1)]
            stages.append(nn.Sequential(*blocks))
            cin = width
        self.stages = nn.ModuleList(stages)
        F_ = cfg.fpn_width
        self.lateral = nn.ModuleList([ConvBN(w, F_, 1, act=False) for w in cfg.widths])
        self.smooth = nn.ModuleList([DSBlock(F_, F_, 1, 3) for _ in cfg.widths[:-1]])
        H = cfg.head_width
        self.heat_trunk = DSBlock(F_, H, 1, 3)
        self.reg_trunk = DSBlock(F_, H, 1, 3)
        self.heat_out = nn.Conv2d(H, cfg.num_classes, 1)
        self.reg_out = nn.Conv2d(H, 4, 1)
        nn.init.constant_(self.heat_out.bias, -math.log((1 - cfg.prior_prob) / cfg.prior_prob))
        nn.init.normal_(self.reg_out.weight, std=1e-3)
        nn.init.constant_(self.reg_out.bias, 0.0)
        with torch.no_grad():  # start at offset 0.5 (cell centre) and ~8-cell boxes
            self.reg_out.bias[:2] = math.log(8.0)
            self.reg_out.bias[2:] = 0.5

    def forward(self, x: torch.Tensor) -> CenterNetOutput:
        """x: (B, in_channels, H, W), H and W multiples of 32 -> stride-4 outputs."""
        if x.ndim != 4 or x.shape[1] != self.config.in_channels:
            raise ValueError(f"x: expected shape (B, {self.config.in_channels}, H, W), got "
                             f"{tuple(x.shape)}")
        if x.shape[-1] % 32 or x.shape[-2] % 32:
            raise ValueError(f"x: H and W must be multiples of 32 (pad with "
                             f"preprocess_images), got {tuple(x.shape[-2:])}")
        feats, y = [], self.stem(x)
        for stage in self.stages:
            y = stage(y)
            feats.append(y)
        p = self.lateral[-1](feats[-1])
        for i in range(len(feats) - 2, -1, -1):
            p = self.lateral[i](feats[i]) + F.interpolate(p, scale_factor=2.0, mode="nearest")
            p = self.smooth[i](p)
        reg = self.reg_out(self.reg_trunk(p))
        return CenterNetOutput(heatmap=self.heat_out(self.heat_trunk(p)), size=reg[:, :2],
                               offset=reg[:, 2:])

    def fuse(self) -> CenterNet:
        """Fold every BatchNorm into its conv (inference only; call after ``eval()``)."""
        for m in self.modules():
            if isinstance(m, ConvBN):
                m.fuse()
        return self


# --------------------------------------------------------------------------- targets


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
    """

    heatmap: np.ndarray
    weight: np.ndarray
    size: np.ndarray
    offset: np.ndarray
    reg_mask: np.ndarray
    num_objects: int


def _gaussians(centres: np.ndarray, sigma: np.ndarray, grid: tuple[int, int]) -> np.ndarray:
    """(M, Hf, Wf) separable Gaussians with peaks 1 at integer cells ``centres`` (M, 2)."""
    Hf, Wf = grid
    gx = np.exp(-((np.arange(Wf)[None] - centres[:, :1]) ** 2) / (2 * sigma[:, :1] ** 2))
    gy = np.exp(-((np.arange(Hf)[None] - centres[:, 1:]) ** 2) / (2 * sigma[:, 1:] ** 2))
    return (gy[:, :, None] * gx[:, None, :]).astype(np.float32)


def encode_targets(boxes_xyxy: np.ndarray, image_size: tuple[int, int], config: CenterNetConfig,
                   labels: np.ndarray | None = None, ignore_boxes: np.ndarray | None = None,
                   ignore_labels: np.ndarray | None = None) -> CenterNetTargets:
    """Heatmap / size / offset targets of one image.

    Args:
        boxes_xyxy: (M, 4) object boxes in input px (continuous extents), finite, inside
            the image.
        image_size: (W, H) of the network input (multiples of the stride).
        config: gives sigma, the ignore level and the number of classes.
        labels: (M,) class indices (default 0).
        ignore_boxes: (K, 4) boxes of objects to ignore (heavily occluded); ignore_labels
            their classes (default 0).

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

    def cells(b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        f = ((b[:, :2] + b[:, 2:]) / 2 + 0.5) / R                       # (M, 2) grid coords
        p = np.clip(np.floor(f), 0, [Wf - 1, Hf - 1]).astype(np.int64)
        wh = np.maximum(b[:, 2:] - b[:, :2], 1e-3) / R                  # cells
        sigma = np.maximum(config.gaussian_alpha * wh / 6.0, config.min_sigma)
        return f, p, wh, sigma

    if M:
        f, p, wh, sigma = cells(boxes)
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
    if ignore_boxes is not None and len(np.asarray(ignore_boxes).reshape(-1, 4)):
        ib = np.asarray(ignore_boxes, dtype=np.float64).reshape(-1, 4)
        il = (np.zeros(len(ib), np.int64) if ignore_labels is None
              else np.asarray(ignore_labels, np.int64).reshape(-1))
        _, ip, _, isig = cells(ib)
        gi = _gaussians(ip, isig, (Hf, Wf))
        for c in np.unique(il):
            region = (gi[il == c].max(axis=0) > config.ignore_level) & (heat[c] < 1.0)
            weight[c][region] = 0.0
    return CenterNetTargets(heatmap=heat, weight=weight, size=size, offset=offset,
                            reg_mask=reg, num_objects=M)


def collate_targets(targets: Sequence[CenterNetTargets]) -> dict[str, torch.Tensor]:
    """Stack per-image targets into batch tensors (B, ...) keyed by field name."""
    return {name: torch.from_numpy(np.stack([getattr(t, name) for t in targets]))
            for name in ("heatmap", "weight", "size", "offset", "reg_mask")}


# --------------------------------------------------------------------------- loss


@dataclass
class CenterNetLosses:
    """Loss terms of a batch (scalars; ``total`` carries the gradient)."""

    total: torch.Tensor
    heatmap: torch.Tensor
    size: torch.Tensor
    offset: torch.Tensor
    num_objects: int

    def as_dict(self, prefix: str = "") -> dict[str, float]:
        return {f"{prefix}{k}": float(getattr(self, k).detach())
                for k in ("total", "heatmap", "size", "offset")}


def centernet_loss(out: CenterNetOutput, targets: dict[str, torch.Tensor],
                   config: CenterNetConfig) -> CenterNetLosses:
    """Penalty-reduced focal loss + L1 size / offset (see the module docstring).

    Args:
        out: the network outputs (B, C / 2 / 2, Hf, Wf).
        targets: :func:`collate_targets` tensors on the same device.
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
    return CenterNetLosses(total=total, heatmap=heat_loss, size=size_loss, offset=off_loss,
                           num_objects=int(pos.sum().item()))


# --------------------------------------------------------------------------- decoding


@dataclass
class DecodedBoxes:
    """Detections of one image.

    Fields:
        boxes: (K, 4) float64 xyxy input px. scores: (K,) float64 in [0, 1], descending.
        labels: (K,) int64 class indices.
    """

    boxes: np.ndarray
    scores: np.ndarray
    labels: np.ndarray


def box_nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Greedy NMS: indices (K',) of the kept boxes (K, 4), by descending score."""
    from dkpmv.eval.detection_metrics import box_iou

    order = np.argsort(-np.asarray(scores), kind="stable")
    iou = box_iou(boxes[order], boxes[order])
    suppressed = np.zeros(len(order), bool)
    keep = []
    for i in range(len(order)):
        if suppressed[i]:
            continue
        keep.append(order[i])
        suppressed |= iou[i] > iou_threshold
    return np.asarray(keep, dtype=np.int64)


@torch.no_grad()
def decode_output(out: CenterNetOutput, *, top_k: int = 100, score_threshold: float = 0.3,
                  nms_iou: float | None = None, image_size: tuple[int, int] | None = None,
                  pool_kernel: int = 3) -> list[DecodedBoxes]:
    """Boxes of a batch of outputs (see the module docstring for the grid convention).

    Args:
        out: network outputs (B, ...).
        top_k: peaks kept per image before the score threshold.
        score_threshold: minimum peak probability.
        nms_iou: greedy box NMS at this IoU after the peak NMS; None / <= 0 = none.
        image_size: (W, H): boxes are clipped to [-0.5, W - 0.5] x [-0.5, H - 0.5].
        pool_kernel: side of the max-pool peak NMS.
    """
    heat = torch.sigmoid(out.heatmap.float())
    B, C, Hf, Wf = heat.shape
    peaks = F.max_pool2d(heat, pool_kernel, 1, pool_kernel // 2)
    heat = heat * (peaks == heat)
    k = min(int(top_k), C * Hf * Wf)
    scores, idx = heat.reshape(B, -1).topk(k, dim=1)
    cls, cell = idx // (Hf * Wf), idx % (Hf * Wf)
    ys, xs = cell // Wf, cell % Wf
    R = OUTPUT_STRIDE
    size = out.size.float().reshape(B, 2, -1)
    offset = out.offset.float().reshape(B, 2, -1)
    g = cell[:, None, :].expand(B, 2, k)
    wh = torch.exp(torch.gather(size, 2, g).clamp(max=20.0)) * R            # (B, 2, k) px
    off = torch.gather(offset, 2, g)
    cx = (xs + off[:, 0]) * R - 0.5
    cy = (ys + off[:, 1]) * R - 0.5
    boxes = torch.stack([cx - wh[:, 0] / 2, cy - wh[:, 1] / 2, cx + wh[:, 0] / 2,
                         cy + wh[:, 1] / 2], dim=-1).double().cpu().numpy()
    scores = scores.double().cpu().numpy()
    cls = cls.cpu().numpy()
    result = []
    for i in range(B):
        keep = scores[i] >= score_threshold
        b, s, c = boxes[i][keep], scores[i][keep], cls[i][keep]
        if image_size is not None and len(b):
            W, H = image_size
            b[:, [0, 2]] = np.clip(b[:, [0, 2]], -0.5, W - 0.5)
            b[:, [1, 3]] = np.clip(b[:, [1, 3]], -0.5, H - 0.5)
            ok = (b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])
            b, s, c = b[ok], s[ok], c[ok]
        if nms_iou is not None and nms_iou > 0 and len(b) > 1:
            kept = np.concatenate([np.flatnonzero(c == u)[box_nms(b[c == u], s[c == u],
                                                                  nms_iou)]
                                   for u in np.unique(c)])
            kept = kept[np.argsort(-s[kept], kind="stable")]
            b, s, c = b[kept], s[kept], c[kept]
        result.append(DecodedBoxes(boxes=b, scores=s, labels=c.astype(np.int64)))
    return result


# --------------------------------------------------------------------------- input


@dataclass
class PreparedBatch:
    """Network input of a list of images.

    Fields:
        tensor: (B, C, H', W') float32, padded to the size divisor.
        scale: factor applied to every image (network px = (image px + 0.5) x scale - 0.5).
        sizes: per image (W, H) before padding, in network px.
    """

    tensor: torch.Tensor
    scale: float
    sizes: list[tuple[int, int]] = field(default_factory=list)


def preprocess_images(images: Sequence[np.ndarray], pre: PreprocessConfig,
                      scale: float | None = None) -> PreparedBatch:
    """Normalised, padded network input of (H, W) gray or (H, W, 3) RGB uint8 images.

    Args:
        images: the views (any sizes; padded to the largest).
        pre: the checkpoint's preprocessing.
        scale: resize factor; None = ``pre.train_width / width of the first image`` (1 when
            ``train_width`` is None).
    """
    import cv2

    if not len(images):
        raise ValueError("images: expected at least one image")
    arrs = []
    for i, im in enumerate(images):
        a = np.asarray(im)
        if a.ndim == 3 and a.shape[2] == 1:
            a = a[..., 0]
        if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
            raise ValueError(f"images[{i}]: expected (H, W) or (H, W, 3), got {a.shape}")
        if pre.grayscale and a.ndim == 3:
            a = cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_RGB2GRAY)
        elif not pre.grayscale and a.ndim == 2:
            a = np.repeat(a[..., None], 3, axis=2)
        arrs.append(a)
    if scale is None:
        scale = 1.0 if not pre.train_width else float(pre.train_width) / arrs[0].shape[1]
    if abs(scale - 1.0) > 1e-9:
        arrs = [cv2.resize(a, (max(1, round(a.shape[1] * scale)), max(1, round(a.shape[0] *
                                                                                 scale))),
                           interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
                for a in arrs]
    d = int(pre.size_divisor)
    Hp = max(-(-a.shape[0] // d) * d for a in arrs)
    Wp = max(-(-a.shape[1] // d) * d for a in arrs)
    C = pre.channels
    x = np.zeros((len(arrs), Hp, Wp, C), np.float32)
    for i, a in enumerate(arrs):
        x[i, :a.shape[0], :a.shape[1]] = (a.reshape(a.shape[0], a.shape[1], C)
                                          .astype(np.float32) / 255.0)
    x = (x - pre.mean) / pre.std  # the padding is intensity 0 (black)
    tensor = torch.from_numpy(np.ascontiguousarray(x.transpose(0, 3, 1, 2)))
    return PreparedBatch(tensor=tensor, scale=float(scale),
                         sizes=[(a.shape[1], a.shape[0]) for a in arrs])


def config_dict(config: CenterNetConfig) -> dict:
    """``asdict`` of a config (tuples as lists: checkpoint-friendly)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()}


# --------------------------------------------------------------------------- checkpoints


def checkpoint_entries(model: CenterNet, preprocess: PreprocessConfig, object_name: str,
                       class_id: int) -> dict:
    """The model part of a detector checkpoint (the trainer adds optimiser, step, RNGs):
    ``kind``, ``model`` (state dict), ``model_config``, ``preprocess``, ``object`` (short
    name) and ``class_id`` (BOP obj_id - 1)."""
    return {
        "kind": CHECKPOINT_KIND,
        "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "model_config": config_dict(model.config),
        "preprocess": asdict(preprocess),
        "object": str(object_name),
        "class_id": int(class_id),
    }


@dataclass
class LoadedDetector:
    """A detector network rebuilt from a checkpoint (eval mode, on CPU).

    Fields:
        model: the :class:`CenterNet`. preprocess: its input normalisation.
        object_name: short object name; class_id: BOP obj_id - 1. path: the file.
    """

    model: CenterNet
    preprocess: PreprocessConfig
    object_name: str
    class_id: int
    path: str


def load_detector_checkpoint(path) -> LoadedDetector:
    """Rebuild the detector of a checkpoint written by ``dkpmv.train_detector``.

    Raises FileNotFoundError for a missing file and ValueError naming the file for one
    that cannot be read, is not a detector checkpoint or lacks a key.
    """
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"detector weights {path}: no such file")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # truncated / not a torch file / unsafe content
        raise ValueError(f"detector weights {path}: cannot be read as a checkpoint "
                         f"({type(err).__name__}: {err})") from err
    if not isinstance(ckpt, dict) or ckpt.get("kind") != CHECKPOINT_KIND:
        raise ValueError(f"detector weights {path}: not a detector checkpoint (expected "
                         f"kind {CHECKPOINT_KIND!r}; keypoint-network checkpoints go to "
                         f"checkpoint=, detectors come from scripts/train_detector.py)")
    missing = [k for k in ("model", "model_config", "preprocess", "object", "class_id")
               if k not in ckpt]
    if missing:
        raise ValueError(f"detector weights {path}: missing key(s) {missing}")
    try:
        model = CenterNet(CenterNetConfig.from_dict(ckpt["model_config"]))
        model.load_state_dict(ckpt["model"])
        pre = PreprocessConfig(**ckpt["preprocess"])
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"detector weights {path}: inconsistent checkpoint ({err})") from err
    return LoadedDetector(model=model.eval(), preprocess=pre, object_name=str(ckpt["object"]),
                          class_id=int(ckpt["class_id"]), path=str(path))
