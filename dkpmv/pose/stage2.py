"""Stage 2: align the model keypoints to the reconstructed points (Umeyama in RANSAC).

Hypotheses from 3-point samples are fitted in closed form (:func:`align_triplets`: the
exact least-squares rotation of three points, without an SVD) and all scored in one
array operation (MSAC: sum of min(r², tau2²)); batches are drawn until the adaptive
RANSAC count for the best inlier ratio so far is reached. With ``noise_adaptive`` the
gate is ``max(tau2_mm, tau2_sigmas * sigma3)``, sigma3 the robust scale (mm per
coordinate) of the best hypothesis' 3D residuals. The best hypothesis is refit by
weighted Umeyama on its inliers (re-gated between refits).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dkpmv.geometry.ransac import ransac_iterations, sample_subsets
from dkpmv.geometry.transforms import cross_rows
from dkpmv.geometry.umeyama import umeyama
from dkpmv.pose.noise import residual_scale
from dkpmv.pose.types import SolverConfig

__all__ = ["Stage2Result", "align_points", "align_triplets"]


@dataclass
class Stage2Result:
    """Stage-2 output.

    Attributes:
        T_world_obj: (4, 4) alignment, NaN when it failed.
        inliers: (M,) bool over the given point pairs (residual < tau2).
        hypotheses: number of 3-point hypotheses scored.
        message: why it failed (empty on success).
        tau2_mm: the gate used (``tau2_mm`` or its noise-adaptive value).
        sigma_mm: the 3D residual scale it was derived from (NaN if not estimated).
    """

    T_world_obj: np.ndarray
    inliers: np.ndarray
    hypotheses: int
    message: str = ""
    tau2_mm: float = float("nan")
    sigma_mm: float = float("nan")


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2 + v[:, 2] ** 2)
    return v / np.maximum(n, 1e-300)[:, None]


def align_triplets(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Least-squares rigid transforms (H, 4, 4) of 3-point samples, dst ≈ R src + t.

    Three points are coplanar, so the optimal rotation (the SVD/Umeyama one) maps the
    normal of the source triangle to that of the target and then rotates in the plane
    by the 2D Procrustes angle ``atan2(sum p x q, sum p . q)`` of the centred in-plane
    coordinates: closed form, a few dozen array operations for all H samples at once.

    Args:
        src, dst: (H, 3, 3) samples x points x xyz (model frame / world frame, mm).
    """
    cs, cd = src.mean(axis=1), dst.mean(axis=1)
    a, b = src - cs[:, None], dst - cd[:, None]
    n_s = _unit(cross_rows(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0]))
    n_d = _unit(cross_rows(b[:, 1] - b[:, 0], b[:, 2] - b[:, 0]))
    # a[:, 0] is orthogonal to the normal (the points are centred in their plane).
    u_s, u_d = _unit(a[:, 0]), _unit(b[:, 0])
    v_s, v_d = cross_rows(n_s, u_s), cross_rows(n_d, u_d)
    F_s = np.stack([u_s, v_s, n_s], axis=2)  # (H, 3, 3) columns: in-plane frame + normal
    F_d = np.stack([u_d, v_d, n_d], axis=2)
    p = (a @ F_s)[..., :2]  # (H, 3, 2) in-plane coordinates
    q = (b @ F_d)[..., :2]
    dot = np.sum(p * q, axis=(1, 2))
    crs = np.sum(p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0], axis=1)
    th = np.arctan2(crs, dot)
    c, s = np.cos(th), np.sin(th)
    R2 = np.zeros((len(th), 3, 3))
    R2[:, 0, 0], R2[:, 0, 1], R2[:, 1, 0], R2[:, 1, 1], R2[:, 2, 2] = c, -s, s, c, 1.0
    R = F_d @ R2 @ np.swapaxes(F_s, 1, 2)
    T = np.zeros((len(th), 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = cd - np.einsum("hij,hj->hi", R, cs)
    T[:, 3, 3] = 1.0
    return T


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
    best_cost, best_T, best_r2 = np.inf, None, None
    drawn = 0
    needed = config.stage2_max_hypotheses
    sigma = float("nan")
    while drawn < min(needed, config.stage2_max_hypotheses):
        count = min(config.stage2_batch, config.stage2_max_hypotheses - drawn)
        idx = sample_subsets(rng, M, 3, count)  # (H, 3)
        T = align_triplets(model_points[idx], points[idx])  # (H, 4, 4)
        r2 = _residuals(T, model_points, points)  # (H, M)
        cost = np.minimum(r2, tau2).sum(axis=1)
        h = int(np.argmin(cost))
        drawn += count
        if cost[h] < best_cost:
            best_T, best_r2 = T[h], r2[h]
            if config.noise_adaptive:
                # The gate follows the reconstruction's own 3D error scale (never below
                # tau2_mm): noisy keypoints triangulate to points several mm off.
                sigma = residual_scale(np.sqrt(best_r2), dof=3, cut=config.sigma_cut)
                if np.isfinite(sigma):
                    tau2 = max(config.tau2_mm, config.tau2_sigmas * sigma) ** 2
            best_cost = float(np.minimum(best_r2, tau2).sum())
            needed = ransac_iterations(float((best_r2 < tau2).mean()), 3,
                                       config.stage2_confidence)
    inliers = best_r2 < tau2
    T_best = best_T
    for k in range(config.stage2_refits):
        if inliers.sum() < 3:
            break
        T_new = umeyama(model_points[inliers], points[inliers], weights[inliers])
        r2 = _residuals(T_new, model_points, points)
        if config.noise_adaptive:
            # Re-estimated at the refit, which no longer carries the 3-point sample's error.
            s_new = residual_scale(np.sqrt(r2), dof=3, cut=config.sigma_cut)
            if np.isfinite(s_new):
                sigma = s_new
                tau2 = max(config.tau2_mm, config.tau2_sigmas * sigma) ** 2
        new_inliers = r2 < tau2
        if k > 0 and new_inliers.sum() < inliers.sum():
            break  # the re-gate shrank the set: keep the previous refit
        T_best, inliers = T_new, new_inliers
    tau = float(np.sqrt(tau2))
    if inliers.sum() < 3:
        return Stage2Result(
            np.full((4, 4), np.nan), inliers, drawn,
            f"alignment found only {int(inliers.sum())} inliers within tau2 (need 3)", tau, sigma,
        )
    return Stage2Result(T_best, inliers, drawn, "", tau, sigma)
