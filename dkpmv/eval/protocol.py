"""The ROBI evaluation protocol: valid ground truths, BOP-style greedy matching, recalls.

Protocol (DESIGN.md §1 step 6, issue 5):
1. A ground-truth instance is *valid* when its visibility score, aggregated over the views
   chosen for the scene, exceeds 0.75 (:func:`valid_gt_mask`; default aggregation ``"max"``:
   the multi-view system must find every object that at least one of its cameras sees well).
2. For each criterion separately, estimates are matched greedily to ground truths
   (:func:`greedy_match`): in descending score order, each estimate takes the still-unmatched
   ground truth with the smallest error among those it is correct for. Matching runs over
   ALL ground truths, valid or not, so an estimate of a barely visible object cannot steal a
   valid one; only matches to valid ground truths are counted (as in the BOP toolkit).
3. Recall of an object = matched valid ground truths / valid ground truths, summed over its
   scenes (:class:`RecallAccumulator`); the table's ALL row is the mean over objects.

Criteria (:data:`DEFAULT_CRITERIA`): ``add`` (ADD < 0.1 diameter; for symmetric objects the
minimum over symmetry-equivalent ground truths, or ADD-S, per ``EvalObject.add_mode``),
``rt_5_10`` (5 mm, 10 deg) and ``rt_2_3`` (2 mm, 3 deg), both with the symmetric minimum.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from dkpmv.eval.metrics import adds_error, rt_normalized_error, symmetric_add_error
from dkpmv.geometry.transforms import check_transforms
from dkpmv.objects.symmetry import CONTINUOUS_STEPS
from dkpmv.pose.symmetry import check_symmetries

__all__ = [
    "VISIBILITY_THRESHOLD",
    "AGGREGATIONS",
    "DEFAULT_AGGREGATION",
    "visibility_matrix",
    "valid_gt_mask",
    "Criterion",
    "DEFAULT_CRITERIA",
    "EvalObject",
    "criterion_errors",
    "GreedyMatch",
    "greedy_match",
    "SceneResult",
    "evaluate_scene",
    "RecallAccumulator",
]

VISIBILITY_THRESHOLD = 0.75
AGGREGATIONS = ("max", "mean", "min", "any_view", "all_views")
"""``max``: best view; ``mean``: mean over the chosen views that give a score; ``min``: worst
view. ``any_view`` / ``all_views`` are readable aliases of ``max`` / ``min`` (with a strict
threshold, "visible enough in some view" is exactly "max > threshold")."""
DEFAULT_AGGREGATION = "max"


def visibility_matrix(
    view_visibilities: Sequence[Mapping[int, float]], instance_ids: Sequence[int]
) -> np.ndarray:
    """(G, V) visibility scores of ``instance_ids`` in each view; NaN where a view gives none.

    ``view_visibilities[v]`` maps instance id -> visibility in view v (``RobiView.visibility``);
    this equals stacking ``RobiScene.visibility(i)`` over the instances.
    """
    ids = list(instance_ids)
    vis = np.full((len(ids), len(view_visibilities)), np.nan)
    for v, vv in enumerate(view_visibilities):
        for g, i in enumerate(ids):
            if i in vv:
                vis[g, v] = float(vv[i])
    return vis


def valid_gt_mask(
    visibility: np.ndarray,
    threshold: float = VISIBILITY_THRESHOLD,
    aggregation: str = DEFAULT_AGGREGATION,
    unknown_valid: bool = True,
) -> np.ndarray:
    """Bool (G,): instances whose aggregated visibility over the chosen views > ``threshold``.

    Args:
        visibility: (G, V) scores in [0, 1] of G instances in the V chosen views; NaN =
            unknown (the view's file gives no score), skipped by the aggregation.
        threshold: strict lower bound (0.75 in ROBI and the paper).
        aggregation: one of :data:`AGGREGATIONS`.
        unknown_valid: what an instance with no known score in any chosen view is (plain
            JSON views carry no visibility): valid (default; nothing to exclude it on) or not.
    """
    vis = np.asarray(visibility, dtype=np.float64)
    if vis.ndim != 2:
        raise ValueError(f"visibility: expected shape (G, V), got {vis.shape}")
    if aggregation not in AGGREGATIONS:
        raise ValueError(f"aggregation: expected one of {AGGREGATIONS}, got {aggregation!r}")
    known = np.isfinite(vis)
    any_known = known.any(axis=1)
    filled_lo = np.where(known, vis, -np.inf)
    filled_hi = np.where(known, vis, np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        if aggregation in ("max", "any_view"):
            agg = filled_lo.max(axis=1, initial=-np.inf)
        elif aggregation == "mean":
            agg = np.where(known, vis, 0.0).sum(axis=1) / known.sum(axis=1)
        else:
            agg = filled_hi.min(axis=1, initial=np.inf)
    return np.where(any_known, agg > threshold, unknown_valid)


@dataclass(frozen=True)
class Criterion:
    """One correctness criterion.

    Fields:
        name: column key (``"add"``, ``"rt_5_10"``, ...).
        kind: ``"rt"`` (rotation + translation thresholds) or ``"add"``.
        max_rot_deg, max_trans_mm: thresholds of an ``"rt"`` criterion.
        add_fraction: ADD threshold as a fraction of the diameter (``"add"`` criterion).
        label: column title in tables.
    """

    name: str
    kind: str
    max_rot_deg: float = 0.0
    max_trans_mm: float = 0.0
    add_fraction: float = 0.1
    label: str = ""

    def __post_init__(self) -> None:
        if self.kind not in ("rt", "add"):
            raise ValueError(f"Criterion.kind: expected 'rt' or 'add', got {self.kind!r}")
        if self.kind == "rt" and (self.max_rot_deg <= 0 or self.max_trans_mm <= 0):
            raise ValueError(f"Criterion {self.name!r}: rt thresholds must be > 0")
        if self.kind == "add" and self.add_fraction <= 0:
            raise ValueError(f"Criterion {self.name!r}: add_fraction must be > 0")


DEFAULT_CRITERIA: tuple[Criterion, ...] = (
    Criterion("add", "add", add_fraction=0.1, label="ADD"),
    Criterion("rt_5_10", "rt", max_rot_deg=10.0, max_trans_mm=5.0, label="(5mm,10°)"),
    Criterion("rt_2_3", "rt", max_rot_deg=3.0, max_trans_mm=2.0, label="(2mm,3°)"),
)


@dataclass(frozen=True)
class EvalObject:
    """What the metrics need to know about an object.

    Fields:
        name: object short name.
        points: (P, 3) model points (object frame, mm) for ADD / ADD-S.
        diameter: mm.
        symmetries: (M, 4, 4) symmetry group including the identity (identity only when
            the object is not symmetric).
        add_mode: ADD variant for symmetric objects, ``"min_sym"`` (minimum over the
            symmetries, default) or ``"adds"``; objects with only the identity always use
            plain ADD.
    """

    name: str
    points: np.ndarray
    diameter: float
    symmetries: np.ndarray = field(default_factory=lambda: np.eye(4)[None])
    add_mode: str = "min_sym"

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise ValueError(f"EvalObject.points: expected (P, 3), got {pts.shape}")
        if self.diameter <= 0:
            raise ValueError(f"EvalObject.diameter: expected > 0 mm, got {self.diameter}")
        if self.add_mode not in ("min_sym", "adds"):
            raise ValueError(
                f"EvalObject.add_mode: expected 'min_sym' or 'adds', got {self.add_mode!r}"
            )
        object.__setattr__(self, "points", pts)
        G = check_symmetries(self.symmetries, default_identity=True)
        object.__setattr__(self, "symmetries", G)

    @property
    def symmetric(self) -> bool:
        return self.symmetries.shape[0] > 1

    @classmethod
    def from_object_model(
        cls,
        obj,
        max_points: int = 2000,
        min_points: int = 1000,
        n_continuous: int = CONTINUOUS_STEPS,
        add_mode: str = "min_sym",
        seed: int = 0,
    ) -> EvalObject:
        """Build from a ``dkpmv.objects.ObjectModel`` (mesh points, diameter, symmetries).

        ADD uses the mesh vertices as BOP does (dense scanned/CAD meshes such as ROBI's);
        meshes with more than ``max_points`` vertices are subsampled, and coarse meshes with
        fewer than ``min_points`` vertices (procedural CAD: vertices only at corners, which
        would weight ADD towards them) get ``min_points`` area-uniform surface samples
        instead. Both use ``seed`` so repeated evaluations agree.
        """
        verts = np.asarray(obj.mesh.vertices, dtype=np.float64)
        if len(verts) > max_points:
            idx = np.random.default_rng(seed).choice(len(verts), max_points, replace=False)
            verts = verts[np.sort(idx)]
        elif len(verts) < min_points:
            import trimesh  # lazily: only needed for ObjectModel meshes

            verts, _ = trimesh.sample.sample_surface(obj.mesh, min_points, seed=seed)
            verts = np.asarray(verts, dtype=np.float64)
        return cls(
            name=obj.name,
            points=verts,
            diameter=float(obj.diameter),
            symmetries=obj.symmetry_transforms(n_continuous=n_continuous),
            add_mode=add_mode,
        )


def criterion_errors(
    T_est: np.ndarray, T_gt: np.ndarray, obj: EvalObject, criterion: Criterion
) -> np.ndarray:
    """Errors (*,) normalised by the criterion's threshold: correct exactly when < 1."""
    if criterion.kind == "rt":
        return rt_normalized_error(
            T_est, T_gt, criterion.max_rot_deg, criterion.max_trans_mm, obj.symmetries
        )
    thr = criterion.add_fraction * obj.diameter
    if obj.symmetric and obj.add_mode == "adds":
        return adds_error(T_est, T_gt, obj.points) / thr
    # Exact below the threshold, a lower bound above it: enough to decide and to rank.
    return symmetric_add_error(T_est, T_gt, obj.points, obj.symmetries, max_error=thr) / thr


@dataclass(frozen=True)
class GreedyMatch:
    """Result of :func:`greedy_match`.

    Fields:
        gt_of_estimate: (E,) index of the matched ground truth, -1 when unmatched.
        estimate_of_gt: (G,) index of the matched estimate, -1 when unmatched.
        error: (E,) error of each estimate's match, inf when unmatched.
    """

    gt_of_estimate: np.ndarray
    estimate_of_gt: np.ndarray
    error: np.ndarray


def greedy_match(scores: np.ndarray, errors: np.ndarray, threshold: float = 1.0) -> GreedyMatch:
    """BOP-style greedy one-to-one matching of estimates to ground truths.

    Estimates are visited in descending score (ties: lower index first); each takes the
    unmatched ground truth with the smallest error among those with ``error < threshold``.

    Args:
        scores: (E,) estimate confidences.
        errors: (E, G) errors of every estimate against every ground truth (NaN = no match).
        threshold: strict correctness bound on ``errors``.
    """
    scores = np.asarray(scores, dtype=np.float64)
    errors = np.asarray(errors, dtype=np.float64)
    if scores.ndim != 1:
        raise ValueError(f"scores: expected shape (E,), got {scores.shape}")
    if errors.ndim != 2 or errors.shape[0] != scores.shape[0]:
        raise ValueError(f"errors: expected shape ({scores.shape[0]}, G), got {errors.shape}")
    E, G = errors.shape
    gt_of_est = np.full(E, -1, dtype=np.int64)
    est_of_gt = np.full(G, -1, dtype=np.int64)
    err_out = np.full(E, np.inf)
    err = np.where(np.isfinite(errors), errors, np.inf)
    taken = np.zeros(G, dtype=bool)
    for e in np.argsort(-scores, kind="stable"):
        cand = np.where(taken | (err[e] >= threshold), np.inf, err[e])
        if G == 0 or not np.isfinite(cand).any():
            continue
        g = int(np.argmin(cand))
        gt_of_est[e], est_of_gt[g], err_out[e] = g, e, err[e, g]
        taken[g] = True
    return GreedyMatch(gt_of_est, est_of_gt, err_out)


@dataclass(frozen=True)
class SceneResult:
    """Evaluation of one scene for one object.

    Fields:
        n_gt: ground-truth instances in the scene.
        n_valid: valid ground truths (the recall denominator).
        n_estimates: estimates submitted.
        correct: criterion name -> number of valid ground truths matched.
        matches: criterion name -> :class:`GreedyMatch`.
        valid: (G,) validity mask used.
        n_duplicates: estimates that the first criterion (ADD) matched to no ground truth
            although they are correct for one that a better-scored estimate took: a second
            estimate of one physical object (valid or not).
    """

    n_gt: int
    n_valid: int
    n_estimates: int
    correct: dict[str, int]
    matches: dict[str, GreedyMatch]
    valid: np.ndarray
    n_duplicates: int = 0


def evaluate_scene(
    T_est: np.ndarray,
    scores: np.ndarray,
    T_gt: np.ndarray,
    valid: np.ndarray,
    obj: EvalObject,
    criteria: Sequence[Criterion] = DEFAULT_CRITERIA,
) -> SceneResult:
    """Match estimates (E, 4, 4) with ``scores`` (E,) to ground truths (G, 4, 4) per criterion.

    All poses must be in the same frame (world frame for the multi-view pipeline).
    ``valid`` (G,) is the :func:`valid_gt_mask` of the scene.
    """
    T_est = check_transforms(np.asarray(T_est, dtype=np.float64).reshape(-1, 4, 4), "T_est")
    T_gt = check_transforms(np.asarray(T_gt, dtype=np.float64).reshape(-1, 4, 4), "T_gt")
    scores = np.asarray(scores, dtype=np.float64).reshape(-1)
    valid = np.asarray(valid, dtype=bool).reshape(-1)
    if scores.shape[0] != T_est.shape[0]:
        raise ValueError(f"scores: expected shape ({T_est.shape[0]},), got {scores.shape}")
    if valid.shape[0] != T_gt.shape[0]:
        raise ValueError(f"valid: expected shape ({T_gt.shape[0]},), got {valid.shape}")
    correct: dict[str, int] = {}
    matches: dict[str, GreedyMatch] = {}
    n_duplicates = 0
    for k, crit in enumerate(criteria):
        if len(T_est) and len(T_gt):
            errs = criterion_errors(T_est[:, None], T_gt[None], obj, crit)
        else:
            errs = np.zeros((len(T_est), len(T_gt)))
        errs = errs.reshape(len(T_est), len(T_gt))
        m = greedy_match(scores, errs)
        matches[crit.name] = m
        correct[crit.name] = int(np.sum(valid & (m.estimate_of_gt >= 0)))
        if k == 0 and len(T_gt):
            n_duplicates = int(np.sum((m.gt_of_estimate < 0)
                                      & np.any(np.nan_to_num(errs, nan=np.inf) < 1.0, axis=1)))
    return SceneResult(
        n_gt=len(T_gt),
        n_valid=int(valid.sum()),
        n_estimates=len(T_est),
        correct=correct,
        matches=matches,
        valid=valid,
        n_duplicates=n_duplicates,
    )


class RecallAccumulator:
    """Sums matched and valid counts per object over scenes; recalls in percent.

    >>> acc = RecallAccumulator()
    >>> acc.add("gear", scene_result)            # doctest: +SKIP
    >>> acc.recalls()["gear"]["rt_5_10"]         # doctest: +SKIP
    """

    def __init__(self, criteria: Sequence[Criterion] = DEFAULT_CRITERIA) -> None:
        self.criteria = tuple(criteria)
        self.n_valid: dict[str, int] = {}
        self.n_scenes: dict[str, int] = {}
        self.n_estimates: dict[str, int] = {}
        self.correct: dict[str, dict[str, int]] = {}

    def add(self, object_name: str, result: SceneResult) -> None:
        self.n_valid[object_name] = self.n_valid.get(object_name, 0) + result.n_valid
        self.n_scenes[object_name] = self.n_scenes.get(object_name, 0) + 1
        self.n_estimates[object_name] = self.n_estimates.get(object_name, 0) + result.n_estimates
        per = self.correct.setdefault(object_name, {c.name: 0 for c in self.criteria})
        for c in self.criteria:
            per[c.name] += result.correct[c.name]

    def recalls(self) -> dict[str, dict[str, float]]:
        """Object -> criterion -> recall in % (NaN when the object has no valid instance)."""
        out: dict[str, dict[str, float]] = {}
        for obj, per in self.correct.items():
            n = self.n_valid[obj]
            out[obj] = {k: (100.0 * v / n if n else float("nan")) for k, v in per.items()}
        return out
