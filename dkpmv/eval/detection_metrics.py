"""2D detection metrics: AP50 and recall of the *valid* ground-truth objects (issue 12, item 3).

Conventions (as everywhere in the project): boxes are xyxy image pixels with continuous
extents (pixel centres at integers, :mod:`dkpmv.data.boxes`); IoU is area-based on those
extents. A ground-truth object is *valid* in a view when its visibility there is greater
than ``visibility_threshold`` (0.75, the paper's protocol for pose recall); the other
ground-truth objects are *ignore regions*, as COCO treats crowd / out-of-range objects:

- matching is greedy in descending score order (ties keep the input order); a detection
  takes the unmatched valid object of highest IoU >= ``iou_threshold``; only when none
  qualifies may it take an unmatched ignored object, and it is then *ignored* (neither a
  true nor a false positive). Every other detection is a false positive;
- AP is the all-point interpolated average precision (the precision envelope integrated
  over recall, VOC 2010+ / COCO style without the 101-point sampling) over the
  non-ignored detections, with the valid objects as positives;
- recall is the fraction of valid objects matched by a detection scoring at least
  ``score_threshold``.

Ground-truth rows with a NaN box (no pixels in the view) are left out entirely. A view
without valid objects has AP and recall NaN (undefined, skipped by means); pooling many
views (:class:`DetectionAccumulator`) concatenates their scored matches and computes one
AP, so views with few objects do not weigh as much as in a mean of per-view APs.

Box IoU and the greedy matching itself live in :mod:`dkpmv.data.boxes` (the detectors'
NMS and ground-truth labelling use them too); this module scores the matches. Pure NumPy;
nothing here knows detectors, contexts or files.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from dkpmv.data.boxes import ViewMatches, as_boxes, match_detections

__all__ = [
    "valid_gt_mask",
    "average_precision",
    "ViewDetectionResult",
    "evaluate_view",
    "view_ap50",
    "view_recall",
    "DetectionSummary",
    "DetectionAccumulator",
]


def valid_gt_mask(visibility: np.ndarray, threshold: float = 0.75) -> np.ndarray:
    """(G,) bool: visibility (G,) > threshold (NaN = unknown counts as valid, as ROBI views
    without visibility lines)."""
    vis = np.asarray(visibility, dtype=np.float64).reshape(-1)
    with np.errstate(invalid="ignore"):
        return np.isnan(vis) | (vis > threshold)


def average_precision(scores: np.ndarray, is_tp: np.ndarray, num_positives: int,
                      ignored: np.ndarray | None = None) -> float:
    """All-point interpolated AP of scored detections (D,) against ``num_positives`` objects.

    Detections are ranked by descending score (stable); ``ignored`` ones are dropped. AP =
    sum over the recall steps of (recall increase) x (the highest precision at that recall
    or beyond). NaN when ``num_positives`` is 0.
    """
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    tp = np.asarray(is_tp, bool).reshape(-1)
    if tp.shape != scores.shape:
        raise ValueError(f"is_tp: expected shape {scores.shape}, got {tp.shape}")
    if ignored is not None:
        keep = ~np.asarray(ignored, bool).reshape(-1)
        scores, tp = scores[keep], tp[keep]
    if num_positives <= 0:
        return float("nan")
    order = np.argsort(-scores, kind="stable")
    tp = tp[order]
    tp_c = np.cumsum(tp)
    fp_c = np.cumsum(~tp)
    recall = tp_c / num_positives
    precision = tp_c / np.maximum(tp_c + fp_c, 1)
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[0.0], precision, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    steps = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.sum((mrec[steps + 1] - mrec[steps]) * mpre[steps + 1]))


@dataclass
class ViewDetectionResult:
    """Detection quality of one view.

    Fields:
        ap50: AP at IoU >= ``iou_threshold`` (NaN without valid objects).
        recall: fraction of valid objects matched by detections scoring >= score_threshold.
        precision: true / (true + false) positives among those detections (NaN if none).
        num_valid: valid ground-truth objects; num_detections: detections scoring >=
            score_threshold (ignored ones included); num_tp, num_fp: of those.
        matches: the :class:`ViewMatches` (all detections).
    """

    ap50: float
    recall: float
    precision: float
    num_valid: int
    num_detections: int
    num_tp: int
    num_fp: int
    matches: ViewMatches = field(repr=False)


def evaluate_view(boxes: np.ndarray, scores: np.ndarray, gt_boxes: np.ndarray,
                  gt_visibility: np.ndarray | None = None, *,
                  visibility_threshold: float = 0.75, iou_threshold: float = 0.5,
                  score_threshold: float = 0.0) -> ViewDetectionResult:
    """AP50, recall and precision of one view's detections.

    Args:
        boxes: (D, 4) detections, xyxy px; scores: (D,).
        gt_boxes: (G, 4) ground-truth boxes of the view (e.g. from instance masks).
        gt_visibility: (G,) visibility of each object in this view; None = all valid.
        visibility_threshold: valid objects have visibility > this.
        iou_threshold: IoU of a match (0.5: AP50).
        score_threshold: recall / precision count detections scoring at least this (AP
            always uses every detection).
    """
    G = len(as_boxes(gt_boxes, "gt_boxes"))
    valid = None
    if gt_visibility is not None:
        vis = np.asarray(gt_visibility, dtype=np.float64).reshape(-1)
        if vis.shape != (G,):
            raise ValueError(f"gt_visibility: expected shape ({G},), got {vis.shape}")
        valid = valid_gt_mask(vis, visibility_threshold)
    m = match_detections(boxes, scores, gt_boxes, valid, iou_threshold)
    return _result(m, score_threshold)


def _result(m: ViewMatches, score_threshold: float) -> ViewDetectionResult:
    above = m.scores >= score_threshold
    n_tp = int((m.is_tp & above).sum())
    n_fp = int((~m.is_tp & ~m.ignored & above).sum())
    return ViewDetectionResult(
        ap50=average_precision(m.scores, m.is_tp, m.num_valid, m.ignored),
        recall=m.recall(score_threshold),
        precision=n_tp / (n_tp + n_fp) if n_tp + n_fp else float("nan"),
        num_valid=m.num_valid, num_detections=int(above.sum()), num_tp=n_tp, num_fp=n_fp,
        matches=m)


def view_ap50(boxes: np.ndarray, scores: np.ndarray, gt_boxes: np.ndarray,
              gt_visibility: np.ndarray | None = None, visibility_threshold: float = 0.75
              ) -> float:
    """AP at IoU 0.5 of one view (see :func:`evaluate_view`)."""
    return evaluate_view(boxes, scores, gt_boxes, gt_visibility,
                         visibility_threshold=visibility_threshold).ap50


def view_recall(boxes: np.ndarray, scores: np.ndarray, gt_boxes: np.ndarray,
                gt_visibility: np.ndarray | None = None, visibility_threshold: float = 0.75,
                score_threshold: float = 0.0) -> float:
    """Recall (IoU >= 0.5) of the valid objects of one view (see :func:`evaluate_view`)."""
    return evaluate_view(boxes, scores, gt_boxes, gt_visibility,
                         visibility_threshold=visibility_threshold,
                         score_threshold=score_threshold).recall


@dataclass
class DetectionSummary:
    """Detection quality over many views.

    Fields:
        ap50: pooled AP (all views' scored matches ranked together, one AP).
        recall: pooled recall (matched valid objects / valid objects) at score_threshold.
        precision: pooled precision at score_threshold.
        mean_view_ap50: mean of the per-view APs (views with valid objects).
        num_views, num_valid, num_detections, num_tp, num_fp: totals.
    """

    ap50: float
    recall: float
    precision: float
    mean_view_ap50: float
    num_views: int
    num_valid: int
    num_detections: int
    num_tp: int
    num_fp: int

    def scalars(self) -> dict[str, float]:
        """name -> float (for TensorBoard / JSON)."""
        return {k: float(v) for k, v in self.__dict__.items()}


@dataclass
class DetectionAccumulator:
    """Pooled AP50 / recall over views: :meth:`add_view` per view, :meth:`summary` at the end.

    Fields:
        iou_threshold, visibility_threshold, score_threshold: as in :func:`evaluate_view`.
    """

    iou_threshold: float = 0.5
    visibility_threshold: float = 0.75
    score_threshold: float = 0.0
    _scores: list = field(default_factory=list, repr=False)
    _tp: list = field(default_factory=list, repr=False)
    _ignored: list = field(default_factory=list, repr=False)
    _view_ap: list = field(default_factory=list, repr=False)
    _num_valid: int = 0
    _num_recalled: int = 0
    _num_views: int = 0

    def add_view(self, boxes: np.ndarray, scores: np.ndarray, gt_boxes: np.ndarray,
                 gt_visibility: np.ndarray | None = None) -> ViewDetectionResult:
        """Score one view (arguments as :func:`evaluate_view`) and keep its matches."""
        r = evaluate_view(boxes, scores, gt_boxes, gt_visibility,
                          visibility_threshold=self.visibility_threshold,
                          iou_threshold=self.iou_threshold, score_threshold=self.score_threshold)
        m = r.matches
        self._scores.append(m.scores)
        self._tp.append(m.is_tp)
        self._ignored.append(m.ignored)
        self._view_ap.append(r.ap50)
        self._num_valid += m.num_valid
        self._num_recalled += int(round(r.recall * m.num_valid)) if m.num_valid else 0
        self._num_views += 1
        return r

    def merge(self, other: DetectionAccumulator) -> DetectionAccumulator:
        """Add ``other``'s views (same thresholds) to this accumulator; returns self."""
        if (other.iou_threshold, other.visibility_threshold, other.score_threshold) != (
                self.iou_threshold, self.visibility_threshold, self.score_threshold):
            raise ValueError("other: expected an accumulator with the same thresholds")
        self._scores += other._scores
        self._tp += other._tp
        self._ignored += other._ignored
        self._view_ap += other._view_ap
        self._num_valid += other._num_valid
        self._num_recalled += other._num_recalled
        self._num_views += other._num_views
        return self

    def summary(self) -> DetectionSummary:
        """The pooled metrics of the views added so far."""
        cat = (lambda x, dt: np.concatenate(x) if x else np.zeros(0, dt))
        scores, tp, ign = cat(self._scores, float), cat(self._tp, bool), cat(self._ignored, bool)
        above = scores >= self.score_threshold
        n_tp = int((tp & above).sum())
        n_fp = int((~tp & ~ign & above).sum())
        view_ap = np.array([a for a in self._view_ap if np.isfinite(a)])
        return DetectionSummary(
            ap50=average_precision(scores, tp, self._num_valid, ign),
            recall=self._num_recalled / self._num_valid if self._num_valid else float("nan"),
            precision=n_tp / (n_tp + n_fp) if n_tp + n_fp else float("nan"),
            mean_view_ap50=float(view_ap.mean()) if view_ap.size else float("nan"),
            num_views=self._num_views, num_valid=self._num_valid,
            num_detections=int(above.sum()), num_tp=n_tp, num_fp=n_fp)
