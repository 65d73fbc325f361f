"""Stage 1: a dense, outlier-free point cloud from multi-view keypoints.

RANSAC over view pairs: each pair triangulates every keypoint seen in both views (all
pairs and points in one batched midpoint triangulation), the points are reprojected into
every view and each (point, view) observation within tau1 px is an inlier. The best pair
(score: MSAC, or the paper's Eq. 22 inliers / (1 + summed error)) fixes the inlier mask;
each point is then re-triangulated by weighted multi-view DLT from its inlier views
(>= 2), optionally re-gated and re-triangulated once more.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dkpmv.geometry.camera import project_world_points
from dkpmv.geometry.ransac import all_pairs, sample_pairs
from dkpmv.geometry.triangulation import triangulate_multiview, triangulate_two_view
from dkpmv.pose.types import MultiViewKeypoints, SolverConfig

__all__ = ["Stage1Result", "reprojection_errors", "projection_errors", "reconstruct_points"]


@dataclass
class Stage1Result:
    """Stage-1 output.

    Attributes:
        points: (N, 3) world points, mm; NaN where not reconstructed.
        valid: (N,) bool, reconstructed from >= 2 inlier views.
        inliers: (V, N) bool, (point, view) inliers of the reconstructed points.
        pair: (2,) the winning view pair (-1, -1 if none).
        message: why nothing was reconstructed (empty otherwise).
    """

    points: np.ndarray
    valid: np.ndarray
    inliers: np.ndarray
    pair: tuple[int, int]
    message: str = ""


def reprojection_errors(
    K: np.ndarray, T_cam_world: np.ndarray, X: np.ndarray, keypoints: np.ndarray,
    usable: np.ndarray, per_view: bool = False,
) -> np.ndarray:
    """Reprojection errors (..., V, N), px, of world points X, mm: (..., N, 3) shared by all
    views, or with ``per_view`` (..., V, N, 3) view v's own points (as
    :func:`~dkpmv.geometry.camera.project_world_points`); inf where unusable or NaN
    (including behind the camera)."""
    return projection_errors(project_world_points(X, K, T_cam_world, per_view=per_view)[0],
                             keypoints, usable)


def projection_errors(uv: np.ndarray, keypoints: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """Distances (..., V, N), px, of projections uv (..., V, N, 2) to the keypoints
    (V, N, 2); inf where unusable (V, N) or the projection is NaN."""
    d = uv - keypoints
    e = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)
    e[~(usable & np.isfinite(e))] = np.inf
    return e


def _pair_errors(K, T, kp, usable, pairs, shared):
    """Reprojection errors (P, V, N) of each pair's two-view triangulation; inf if unusable."""
    a, b = pairs[:, 0], pairs[:, 1]
    tri = triangulate_two_view(K[a], T[a], kp[a], K[b], T[b], kp[b])  # (P, N, 3)
    err = reprojection_errors(K, T, tri.points, kp, usable)  # (P, V, N)
    err[~np.broadcast_to((tri.valid & shared)[:, None, :], err.shape)] = np.inf
    return err


def _pair_scores(err, pairs, tau, kind, own_views):
    """Score (P,) of every view pair from its errors (P, V, N) (modified in place).

    "paper" (Eq. 22: inliers / (1 + summed error over all (point, view) pairs)),
    "paper_inliers" (inliers / (1 + summed inlier error)) or "msac". Unless ``own_views``, the
    pair's own two views are left out (with >= 3 views): a two-view triangulation
    reprojects almost exactly into its own views whatever its depth error, so only the
    other views test it.
    """
    if not own_views and err.shape[1] >= 3:
        rows = np.arange(len(pairs))
        err[rows, pairs[:, 0]] = np.inf
        err[rows, pairs[:, 1]] = np.inf
    inl = err < tau
    if kind == "paper":
        # Eq. 22: inliers / (1 + sum of the errors over all (point, view) pairs), every
        # reprojected point in every (judging) view, outliers included.
        total = np.where(np.isfinite(err), err, 0.0).sum(axis=(1, 2))
        return inl.sum(axis=(1, 2)) / (1.0 + total)
    if kind == "paper_inliers":
        return inl.sum(axis=(1, 2)) / (1.0 + np.where(inl, err, 0.0).sum(axis=(1, 2)))
    return np.where(inl, 1.0 - (err / tau) ** 2, 0.0).sum(axis=(1, 2))


def reconstruct_points(
    obs: MultiViewKeypoints, config: SolverConfig, rng: np.random.Generator,
    pair_rank: int = 0, cache: dict | None = None,
) -> Stage1Result:
    """Run stage 1 on ``obs`` (see the module docstring).

    ``pair_rank`` r > 0 builds the reconstruction from the r-th best pair instead of the
    best (the last one when there are fewer pairs): extra hypotheses for symmetric objects,
    whose per-view labels can make an inconsistent pair score best. Calls on the same
    ``obs`` and config may share a ``cache`` dict: the pair scoring is then done once.
    """
    V, N = obs.num_views, obs.num_points
    usable = obs.usable()
    kp = np.where(usable[..., None], obs.keypoints, np.nan)
    K, T = obs.K, obs.T_cam_world
    empty = Stage1Result(
        points=np.full((N, 3), np.nan), valid=np.zeros(N, bool),
        inliers=np.zeros((V, N), bool), pair=(-1, -1),
    )
    views_ok = np.flatnonzero(usable.sum(axis=1) >= 1)
    if len(views_ok) < 2:
        empty.message = f"fewer than 2 views with usable keypoints ({len(views_ok)})"
        return empty

    # Candidate pairs among the usable views: all of them up to 8 views, else a sample.
    if len(views_ok) <= 8:
        pairs = views_ok[all_pairs(len(views_ok))]
    else:
        pairs = views_ok[sample_pairs(rng, len(views_ok), config.max_view_pairs)]
    shared = usable[pairs[:, 0]] & usable[pairs[:, 1]]  # (P, N)
    keep = shared.sum(axis=1) >= 3
    if not np.any(keep):
        empty.message = "no view pair shares 3 or more usable keypoints"
        return empty
    pairs, shared = pairs[keep], shared[keep]

    tau = config.tau1_px
    # Score the pairs on a random subset of the points seen in >= 2 views (all of them
    # when few), then build the winner's inlier mask from every point.
    if cache is not None and "order" in cache:
        sub, err_sub, order = cache["sub"], cache["err_sub"], cache["order"]
    else:
        cand = np.flatnonzero(usable.sum(axis=0) >= 2)
        if len(pairs) > 1 and len(cand) > config.stage1_score_points:
            sub = np.sort(rng.choice(cand, size=config.stage1_score_points, replace=False))
        else:
            sub = cand
        err_sub = _pair_errors(K, T, kp[:, sub], usable[:, sub], pairs, shared[:, sub])
        score = _pair_scores(err_sub.copy(), pairs, tau, config.pair_score,
                             config.pair_score_own_views)
        order = np.argsort(-score, kind="stable")  # first maximum first: deterministic
        if cache is not None:
            cache.update(sub=sub, err_sub=err_sub, order=order)
    best = int(order[min(pair_rank, len(order) - 1)])
    a, b = pairs[:, 0], pairs[:, 1]
    err = _pair_errors(K, T, kp, usable, pairs[best : best + 1], shared[best : best + 1])[0]
    mask = err < tau
    if config.stage1_complete_views:
        # Points the winning pair could not reconstruct: take each one's own best pair,
        # if at least stage1_complete_views views (the pair and others) confirm it.
        inl_sub = err_sub < tau  # (P, V, S)
        per_point = np.where(inl_sub, 1.0 - (err_sub / tau) ** 2, 0.0).sum(axis=1)  # (P, S)
        p_best = np.argmax(per_point, axis=0)
        m_best = inl_sub[p_best, :, np.arange(len(sub))].T  # (V, S)
        fill = (mask[:, sub].sum(axis=0) < 2) & (m_best.sum(axis=0) >= config.stage1_complete_views)
        mask[:, sub[fill]] = m_best[:, fill]

    weights = obs.weight_array()
    res = triangulate_multiview(K, T, kp, mask=mask, weights=weights)
    for _ in range(config.stage1_refits):
        X = np.where(res.valid[:, None], res.points, np.nan)
        e = reprojection_errors(K, T, X, kp, usable)
        new_mask = (e < tau) & res.valid[None, :]
        # Points lost by the re-gate keep their previous mask (no worse than before).
        lost = res.valid & (new_mask.sum(axis=0) < 2)
        new_mask[:, lost] = mask[:, lost]
        mask = new_mask
        res = triangulate_multiview(K, T, kp, mask=mask, weights=weights)
    valid = res.valid
    mask &= valid[None, :]
    msg = "" if valid.sum() >= 3 else f"only {int(valid.sum())} points reconstructed (need 3)"
    return Stage1Result(
        points=res.points, valid=valid, inliers=mask, pair=(int(a[best]), int(b[best])),
        message=msg,
    )
