"""Noise-scale estimation from residuals, robust to gross outliers (NumPy/SciPy only).

The solver's inlier gates and robust-loss scale are multiples of the observation noise
scale. Instead of fixed pixel values (tuned for ~1 px keypoints), the scale is estimated
from the data: the residual norms of the (point, view) observations at the current pose
are modelled as a chi distribution with ``dof`` degrees of freedom (2: pixel residuals,
Rayleigh; 3: 3D alignment residuals, Maxwell) and scale sigma (per coordinate), mixed
with a broad outlier population. The estimate is a truncated second moment iterated to
its fixed point (an M-estimator of scale with hard rejection at ``cut`` sigma, corrected
for the truncation), started low, from the lower quartile: the iteration then climbs to
the smallest consistent scale (the inliers') and does not lock onto a broad mixture of
inliers and outliers when the pose is poor. Residuals farther than ``cut`` sigma do not
influence it, so more than half of the residuals may be outliers.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.special import gammainc, gammaincinv

__all__ = ["chi_quantile", "chi_median", "truncated_second_moment", "residual_scale",
           "view_residual_scales"]


@lru_cache(maxsize=64)
def chi_quantile(dof: int, q: float) -> float:
    """Quantile q of the chi distribution with ``dof`` degrees of freedom (unit scale)."""
    return float(np.sqrt(2.0 * gammaincinv(dof / 2.0, q)))


def chi_median(dof: int) -> float:
    """Median of the chi distribution with ``dof`` degrees of freedom (unit scale)."""
    return chi_quantile(dof, 0.5)


@lru_cache(maxsize=64)
def truncated_second_moment(dof: int, cut: float) -> float:
    """E[r² | r < cut] / dof for r ~ chi(dof) (unit scale): the truncation correction."""
    x = cut * cut / 2.0
    return float(gammainc(dof / 2.0 + 1.0, x) / gammainc(dof / 2.0, x))


def residual_scale(
    residuals: np.ndarray,
    dof: int = 2,
    cut: float = 3.0,
    weights: np.ndarray | None = None,
    min_count: int = 6,
    max_iter: int = 30,
    start_quantile: float = 0.25,
) -> float:
    """Robust per-coordinate scale sigma of residual norms (any shape, NaN/inf ignored).

    Args:
        residuals: residual norms, e.g. (V, N) reprojection errors in px or (M,) 3D
            alignment residuals in mm; non-finite entries (unusable observations) are
            ignored.
        dof: dimension of each residual vector (2 for pixels, 3 for 3D points).
        cut: rejection radius in units of sigma (3: keeps 98.9 % of Rayleigh inliers).
        weights: optional non-negative weights of the residuals (same shape).
        min_count: fewer finite residuals (or fewer inside the cut) give NaN.
        max_iter: fixed-point iterations (it stops earlier when sigma changes < 0.1 %).
        start_quantile: the start is this quantile of the residuals over the chi
            distribution's (all residuals assumed inliers).

    Returns:
        sigma in the residuals' unit (px or mm), NaN when it cannot be estimated.
    """
    e = np.asarray(residuals, dtype=np.float64).reshape(-1)
    w = None if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    ok = np.isfinite(e)
    if w is not None:
        ok &= np.isfinite(w) & (w > 0)
        w = w[ok]
    e = e[ok]
    n = len(e)
    if n < min_count:
        return float("nan")
    # Sorted once: every truncated moment is then a prefix sum (one searchsorted each).
    if w is None:
        e = np.sort(e)
        cw = np.arange(1.0, n + 1.0)
        cw2 = np.cumsum(e * e)
    else:
        order = np.argsort(e)
        e, w = e[order], w[order]
        cw = np.cumsum(w)
        cw2 = np.cumsum(w * e * e)
    k = min(int(start_quantile * n), n - 1)
    sigma = float(e[k]) / chi_quantile(dof, start_quantile)
    if not sigma > 0:
        sigma = float(np.sqrt(cw2[-1] / cw[-1] / dof))
        if not sigma > 0:
            return 0.0
    kappa = truncated_second_moment(dof, cut) * dof
    # Each step's new scale depends on the old one only through the count m of residuals
    # below cut sigma: scale[m - 1] is the new scale for count m, and after the first step
    # (from the quantile start) the next count is count_after[m - 1]. Both tables are
    # vectorised once, so the iteration itself is integer look-ups.
    scale = np.sqrt(cw2 / cw / kappa)
    count_after = np.searchsorted(e, cut * scale, side="left")
    m = int(np.searchsorted(e, cut * sigma, side="left"))  # residuals < cut sigma
    for _ in range(max_iter):
        if m < min_count:
            return float("nan")
        new = float(scale[m - 1])
        done = abs(new - sigma) <= 1e-3 * sigma
        sigma = new
        if done or not sigma > 0:
            break
        m = int(count_after[m - 1])
    return sigma


def view_residual_scales(
    residuals: np.ndarray,
    sigma: float,
    dof: int = 2,
    cut: float = 3.0,
    prior_count: float = 16.0,
    min_count: int = 6,
) -> np.ndarray:
    """Per-view noise scales sigma_v (V,) of (V, N) residual norms, shrunk to ``sigma``.

    Each row's scale is :func:`residual_scale` of that view's finite residuals, pooled
    with the common scale as ``prior_count`` pseudo-observations:
    ``sigma_v² = (n_v s_v² + n0 sigma²) / (n_v + n0)``, n_v the view's finite residual
    count, so a view with few observations stays near the common scale. A view with fewer
    than ``min_count`` finite residuals gets ``sigma``; one that has them but none a
    consistent scale could be estimated from keeps its spread (root mean square).

    Stage 3 feeds it the residuals left after each view's best 2D similarity
    (:func:`dkpmv.pose.refine.view_noise_weights`), so sigma_v measures how sharply the
    view's keypoints are predicted, not how far the view is misregistered as a whole.

    Args:
        residuals: (V, N) residual norms (px); non-finite entries are ignored.
        sigma: the common scale (px per coordinate), finite and > 0.
        dof, cut: as in :func:`residual_scale`.
        prior_count: n0, the weight of the common scale (>= 0).
        min_count: fewer finite residuals in a view give that view ``sigma``.

    Returns:
        (V,) float64 scales, px per coordinate.
    """
    e = np.asarray(residuals, dtype=np.float64)
    if e.ndim != 2:
        raise ValueError(f"residuals: expected shape (V, N), got {e.shape}")
    if not (np.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma: expected a finite common scale > 0, got {sigma}")
    if prior_count < 0:
        raise ValueError(f"prior_count: expected >= 0, got {prior_count}")
    # One residual_scale per view: V is small (4-8), and each row stops at its own fixed
    # point (a batched iteration runs every row until the slowest has converged).
    n = np.isfinite(e).sum(axis=1)
    s = np.array([residual_scale(row, dof, cut, min_count=min_count) for row in e])
    e0 = np.where(np.isfinite(e), e, 0.0)
    rms = np.sqrt((e0 * e0).sum(axis=1) / np.maximum(n, 1) / dof)
    s = np.where(np.isfinite(s) & (s > 0), s, rms)  # no consistent scale: the view's spread
    pooled = np.sqrt((n * s * s + prior_count * sigma * sigma) / np.maximum(n + prior_count, 1e-12))
    return np.where(n >= min_count, pooled, float(sigma))
