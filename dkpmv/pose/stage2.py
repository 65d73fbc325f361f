"""Stage 2: align the model keypoints to the reconstructed points (Umeyama in RANSAC).

Hypotheses from 3-point samples are fitted by batched Umeyama and all scored in one
array operation (MSAC: sum of min(r², tau2²)); batches are drawn until the adaptive
RANSAC count for the best inlier ratio so far is reached. The best hypothesis is refit
by weighted Umeyama on its inliers (re-gated between refits).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dkpmv.geometry.ransac import ransac_iterations, sample_subsets
from dkpmv.geometry.umeyama import umeyama
from dkpmv.pose.types import SolverConfig

__all__ = ["Stage2Result", "align_points"]


@dataclass
class Stage2Result:
    """Stage-2 output.

    Attributes:
        T_world_obj: (4, 4) alignment, NaN when it failed.
        inliers: (M,) bool over the given point pairs (residual < tau2).
        hypotheses: number of 3-point hypotheses scored.
        message: why it failed (empty on success).
    """

    T_world_obj: np.ndarray
    inliers: np.ndarray
    hypotheses: int
    message: str = ""


def _residuals(T: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Squared residuals (..., M) of dst - T src for transforms (..., 4, 4)."""
    batch = T.shape[:-2]
    R = T[..., :3, :3].reshape(-1, 3, 3)
    # One GEMM for all hypotheses: src (M, 3) @ [R_1^T ... R_H^T] (3, 3H).
    pred = (src @ np.swapaxes(R, 1, 2).transpose(1, 0, 2).reshape(3, -1)).reshape(len(src), -1, 3)
    d = np.swapaxes(pred, 0, 1) + T[..., :3, 3].reshape(-1, 1, 3) - dst
    return (d[..., 0] ** 2 + d[..., 1] ** 2 + d[..., 2] ** 2).reshape(batch + (len(src),))


def align_points(
    model_points: np.ndarray,
    points: np.ndarray,
    weights: np.ndarray,
    config: SolverConfig,
    rng: np.random.Generator,
) -> Stage2Result:
    """RANSAC + weighted Umeyama: T_world_obj with points ≈ T model_points.

    Args:
        model_points: (M, 3) model keypoints, object frame, mm.
        points: (M, 3) their reconstructions, world frame, mm.
        weights: (M,) positive refit weights.
    """
    M = len(points)
    if M < 3:
        return Stage2Result(np.full((4, 4), np.nan), np.zeros(M, bool), 0, "fewer than 3 points")
    tau2 = config.tau2_mm**2
    best_cost, best_T, best_inl = np.inf, None, 0
    drawn = 0
    needed = config.stage2_max_hypotheses
    while drawn < min(needed, config.stage2_max_hypotheses):
        count = min(config.stage2_batch, config.stage2_max_hypotheses - drawn)
        idx = sample_subsets(rng, M, 3, count)  # (H, 3)
        T = umeyama(model_points[idx], points[idx])  # (H, 4, 4)
        r2 = _residuals(T, model_points, points)  # (H, M)
        cost = np.minimum(r2, tau2).sum(axis=1)
        h = int(np.argmin(cost))
        drawn += count
        if cost[h] < best_cost:
            best_cost, best_T = cost[h], T[h]
            best_inl = int((r2[h] < tau2).sum())
            needed = ransac_iterations(best_inl / M, 3, config.stage2_confidence)
    inliers = _residuals(best_T, model_points, points) < tau2
    T_best = best_T
    for k in range(config.stage2_refits):
        if inliers.sum() < 3:
            break
        T_new = umeyama(model_points[inliers], points[inliers], weights[inliers])
        new_inliers = _residuals(T_new, model_points, points) < tau2
        if k > 0 and new_inliers.sum() < inliers.sum():
            break  # the re-gate shrank the set: keep the previous refit
        T_best, inliers = T_new, new_inliers
    if inliers.sum() < 3:
        return Stage2Result(
            np.full((4, 4), np.nan), inliers, drawn,
            f"alignment found only {int(inliers.sum())} inliers within tau2 (need 3)",
        )
    return Stage2Result(T_best, inliers, drawn)
