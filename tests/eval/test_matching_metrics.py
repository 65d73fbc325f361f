"""dkpmv.eval.matching_metrics: precision / recall of track memberships, by hand."""

import numpy as np
import pytest

from dkpmv.eval.matching_metrics import matching_precision_recall


def test_precision_recall_hand_case():
    # Two views; track 0 = object 7 in both, track 1 = object 8 + a false detection.
    assign = [np.array([0, 1, -1]), np.array([1, 0, -1])]
    gt = [np.array([7, 8, -1]), np.array([-1, 7, 8])]
    s = matching_precision_recall(assign, gt)
    assert s.n_members == 4 and s.n_correct == 3 and s.precision == 0.75
    assert s.n_matchable == 4 and s.recall == 0.75 and s.false_unmatched == 0.5


def test_view_count_mismatch_names_the_argument():
    assign = [np.array([0, 1, -1]), np.array([1, 0, -1])]
    with pytest.raises(ValueError, match="gt_ids"):
        matching_precision_recall(assign, [np.array([7, 8, -1])])
