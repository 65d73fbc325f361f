"""2D boxes of instances: from instance masks, or by projecting the model (ROBI ships none).

Boxes are (x1, y1, x2, y2) in image pixels, continuous extents: pixel centres are at
integers, so a mask covering columns 3..7 has x1 = 2.5 and x2 = 7.5, and a projected
silhouette's box is the min/max of its projected vertices. Missing boxes are NaN rows.

Also the box geometry the detectors and the detection metrics share: area-based IoU on
those extents (:func:`box_iou`, NMS) and the greedy score-ordered matching of a view's
detections to its ground truth (:func:`match_detections`; scored by
:mod:`dkpmv.eval.detection_metrics`, used to label detections by
:mod:`dkpmv.detection.learned`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from dkpmv.geometry.camera import check_intrinsics, project_points
from dkpmv.geometry.transforms import check_transforms

__all__ = [
    "box_from_binary_mask", "boxes_from_mask", "boxes_from_projection", "clip_boxes", "box_sizes",
    "as_boxes", "box_iou", "ViewMatches", "match_detections",
]


def box_from_binary_mask(mask: np.ndarray) -> np.ndarray:
    """Box (4,) xyxy of the true pixels of a (H, W) boolean mask; NaN when it has none."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask: expected shape (H, W), got {mask.shape}")
    rows = np.flatnonzero(mask.any(axis=1))
    if len(rows) == 0:
        return np.full(4, np.nan)
    cols = np.flatnonzero(mask.any(axis=0))
    return np.array([cols[0] - 0.5, rows[0] - 0.5, cols[-1] + 0.5, rows[-1] + 0.5])


def boxes_from_mask(mask: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Boxes (M, 4) of the pixels equal to each id in an instance mask.

    Args:
        mask: (H, W) integer instance ids, 0 = background.
        ids: (M,) positive ids to box.

    Returns:
        (M, 4) float64 xyxy; NaN rows for ids with no pixels.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2 or not np.issubdtype(mask.dtype, np.integer):
        raise ValueError(f"mask: expected an integer array (H, W), got {mask.dtype} {mask.shape}")
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    if np.any(ids <= 0):
        raise ValueError(f"ids: expected positive instance ids (0 is background), got {ids}")
    out = np.full((len(ids), 4), np.nan)
    if len(ids) == 0:
        return out
    labels = np.where(mask > 0, mask, 0).astype(np.int64)
    slices = ndimage.find_objects(labels, max_label=int(ids.max()))
    for k, i in enumerate(ids):
        s = slices[i - 1]
        if s is not None:
            out[k] = [s[1].start - 0.5, s[0].start - 0.5, s[1].stop - 0.5, s[0].stop - 0.5]
    return out


def boxes_from_projection(vertices: np.ndarray, K: np.ndarray, T_cam_obj: np.ndarray,
                          image_size: tuple[int, int] | None = None) -> np.ndarray:
    """Boxes (M, 4) of the projected model vertices of M instances.

    Args:
        vertices: (P, 3) model vertices, mm, object frame.
        K: (3, 3) intrinsics.
        T_cam_obj: (M, 4, 4) object -> camera, mm.
        image_size: ``(width, height)``; when given, boxes are clipped to the image and
            boxes that miss it become NaN.

    Returns:
        (M, 4) float64 xyxy; NaN rows for instances with a vertex at or behind the camera
        plane (their projection is unbounded).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise ValueError(f"vertices: expected shape (P, 3) with P >= 1, got {vertices.shape}")
    K = check_intrinsics(K)
    if K.shape != (3, 3):
        raise ValueError(f"K: expected shape (3, 3), got {K.shape}")
    T = check_transforms(T_cam_obj, "T_cam_obj")
    if T.ndim != 3:
        raise ValueError(f"T_cam_obj: expected shape (M, 4, 4), got {T.shape}")
    x_cam = np.einsum("mij,pj->mpi", T[:, :3, :3], vertices) + T[:, None, :3, 3]
    uv, z = project_points(K, x_cam)
    out = np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1)
    out[np.any(z <= 0, axis=1)] = np.nan
    if image_size is not None:
        out = clip_boxes(out, image_size)
    return out


def clip_boxes(boxes: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """Clip xyxy boxes (M, 4) to the image extent [-0.5, W - 0.5] x [-0.5, H - 0.5].

    Boxes with no area inside the image become NaN.
    """
    boxes = np.array(boxes, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise ValueError(f"boxes: expected shape (M, 4), got {boxes.shape}")
    w, h = image_size
    boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], -0.5, w - 0.5)
    boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], -0.5, h - 0.5)
    with np.errstate(invalid="ignore"):
        empty = ~((boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1]))
    boxes[empty] = np.nan
    return boxes


def box_sizes(boxes: np.ndarray) -> np.ndarray:
    """(M, 2) widths and heights of xyxy boxes (M, 4)."""
    boxes = np.asarray(boxes, dtype=np.float64)
    return boxes[..., 2:] - boxes[..., :2]


def as_boxes(x, name: str) -> np.ndarray:
    """``x`` as float (M, 4) xyxy boxes ((0, 4) when empty); other shapes raise naming ``name``."""
    b = np.asarray(x, dtype=np.float64)
    if b.size == 0:
        return np.zeros((0, 4))
    if b.ndim != 2 or b.shape[1] != 4:
        raise ValueError(f"{name}: expected shape (M, 4) xyxy, got {b.shape}")
    return b


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU (N, M) of xyxy boxes a (N, 4) and b (M, 4); 0 where a box is degenerate
    or NaN."""
    a = as_boxes(a, "a")
    b = as_boxes(b, "b")
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    wh = np.clip(rb - lt, 0.0, None)
    inter = wh[..., 0] * wh[..., 1]
    area_a = np.clip(a[:, 2] - a[:, 0], 0, None) * np.clip(a[:, 3] - a[:, 1], 0, None)
    area_b = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
    return np.nan_to_num(iou, nan=0.0)


@dataclass
class ViewMatches:
    """Scored matches of one view (input of :func:`average_precision`).

    Fields:
        scores: (D,) detection scores, input order.
        is_tp: (D,) bool, matched to a valid ground-truth object.
        ignored: (D,) bool, matched to an ignored object (left out of AP).
        gt_match: (G,) index of the detection matched to each ground-truth row, -1 none
            (NaN-box rows: -1).
        gt_valid: (G,) bool, valid rows (False for NaN boxes).
        num_valid: number of valid ground-truth objects (AP / recall denominator).
    """

    scores: np.ndarray
    is_tp: np.ndarray
    ignored: np.ndarray
    gt_match: np.ndarray
    gt_valid: np.ndarray
    num_valid: int

    def recall(self, score_threshold: float = 0.0) -> float:
        """Valid objects matched by a detection with score >= threshold / valid objects."""
        if self.num_valid == 0:
            return float("nan")
        m = self.gt_match[self.gt_valid]
        m = m[m >= 0]
        return float((self.scores[m] >= score_threshold).sum()) / self.num_valid


def match_detections(boxes: np.ndarray, scores: np.ndarray, gt_boxes: np.ndarray,
                     gt_valid: np.ndarray | None = None, iou_threshold: float = 0.5
                     ) -> ViewMatches:
    """Greedy COCO-style matching of one view's detections to its ground truth.

    Args:
        boxes: (D, 4) detected boxes, xyxy px. scores: (D,).
        gt_boxes: (G, 4) ground-truth boxes (NaN rows are left out).
        gt_valid: (G,) bool, valid objects; None = all valid; the others are ignore regions.
        iou_threshold: minimum IoU of a match.
    """
    boxes = as_boxes(boxes, "boxes")
    gt = as_boxes(gt_boxes, "gt_boxes")
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    if scores.shape != (len(boxes),):
        raise ValueError(f"scores: expected shape ({len(boxes)},), got {scores.shape}")
    G = len(gt)
    present = np.all(np.isfinite(gt), axis=1)
    valid = np.ones(G, bool) if gt_valid is None else np.asarray(gt_valid, bool).reshape(-1)
    if valid.shape != (G,):
        raise ValueError(f"gt_valid: expected shape ({G},), got {valid.shape}")
    valid = valid & present
    ignore = present & ~valid
    iou = box_iou(boxes, gt)
    D = len(boxes)
    is_tp = np.zeros(D, bool)
    ignored = np.zeros(D, bool)
    gt_match = np.full(G, -1, np.int64)
    taken = np.zeros(G, bool)
    for d in np.argsort(-scores, kind="stable"):
        ok = (iou[d] >= iou_threshold) & ~taken
        for pool, flag in ((ok & valid, is_tp), (ok & ignore, ignored)):
            if pool.any():
                g = int(np.argmax(np.where(pool, iou[d], -1.0)))
                taken[g] = True
                gt_match[g] = d
                flag[d] = True
                break
    return ViewMatches(scores=scores, is_tp=is_tp, ignored=ignored, gt_match=gt_match,
                       gt_valid=valid, num_valid=int(valid.sum()))
