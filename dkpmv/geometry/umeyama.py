"""Weighted rigid alignment (Umeyama / Kabsch without scale), batched.

Solves ``min_{R, t} sum_i w_i || R src_i + t - dst_i ||^2`` in closed form for every
sample of a leading batch at once, e.g. thousands of 3-point RANSAC samples.
"""

from __future__ import annotations

import numpy as np

__all__ = ["umeyama"]


def umeyama(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Rigid transforms T_dst_src (..., 4, 4) aligning src to dst.

    Args:
        src: (..., M, 3) source points (e.g. model keypoints, object frame, mm).
        dst: (..., M, 3) target points (e.g. reconstructed keypoints, world frame, mm).
        weights: (..., M) non-negative weights (default: all ones). Points with zero
            weight are ignored; at least three non-collinear weighted points are needed
            for a unique answer (otherwise the result is one of the minimisers).

    Returns:
        (..., 4, 4) proper rigid transforms (det R = +1) with ``dst ≈ R src + t``.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.ndim < 2 or src.shape[-1] != 3:
        raise ValueError(f"src: expected shape (..., M, 3), got {src.shape}")
    if dst.shape != src.shape:
        raise ValueError(f"dst: expected shape {src.shape} (as src), got {dst.shape}")
    if weights is None:
        w = np.ones(src.shape[:-1])
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != src.shape[:-1]:
            raise ValueError(f"weights: expected shape {src.shape[:-1]}, got {w.shape}")
    wsum = np.maximum(np.sum(w, axis=-1, keepdims=True), 1e-300)  # (..., 1)
    mu_s = np.sum(w[..., None] * src, axis=-2) / wsum
    mu_d = np.sum(w[..., None] * dst, axis=-2) / wsum
    dst_c = w[..., None] * (dst - mu_d[..., None, :])
    cov = np.swapaxes(dst_c, -1, -2) @ (src - mu_s[..., None, :])  # (..., 3, 3)
    U, _, Vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    d = np.where(d == 0, 1.0, d)
    U[..., :, 2] *= d[..., None]
    R = U @ Vt
    t = mu_d - np.einsum("...ij,...j->...i", R, mu_s)
    T = np.zeros(src.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T
