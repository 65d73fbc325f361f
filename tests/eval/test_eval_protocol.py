"""Visibility rule, BOP-style greedy matching, per-object recalls and the result tables."""

import csv
import io
import json
import math

import numpy as np
import pytest

from dkpmv.eval.protocol import (
    DEFAULT_CRITERIA,
    EvalObject,
    RecallAccumulator,
    evaluate_scene,
    greedy_match,
    valid_gt_mask,
    visibility_matrix,
)
from dkpmv.eval.tables import ResultTable, table_from_accumulator
from dkpmv.geometry.transforms import make_transform, rotation_from_axis_angle


def test_visibility_rule_aggregations():
    vis = np.array(
        [
            [0.9, 0.1, 0.2],  # one view sees it well
            [0.8, 0.8, 0.8],  # all views
            [0.75, 0.75, 0.75],  # exactly the threshold: invalid (strict)
            [np.nan, 0.76, 0.0],  # NaN = unknown, skipped
            [np.nan, 0.9, np.nan],
            [np.nan, np.nan, np.nan],  # no score at all: unknown_valid decides
        ]
    )
    np.testing.assert_array_equal(valid_gt_mask(vis), [1, 1, 0, 1, 1, 1])
    np.testing.assert_array_equal(valid_gt_mask(vis, aggregation="any_view"), valid_gt_mask(vis))
    np.testing.assert_array_equal(valid_gt_mask(vis, aggregation="mean"), [0, 1, 0, 0, 1, 1])
    np.testing.assert_array_equal(valid_gt_mask(vis, aggregation="min"), [0, 1, 0, 0, 1, 1])
    np.testing.assert_array_equal(valid_gt_mask(vis, unknown_valid=False), [1, 1, 0, 1, 1, 0])
    with pytest.raises(ValueError, match="aggregation"):
        valid_gt_mask(vis, aggregation="median")
    with pytest.raises(ValueError, match="visibility"):
        valid_gt_mask(vis[0])


def test_visibility_matrix_missing_is_unknown():
    m = visibility_matrix([{1: 0.9, 2: 0.3}, {2: 0.8}], [1, 2, 3])
    np.testing.assert_array_equal(m, [[0.9, np.nan], [0.3, 0.8], [np.nan, np.nan]])


def test_greedy_match_score_order_and_one_to_one():
    # Estimate 1 has the higher score and takes GT 0 although estimate 0 is closer to it.
    errors = np.array([[0.1, 0.5], [0.3, 2.0], [0.2, 0.4]])
    scores = np.array([0.5, 0.9, 0.1])
    m = greedy_match(scores, errors)
    np.testing.assert_array_equal(m.gt_of_estimate, [1, 0, -1])
    np.testing.assert_array_equal(m.estimate_of_gt, [1, 0])
    np.testing.assert_allclose(m.error, [0.5, 0.3, np.inf])


def test_greedy_match_threshold_ties_and_nan():
    errors = np.array([[1.0, np.nan], [0.99, 0.2]])
    m = greedy_match(np.array([0.7, 0.7]), errors)
    # Tie in score: estimate 0 first; its only candidate is not below 1 -> unmatched.
    np.testing.assert_array_equal(m.gt_of_estimate, [-1, 1])
    m = greedy_match(np.zeros(0), np.zeros((0, 3)))
    assert m.estimate_of_gt.tolist() == [-1, -1, -1]
    with pytest.raises(ValueError, match="errors"):
        greedy_match(np.zeros(2), np.zeros((3, 2)))


def _obj(symmetric):
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(100, 3)) * 10
    if symmetric:
        Rs = rotation_from_axis_angle(np.array([[0, 0, 0], [0, 0, np.pi]], dtype=float))
        return EvalObject("sym", pts, 50.0, make_transform(Rs, np.zeros((2, 3))))
    return EvalObject("plain", pts, 50.0)


def test_evaluate_scene_counts_only_valid_and_invalid_gt_does_not_steal():
    obj = _obj(False)
    T_gt = make_transform(
        np.repeat(np.eye(3)[None], 3, 0), np.array([[0, 0, 500], [100, 0, 500], [200, 0, 500.0]])
    )
    valid = np.array([True, False, True])
    shift = make_transform(np.eye(3), np.array([1.0, 0.0, 0.0]))
    # Estimate 0 is on the invalid GT 1; estimate 1 is GT 0 (1 mm off); estimate 2 is far.
    T_est = np.stack(
        [T_gt[1], T_gt[0] @ shift, T_gt[2] @ make_transform(np.eye(3), np.array([0, 9.0, 0]))]
    )
    r = evaluate_scene(T_est, np.array([0.9, 0.8, 0.7]), T_gt, valid, obj)
    assert r.n_valid == 2 and r.n_estimates == 3
    assert r.correct["rt_5_10"] == 1 and r.correct["rt_2_3"] == 1
    assert r.correct["add"] == 1  # 9 mm > 0.1 * 50 mm
    assert r.matches["rt_5_10"].gt_of_estimate.tolist() == [1, 0, -1]
    empty = evaluate_scene(np.zeros((0, 4, 4)), np.zeros(0), T_gt, valid, obj)
    assert all(v == 0 for v in empty.correct.values())
    # neither the estimate of the invalid GT nor the far one is a duplicate
    assert r.n_duplicates == 0 and empty.n_duplicates == 0


def test_evaluate_scene_counts_second_estimates_of_one_object():
    """A second estimate of an object (valid or not) is a duplicate; a wrong one is not."""
    obj = _obj(False)
    T_gt = make_transform(np.repeat(np.eye(3)[None], 2, 0),
                          np.array([[0, 0, 500], [100, 0, 500.0]]))
    near = make_transform(np.eye(3), np.array([1.0, 0.0, 0.0]))
    far = make_transform(np.eye(3), np.array([30.0, 0.0, 0.0]))
    T_est = np.stack([T_gt[0], T_gt[0] @ near, T_gt[1], T_gt[1] @ near, T_gt[1] @ far])
    r = evaluate_scene(T_est, np.array([0.9, 0.8, 0.7, 0.6, 0.5]), T_gt,
                       np.array([True, False]), obj)
    assert r.n_estimates == 5 and r.n_duplicates == 2 and r.correct["add"] == 1


def test_symmetric_object_recall_uses_symmetries():
    sym, plain = _obj(True), _obj(False)
    T_gt = make_transform(np.eye(3), np.array([0.0, 0.0, 500.0]))[None]
    flip = make_transform(rotation_from_axis_angle(np.array([0, 0, np.pi])), np.zeros(3))
    T_est = T_gt @ flip
    r_sym = evaluate_scene(T_est, np.ones(1), T_gt, np.ones(1, bool), sym)
    r_plain = evaluate_scene(T_est, np.ones(1), T_gt, np.ones(1, bool), plain)
    assert all(v == 1 for v in r_sym.correct.values())
    assert all(v == 0 for v in r_plain.correct.values())


def test_accumulator_and_table_writers(tmp_path):
    obj = _obj(False)
    T_gt = make_transform(np.repeat(np.eye(3)[None], 2, 0), np.array([[0, 0, 500], [80, 0, 500.0]]))
    acc = RecallAccumulator()
    acc.add("gear", evaluate_scene(T_gt[:1], np.ones(1), T_gt, np.ones(2, bool), obj))
    acc.add("gear", evaluate_scene(T_gt, np.ones(2), T_gt, np.ones(2, bool), obj))
    acc.add("zigzag", evaluate_scene(T_gt, np.ones(2), T_gt, np.ones(2, bool), obj))
    rec = acc.recalls()
    assert rec["gear"]["add"] == pytest.approx(75.0) and rec["zigzag"]["rt_2_3"] == 100.0
    table = table_from_accumulator(
        acc,
        "test (detector=gt)",
        objects=["gear", "zigzag", "eye_bolt"],
        extra={"gear": {"match_precision": 90.0}},
        meta={"detector": "gt", "views": 4},
    )
    assert table.columns == [c.name for c in DEFAULT_CRITERIA] + ["match_precision"]
    all_row = table.all_row()
    assert all_row["add"] == pytest.approx(87.5)  # mean over objects, eye_bolt (NaN) skipped
    assert all_row["match_precision"] == pytest.approx(90.0)
    paths = table.write(tmp_path, "ensenso_4views")
    md = paths["markdown"].read_text()
    assert "| **ALL** | 87.5 |" in md and "(5mm,10°)" in md and "—" in md
    js = json.loads(paths["json"].read_text())
    assert js["all"]["add"] == pytest.approx(87.5) and js["rows"]["eye_bolt"]["add"] is None
    assert js["meta"]["detector"] == "gt" and js["meta"]["n_valid"]["gear"] == 4
    rows = list(csv.reader(io.StringIO(paths["csv"].read_text())))
    assert rows[0][0] == "object" and rows[-1][0] == "ALL"
    assert float(rows[-1][1]) == pytest.approx(87.5)
    assert not list(tmp_path.glob(".*tmp"))


def test_result_table_all_nan_column():
    t = ResultTable("t", ["a"], {"x": {"a": float("nan")}})
    assert math.isnan(t.all_row()["a"])


def test_eval_object_from_catalogue_models():
    from dkpmv.objects import get_object

    for name in ("zigzag", "gear"):
        obj = get_object(name)
        eo = EvalObject.from_object_model(obj, n_continuous=36)
        assert 1000 <= len(eo.points) <= 2000
        assert eo.diameter == pytest.approx(obj.diameter)
        assert eo.symmetric == obj.symmetric
        again = EvalObject.from_object_model(obj, n_continuous=36)
        np.testing.assert_array_equal(eo.points, again.points)  # seeded
        # Points lie on the model: within its bounding box.
        lo, hi = obj.mesh.bounds
        assert np.all(eo.points >= lo - 1e-6) and np.all(eo.points <= hi + 1e-6)
