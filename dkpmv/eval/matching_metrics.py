"""Quality of multi-view tracks against a known ground-truth assignment (precision / recall
of the track memberships), for tests, ablations and evaluation reports. An evaluation
metric, so it lives in ``dkpmv.eval`` above the matcher it scores."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dkpmv.matching.config import MatchResult

__all__ = ["MatchingScores", "matching_precision_recall"]


@dataclass(frozen=True)
class MatchingScores:
    """Quality of tracks against a known ground-truth assignment.

    Fields:
        precision: correct track memberships / all track memberships (1.0 with no tracks).
        recall: correct memberships / matchable detections (true detections of objects
            detected in at least two views; 1.0 when there are none).
        n_members: (view, instance) memberships over all tracks.
        n_correct: memberships whose ground-truth object is the track's object.
        n_matchable: the recall denominator.
        n_tracks: predicted tracks; n_objects: ground-truth objects detected in >= 2 views.
        false_unmatched: fraction of false detections (gt id < 0) left out of every track
            (1.0 when there are none).
    """

    precision: float
    recall: float
    n_members: int
    n_correct: int
    n_matchable: int
    n_tracks: int
    n_objects: int
    false_unmatched: float


def matching_precision_recall(
    result: MatchResult | Sequence[np.ndarray], gt_ids: Sequence[np.ndarray]
) -> MatchingScores:
    """Score tracks against the ground truth of which object each detection is.

    A track's object is the most frequent ground-truth id among its members (ties: the
    smallest id); when several tracks claim one object, the track with more members of it
    keeps it (then the earlier track) and the others count as wrong. A membership is correct
    when its detection is the track's object.

    Args:
        result: a :class:`MatchResult` or its per-view assignment arrays (I_v,) (-1 = none).
        gt_ids: per view, (I_v,) int ground-truth object id of each detection, -1 for a false
            detection.
    """
    assignment = result.assignment if isinstance(result, MatchResult) else list(result)
    if len(assignment) != len(gt_ids):
        raise ValueError(f"gt_ids: expected {len(assignment)} views, got {len(gt_ids)}")
    members: dict[int, list[int]] = {}
    views_of_obj: dict[int, set[int]] = {}
    n_false = n_false_un = 0
    for v, (a, g) in enumerate(zip(assignment, gt_ids)):
        a = np.asarray(a)
        g = np.asarray(g)
        if a.shape != g.shape:
            raise ValueError(f"gt_ids[{v}]: expected shape {a.shape}, got {g.shape}")
        for t, gid in zip(a.tolist(), g.tolist()):
            if gid >= 0:
                views_of_obj.setdefault(gid, set()).add(v)
            else:
                n_false += 1
                n_false_un += t < 0
            if t >= 0:
                members.setdefault(t, []).append(gid)
    matchable_objs = {o for o, vs in views_of_obj.items() if len(vs) >= 2}
    n_matchable = sum(int(np.sum(np.asarray(g) == o)) for g in gt_ids for o in matchable_objs)
    claims = []  # (-count, track, obj)
    for t, gids in members.items():
        real = [x for x in gids if x >= 0]
        if not real:
            continue
        vals, counts = np.unique(real, return_counts=True)
        obj = int(vals[np.argmax(counts)])
        claims.append((-int(counts.max()), t, obj))
    owner: dict[int, int] = {}
    n_correct = n_correct_matchable = 0
    for negc, t, obj in sorted(claims):
        if obj in owner:
            continue
        owner[obj] = t
        n_correct += -negc
        if obj in matchable_objs:
            n_correct_matchable += -negc
    n_members = sum(len(g) for g in members.values())
    return MatchingScores(
        precision=n_correct / n_members if n_members else 1.0,
        recall=n_correct_matchable / n_matchable if n_matchable else 1.0,
        n_members=n_members,
        n_correct=n_correct,
        n_matchable=n_matchable,
        n_tracks=len(members),
        n_objects=len(matchable_objs),
        false_unmatched=n_false_un / n_false if n_false else 1.0,
    )
