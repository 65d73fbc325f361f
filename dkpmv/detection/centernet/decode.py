"""Detections from CenterNet outputs: peak NMS, top-k, boxes in input pixels, optional
greedy box NMS."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from dkpmv.detection.centernet.config import OUTPUT_STRIDE
from dkpmv.detection.centernet.network import CenterNetOutput

__all__ = ["DecodedBoxes", "box_nms", "decode_output", "flip_input", "merge_flipped"]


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
    from dkpmv.data.boxes import box_iou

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


def flip_input(x: torch.Tensor, width: int) -> torch.Tensor:
    """The batch (B, C, H, W) with its first ``width`` columns (the images; the rest is
    padding) mirrored left-right, the padding left in place."""
    out = x.clone()
    out[..., :width] = x[..., :width].flip(-1)
    return out


def merge_flipped(out: CenterNetOutput, flipped: CenterNetOutput, width: int
                  ) -> CenterNetOutput:
    """Flip test: ``out`` with its heatmap and box sizes averaged with those of the
    mirrored input (:func:`flip_input` at ``width`` px, a multiple of the stride).

    Under the mirror, input pixel x goes to width - 1 - x, i.e. output cell j to
    width / R - 1 - j, so the mirrored maps are flipped back over the image's cells and
    averaged there: centre probabilities (returned as logits again, for
    :func:`decode_output`) and log-sizes. Offsets and shifts stay the unflipped pass's:
    they are sub-cell vectors whose x sense the mirror reverses.
    """
    if width % OUTPUT_STRIDE:
        raise ValueError(f"merge_flipped: width {width} px is not a multiple of the output "
                         f"stride {OUTPUT_STRIDE}")
    wf = width // OUTPUT_STRIDE

    def back(t: torch.Tensor) -> torch.Tensor:
        return t[..., :wf].flip(-1)

    p = torch.sigmoid(out.heatmap.float())
    p[..., :wf] = 0.5 * (p[..., :wf] + torch.sigmoid(back(flipped.heatmap.float())))
    p = p.clamp(1e-7, 1 - 1e-7)
    size = out.size.float().clone()
    size[..., :wf] = 0.5 * (size[..., :wf] + back(flipped.size.float()))
    return CenterNetOutput(torch.log(p / (1 - p)), size, out.offset, out.shift)


@torch.no_grad()
def decode_output(out: CenterNetOutput, *, top_k: int = 100, score_threshold: float = 0.3,
                  nms_iou: float | None = None, image_size: tuple[int, int] | None = None,
                  pool_kernel: int = 3) -> list[DecodedBoxes]:
    """Boxes of a batch of outputs (grid convention: :mod:`dkpmv.detection.centernet`).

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
    if out.shift is not None:  # the peak marks the object's origin: move to the box centre
        shift = torch.gather(out.shift.float().reshape(B, 2, -1), 2, g) * R
        cx, cy = cx + shift[:, 0], cy + shift[:, 1]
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
