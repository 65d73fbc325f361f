"""AP50 / recall of valid objects (dkpmv/eval/detection_metrics.py) on hand-made boxes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dkpmv.data.boxes import match_detections
from dkpmv.eval.detection_metrics import (
    DetectionAccumulator,
    average_precision,
    evaluate_view,
    valid_gt_mask,
    view_ap50,
    view_recall,
)

GT = np.array([[0, 0, 10, 10], [20, 0, 30, 10], [40, 0, 50, 10]], float)


def test_perfect_detections_ap_and_recall_one():
    r = evaluate_view(GT + 0.5, [0.9, 0.8, 0.7], GT)
    assert r.ap50 == 1.0 and r.recall == 1.0 and r.precision == 1.0
    assert (r.num_tp, r.num_fp, r.num_valid) == (3, 0, 3)


def test_ap_with_a_false_positive_in_the_middle():
    # ranks: TP (0.9), FP (0.8), TP (0.7); the third object is missed.
    # precision/recall points: (1/3, 1), (1/3, 1/2), (2/3, 2/3) -> AP = 1/3 * 1 + 1/3 * 2/3
    boxes = np.array([GT[0], [100, 100, 110, 110], GT[1]])
    r = evaluate_view(boxes, [0.9, 0.8, 0.7], GT)
    assert r.ap50 == pytest.approx(1 / 3 + 2 / 9)
    assert r.recall == pytest.approx(2 / 3) and r.precision == pytest.approx(2 / 3)
    # the FP ranked last instead: AP = 2/3 (the envelope ignores a trailing FP)
    assert view_ap50(boxes, [0.9, 0.1, 0.7], GT) == pytest.approx(2 / 3)


def test_duplicates_are_false_positives_and_iou_threshold():
    boxes = np.array([GT[0], GT[0], GT[1] + [4, 0, 4, 0]])  # IoU(GT[1]) = 60/140 < 0.5
    m = match_detections(boxes, [0.9, 0.8, 0.7], GT)
    assert m.is_tp.tolist() == [True, False, False]
    assert m.gt_match.tolist() == [0, -1, -1]
    # all-point AP: (1/3, 1) then only FPs -> 1/3
    assert view_ap50(boxes, [0.9, 0.8, 0.7], GT) == pytest.approx(1 / 3)
    m = match_detections(boxes[2:], [0.7], GT, iou_threshold=0.4)
    assert m.is_tp.tolist() == [True]


def test_invalid_objects_are_ignore_regions_not_false_positives():
    vis = np.array([0.9, 0.5, 0.76])  # the second object is not valid (<= 0.75)
    boxes = np.array([GT[0], GT[1], GT[2]])
    r = evaluate_view(boxes, [0.9, 0.8, 0.7], GT, vis)
    assert r.ap50 == 1.0 and r.recall == 1.0
    assert r.matches.ignored.tolist() == [False, True, False]
    assert (r.num_valid, r.num_tp, r.num_fp) == (2, 2, 0)
    # not detecting it costs nothing either
    assert view_recall(boxes[[0, 2]], [0.9, 0.7], GT, vis) == 1.0
    # a detection prefers a valid object over an ignored one it overlaps more
    gt = np.array([[0, 0, 10, 10], [0, 0, 10, 12]], float)
    m = match_detections(np.array([[0, 0, 10, 12]], float), [1.0], gt, [True, False])
    assert m.is_tp.tolist() == [True] and m.gt_match.tolist() == [0, -1]


def test_recall_at_a_score_threshold_and_nan_rows():
    gt = np.vstack([GT, [[np.nan] * 4]])  # a row with no pixels is left out
    r = evaluate_view(GT, [0.9, 0.4, 0.2], gt, score_threshold=0.3)
    assert r.num_valid == 3
    assert r.recall == pytest.approx(2 / 3) and r.num_detections == 2
    assert r.ap50 == 1.0  # AP uses every detection


def test_empty_cases():
    r = evaluate_view(np.zeros((0, 4)), [], GT)
    assert r.ap50 == 0.0 and r.recall == 0.0 and math.isnan(r.precision)
    r = evaluate_view(GT, [0.5, 0.5, 0.5], np.zeros((0, 4)))
    assert math.isnan(r.ap50) and math.isnan(r.recall) and r.num_fp == 3
    assert math.isnan(average_precision([], [], 0))


def test_valid_mask_threshold_is_strict_and_nan_counts():
    np.testing.assert_array_equal(valid_gt_mask([0.75, 0.7501, np.nan, 0.2]),
                                  [False, True, True, False])


def test_pooled_ap_differs_from_the_mean_of_view_aps():
    """View A: one object, TP at 0.5. View B: one object, FP at 0.9 then TP at 0.4.
    Per view: AP_A = 1, AP_B = 1/2 (mean 0.75). Pooled ranking 0.9 FP, 0.5 TP, 0.4 TP over
    2 objects: points (1/2, 1/2), (1, 2/3) -> AP = 1/2 * 2/3 + 1/2 * 2/3 = 2/3."""
    acc = DetectionAccumulator(score_threshold=0.0)
    a = acc.add_view(GT[:1], [0.5], GT[:1])
    b = acc.add_view(np.array([[60, 60, 70, 70], GT[0]]), [0.9, 0.4], GT[:1])
    assert a.ap50 == 1.0 and b.ap50 == pytest.approx(0.5)
    s = acc.summary()
    assert s.ap50 == pytest.approx(2 / 3)
    assert s.mean_view_ap50 == pytest.approx(0.75)
    assert s.recall == 1.0 and s.precision == pytest.approx(2 / 3)
    assert (s.num_views, s.num_valid, s.num_tp, s.num_fp) == (2, 2, 2, 1)
    assert set(s.scalars()) >= {"ap50", "recall", "precision"}


def test_accumulator_with_visibility_and_threshold():
    acc = DetectionAccumulator(visibility_threshold=0.75, score_threshold=0.5)
    acc.add_view(GT, [0.9, 0.6, 0.4], GT, [0.9, 0.2, 0.8])
    s = acc.summary()
    assert s.num_valid == 2 and s.recall == pytest.approx(0.5)  # 0.4 is below threshold
    assert s.ap50 == 1.0 and s.num_fp == 0


def test_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match="scores"):
        evaluate_view(GT, [0.5], GT)
    with pytest.raises(ValueError, match="gt_visibility"):
        evaluate_view(GT, [0.5] * 3, GT, [0.9])


def test_merged_accumulators_equal_one_over_all_views():
    rng = np.random.default_rng(3)
    views = []
    for _ in range(6):
        gt = np.c_[rng.uniform(0, 200, (4, 2)), np.zeros((4, 2))]
        gt[:, 2:] = gt[:, :2] + rng.uniform(20, 40, (4, 2))
        det = gt[:3] + rng.normal(0, 3, (3, 4))
        views.append((det, rng.uniform(0, 1, 3), gt, rng.uniform(0.5, 1.0, 4)))
    one = DetectionAccumulator()
    parts = [DetectionAccumulator(), DetectionAccumulator()]
    for i, v in enumerate(views):
        one.add_view(*v)
        parts[i % 2].add_view(*v)
    merged = parts[0].merge(parts[1])
    assert merged.summary().ap50 == pytest.approx(one.summary().ap50)
    assert merged.summary().recall == pytest.approx(one.summary().recall)
    assert merged.summary().num_views == 6
    with pytest.raises(ValueError, match="same thresholds"):
        DetectionAccumulator(iou_threshold=0.7).merge(one)
