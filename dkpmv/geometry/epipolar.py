"""Epipolar geometry of calibrated views: fundamental matrices and Sampson distances.

A view is ``K`` (3, 3) and ``T_cam_world`` (4, 4). For a world point seen at pixels
``x_a`` in view a and ``x_b`` in view b, ``[x_b, 1] F_ba [x_a, 1]^T = 0`` with ``F_ba``
from :func:`fundamental_from_cameras`.
"""

from __future__ import annotations

import numpy as np

from dkpmv.geometry.camera import check_intrinsics
from dkpmv.geometry.transforms import check_transforms

__all__ = ["skew", "fundamental_from_cameras", "sampson_distance", "pairwise_sampson_distance"]


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices (*, 3, 3) of vectors (*, 3): ``skew(a) @ b == cross(a, b)``."""
    v = np.asarray(v, dtype=np.float64)
    if v.shape[-1:] != (3,):
        raise ValueError(f"v: expected shape (*, 3), got {v.shape}")
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1] = -v[..., 2]
    S[..., 0, 2] = v[..., 1]
    S[..., 1, 0] = v[..., 2]
    S[..., 1, 2] = -v[..., 0]
    S[..., 2, 0] = -v[..., 1]
    S[..., 2, 1] = v[..., 0]
    return S


def fundamental_from_cameras(
    K_a: np.ndarray, T_a_world: np.ndarray, K_b: np.ndarray, T_b_world: np.ndarray
) -> np.ndarray:
    """Fundamental matrices F_ba (*, 3, 3) mapping pixels of view a to epipolar lines in b.

    Args:
        K_a, K_b: (*, 3, 3) intrinsics.
        T_a_world, T_b_world: (*, 4, 4) world -> camera extrinsics.

    Returns:
        ``F`` with ``x_b^T F x_a = 0`` for homogeneous pixels of the same world point,
        F = K_b^-T [t]_x R K_a^-1 with (R, t) = T_b_world @ T_a_world^-1.
    """
    K_a = check_intrinsics(K_a, "K_a")
    K_b = check_intrinsics(K_b, "K_b")
    T_a_world = check_transforms(T_a_world, "T_a_world")
    T_b_world = check_transforms(T_b_world, "T_b_world")
    R_a, t_a = T_a_world[..., :3, :3], T_a_world[..., :3, 3]
    R_b, t_b = T_b_world[..., :3, :3], T_b_world[..., :3, 3]
    R = R_b @ np.swapaxes(R_a, -1, -2)  # R_b_a
    t = t_b - np.einsum("...ij,...j->...i", R, t_a)  # t_b_a
    E = skew(t) @ R
    return np.swapaxes(np.linalg.inv(K_b), -1, -2) @ E @ np.linalg.inv(K_a)


def sampson_distance(F: np.ndarray, x_a: np.ndarray, x_b: np.ndarray) -> np.ndarray:
    """First-order geometric (Sampson) distance in pixels of correspondences.

    Args:
        F: (*, 3, 3) fundamental matrices F_ba, broadcast against the points' batch dims.
        x_a, x_b: (*, N, 2) pixels in views a and b.

    Returns:
        (*, N) distances, px: |x_b^T F x_a| / sqrt((F x_a)_1^2 + (F x_a)_2^2
        + (F^T x_b)_1^2 + (F^T x_b)_2^2). NaN where an input is NaN.
    """
    F = np.asarray(F, dtype=np.float64)
    x_a = np.asarray(x_a, dtype=np.float64)
    x_b = np.asarray(x_b, dtype=np.float64)
    if F.shape[-2:] != (3, 3):
        raise ValueError(f"F: expected shape (*, 3, 3), got {F.shape}")
    if x_a.shape[-1:] != (2,) or x_b.shape != x_a.shape:
        raise ValueError(
            f"x_a, x_b: expected equal shapes (*, N, 2), got {x_a.shape} and {x_b.shape}"
        )
    ha = np.concatenate([x_a, np.ones(x_a.shape[:-1] + (1,))], axis=-1)
    hb = np.concatenate([x_b, np.ones(x_b.shape[:-1] + (1,))], axis=-1)
    Fxa = np.einsum("...ij,...nj->...ni", F, ha)  # epipolar lines in b
    Ftxb = np.einsum("...ji,...nj->...ni", F, hb)  # epipolar lines in a
    num = np.abs(np.sum(hb * Fxa, axis=-1))
    den = np.sqrt(Fxa[..., 0] ** 2 + Fxa[..., 1] ** 2 + Ftxb[..., 0] ** 2 + Ftxb[..., 1] ** 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        return num / den


def pairwise_sampson_distance(F: np.ndarray, x_a: np.ndarray, x_b: np.ndarray) -> np.ndarray:
    """Sampson distances (A, B, N), px, between every pair of A keypoint sets in view a and
    B keypoint sets in view b: entry (i, j, n) is :func:`sampson_distance` of x_a[i, n] and
    x_b[j, n].

    The epipolar lines are computed once per point (not once per pair), so the cost is
    A·B·N multiply-adds; this is the all-pairs form the instance matcher needs.

    Args:
        F: (3, 3) fundamental matrix F_ba (x_b^T F x_a = 0).
        x_a: (A, N, 2) and x_b: (B, N, 2) pixels.
    """
    F = np.asarray(F, dtype=np.float64)
    x_a = np.asarray(x_a, dtype=np.float64)
    x_b = np.asarray(x_b, dtype=np.float64)
    if F.shape != (3, 3):
        raise ValueError(f"F: expected shape (3, 3), got {F.shape}")
    if x_a.ndim != 3 or x_a.shape[-1] != 2 or x_b.ndim != 3 or x_b.shape[1:] != x_a.shape[1:]:
        raise ValueError(f"x_a, x_b: expected (A, N, 2) and (B, N, 2), got {x_a.shape} and "
                         f"{x_b.shape}")
    l_b = x_a @ F[:, :2].T + F[:, 2]  # (A, N, 3) epipolar lines in b of the points of a
    l_a = x_b @ F[:2, :] + F[2, :]  # (B, N, 3) epipolar lines in a of the points of b
    num = (l_b[:, None, :, 0] * x_b[None, :, :, 0] + l_b[:, None, :, 1] * x_b[None, :, :, 1]
           + l_b[:, None, :, 2])
    den = (l_b[..., 0] ** 2 + l_b[..., 1] ** 2)[:, None] + (l_a[..., 0] ** 2
                                                            + l_a[..., 1] ** 2)[None]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.abs(num) / np.sqrt(den)

