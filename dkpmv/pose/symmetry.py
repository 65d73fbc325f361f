"""Per-view symmetry resolution for SAT-canonical keypoints of symmetric objects.

A keypoint network trained with symmetry-aware labels (SAT, DESIGN.md §1 step 5) predicts,
in view v, the projections of ``T_world_obj · S_v · p_n``, where the group element S_v is
chosen per crop in the *camera* frame and so may differ between views. Given a pose T, the
element of each view is resolved by scoring every (view, S) pair on its reprojection
errors in one batched array operation; the solver then refines with per-view model points
``P_v = S_v · p`` (V, N, 3).

Only the group array is needed ((M, 4, 4) object-frame transforms, identity included, e.g.
from ``ObjectModel.symmetry_transforms()``); this module imports nothing from
``dkpmv.objects``.
"""

from __future__ import annotations

import numpy as np

from dkpmv.pose.stage1 import reprojection_errors
from dkpmv.pose.types import MultiViewKeypoints

__all__ = [
    "check_symmetries",
    "symmetric_model_points",
    "model_point_errors",
    "resolve_view_symmetries",
    "per_view_model_points",
    "transform_model_points",
]


def check_symmetries(symmetries) -> np.ndarray | None:
    """``symmetries`` as float64 (M, 4, 4) (None stays None); ValueError on a bad array."""
    if symmetries is None:
        return None
    G = np.asarray(symmetries)
    if G.dtype.kind not in "fiu":
        raise ValueError(f"symmetries: expected a real numeric array, got dtype {G.dtype}")
    G = G.astype(np.float64, copy=False)
    if G.ndim != 3 or G.shape[1:] != (4, 4) or len(G) < 1:
        raise ValueError(f"symmetries: expected shape (M, 4, 4) with M >= 1, got {G.shape}")
    if not np.all(np.isfinite(G)):
        raise ValueError("symmetries: expected finite values")
    R = G[:, :3, :3]
    if not np.allclose(R @ np.swapaxes(R, 1, 2), np.eye(3), atol=1e-6):
        raise ValueError("symmetries: expected rigid transforms (orthonormal rotations)")
    return G


def symmetric_model_points(model_points: np.ndarray, symmetries: np.ndarray) -> np.ndarray:
    """(M, N, 3) model points ``S_m · p_n`` of (N, 3) model points under (M, 4, 4) S."""
    return model_points @ np.swapaxes(symmetries[:, :3, :3], 1, 2) + symmetries[:, None, :3, 3]


def transform_model_points(model_points: np.ndarray, T_world_obj: np.ndarray) -> np.ndarray:
    """World points (..., N, 3) of model points (..., N, 3) at T_world_obj (4, 4)."""
    return model_points @ T_world_obj[:3, :3].T + T_world_obj[:3, 3]


def model_point_errors(
    obs: MultiViewKeypoints, model_points: np.ndarray, T_world_obj: np.ndarray
) -> np.ndarray:
    """Reprojection errors (V, N), px, of model points at T_world_obj; inf where unusable.

    ``model_points`` is (N, 3) (one model point per keypoint for all views) or (V, N, 3)
    (view v's keypoints are the projections of ``model_points[v]``).
    """
    X = transform_model_points(model_points, T_world_obj)
    if model_points.ndim == 2:
        return reprojection_errors(obs.K, obs.T_cam_world, X, obs.keypoints, obs.usable())
    Pm = obs.K @ obs.T_cam_world[:, :3, :]  # (V, 3, 4)
    h = X @ np.swapaxes(Pm[:, :, :3], 1, 2) + Pm[:, None, :, 3]  # (V, N, 3)
    z = h[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        d = h[..., :2] / z[..., None] - obs.keypoints
        e = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)
    e[~(obs.usable() & (z > 0) & np.isfinite(e))] = np.inf
    return e


def resolve_view_symmetries(
    obs: MultiViewKeypoints, sym_points: np.ndarray, T_world_obj: np.ndarray, tau_px: float,
    max_per_view: int | None = 64,
) -> tuple[np.ndarray, np.ndarray]:
    """Each view's symmetry element at the pose T_world_obj (4, 4).

    Projects ``T · S_m · p_n`` for every element m into every view (one batched GEMM) and
    scores each (view, element) by the weighted MSAC sum over its keypoints,
    ``sum_n w_vn max(0, 1 - e_vmn² / tau²)``.

    Args:
        obs: the observations (weights respected).
        sym_points: (M, N, 3) model points under each element (:func:`symmetric_model_points`).
        T_world_obj: the pose the elements are relative to.
        tau_px: the score's inlier threshold, px.
        max_per_view: score each view on at most this many of its usable keypoints (the
            lowest-indexed ones, spread over the part for FPS-ordered keypoints; None: all).
            A wrong element moves almost every keypoint by many pixels, so a few dozen
            decide as well as all N, at a fraction of the cost.

    Returns:
        ``(index, score)``: (V,) int, the best element per view (the first on ties, so the
        identity when listed first), -1 for a view no element explains (score 0);
        (V, M) the scores.
    """
    M = sym_points.shape[0]
    V = obs.num_views
    vi, ni = np.nonzero(obs.usable())  # (L,) the usable observations, sorted by view
    starts = np.searchsorted(vi, np.arange(V))
    if max_per_view is not None and len(vi):
        keep = np.arange(len(vi)) - starts[vi] < max_per_view
        vi, ni = vi[keep], ni[keep]
        starts = np.searchsorted(vi, np.arange(V))
    score = np.zeros((V, M))
    if len(vi):
        sel = np.unique(ni)  # only the keypoints some view scores on
        pos = np.searchsorted(sel, ni)
        # Cameras composed with the pose: one GEMM maps all M*N points into all V views.
        A = obs.K @ (obs.T_cam_world @ T_world_obj)[:, :3, :]  # (V, 3, 4)
        Q = sym_points[:, sel].reshape(-1, 3)
        h = Q @ A[:, :, :3].reshape(3 * V, 3).T + A[:, :, 3].reshape(-1)
        h = h.reshape(M, len(sel), V, 3)[:, pos, vi]  # (M, L, 3)
        z = h[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            iz = 1.0 / z
            du = h[..., 0] * iz - obs.keypoints[vi, ni, 0]
            dv = h[..., 1] * iz - obs.keypoints[vi, ni, 1]
            s = np.maximum(1.0 - (du * du + dv * dv) / tau_px**2, 0.0)
        s[~(z > 0) | ~np.isfinite(s)] = 0.0
        if obs.weights is not None:
            s *= obs.weights[vi, ni]
        has = np.bincount(vi, minlength=V) > 0
        score[has] = np.add.reduceat(s, starts[has], axis=1).T
    index = np.argmax(score, axis=1)
    index[score[np.arange(V), index] <= 0] = -1
    return index, score


def per_view_model_points(
    model_points: np.ndarray, sym_points: np.ndarray, index: np.ndarray
) -> np.ndarray:
    """(V, N, 3) model points of each view's element ``sym_points[index[v]]`` (M, N, 3);
    the plain ``model_points`` (N, 3) where index is -1."""
    out = sym_points[np.maximum(index, 0)]
    out[index < 0] = model_points
    return out
