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

from functools import lru_cache

import numpy as np
from scipy.spatial import cKDTree

from dkpmv.geometry.camera import project_points, project_world_points
from dkpmv.geometry.epipolar import fundamental_from_cameras, sampson_distance
from dkpmv.pose.stage1 import projection_errors
from dkpmv.pose.types import MultiViewKeypoints

__all__ = [
    "check_symmetries",
    "symmetric_model_points",
    "project_symmetric_points",
    "model_point_projections",
    "model_point_errors",
    "resolve_view_symmetries",
    "per_view_model_points",
    "transform_model_points",
    "symmetry_permutations",
    "relabel_to_reference",
]


def check_symmetries(symmetries, default_identity: bool = False) -> np.ndarray | None:
    """``symmetries`` as a float64 (M, 4, 4) group of finite rigid transforms, M >= 1.

    The one check of a symmetry argument (solver, matcher, metrics). ``None`` means "no
    symmetry": it stays None, or with ``default_identity`` becomes the identity group
    (1, 4, 4) (for code that always takes the minimum over a group). ValueError on a bad
    array, naming ``symmetries``.
    """
    if symmetries is None:
        return np.eye(4)[None] if default_identity else None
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


def project_symmetric_points(
    points_obj: np.ndarray, symmetries: np.ndarray, T_cam_obj: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Projections of object points under every group element, for B object poses.

    Args:
        points_obj: (N, 3) object-frame points, mm (e.g. the model keypoints).
        symmetries: (M, 4, 4) the group (identity included).
        T_cam_obj: (B, 4, 4) object -> camera poses, mm.
        K: (B, 3, 3) intrinsics of each pose's camera.

    Returns:
        ``(uv, depth)``: (B, M, N, 2) pixels of ``T_cam_obj[b] · S_m · p_n`` (NaN behind
        the camera) and their (B, M, N) depths, mm: the symmetry-equivalent keypoint labels
        of each pose (evaluation and training metrics score against the best of them).
    """
    T = np.asarray(T_cam_obj, dtype=np.float64)
    X = symmetric_model_points(np.asarray(points_obj, dtype=np.float64), symmetries)
    x_cam = np.einsum("bij,mnj->bmni", T[:, :3, :3], X) + T[:, None, None, :3, 3]
    return project_points(np.asarray(K, dtype=np.float64)[:, None], x_cam)


def transform_model_points(model_points: np.ndarray, T_world_obj: np.ndarray) -> np.ndarray:
    """World points (..., N, 3) of model points (..., N, 3) at T_world_obj (4, 4)."""
    return model_points @ T_world_obj[:3, :3].T + T_world_obj[:3, 3]


def model_point_projections(
    obs: MultiViewKeypoints, model_points: np.ndarray, T_world_obj: np.ndarray
) -> np.ndarray:
    """(V, N, 2) projections, px, of the model points at T_world_obj (NaN behind a camera).

    ``model_points`` is (N, 3) (one model point per keypoint for all views) or (V, N, 3)
    (view v's keypoints are the projections of ``model_points[v]``).
    """
    X = transform_model_points(model_points, T_world_obj)
    return project_world_points(X, obs.K, obs.T_cam_world, per_view=model_points.ndim == 3)[0]


def model_point_errors(
    obs: MultiViewKeypoints, model_points: np.ndarray, T_world_obj: np.ndarray
) -> np.ndarray:
    """Reprojection errors (V, N), px, of model points (N, 3) or (V, N, 3) at T_world_obj
    (:func:`model_point_projections`); inf where unusable."""
    return projection_errors(model_point_projections(obs, model_points, T_world_obj),
                             obs.keypoints, obs.usable())


def resolve_view_symmetries(
    obs: MultiViewKeypoints, sym_points: np.ndarray, T_world_obj: np.ndarray, tau_px: float,
    max_per_view: int | None = 64,
) -> tuple[np.ndarray, np.ndarray]:
    """Each view's symmetry element at the pose T_world_obj (4, 4).

    Projects ``T · S_m · p_n`` for every element m into every view (one batched GEMM) and
    scores each (view, element) by the weighted MSAC sum over its keypoints,
    ``sum_n w_vn max(0, 1 - e_vmn² / tau²)``.

    This is a hot path (every pose hypothesis of a symmetric object), so it does not go
    through :func:`~dkpmv.geometry.camera.project_world_points`: the pose is folded into
    the cameras (``K_v [R|t]_v T``, V small matrices) instead of transforming all M*N
    points first, only the keypoints some view scores on are projected, and the pixels are
    never materialised (the errors are taken straight from the homogeneous coordinates),
    as :class:`dkpmv.pose.refine._Problem` does for the refinement's residuals.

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


@lru_cache(maxsize=32)
def _nearest_cached(p_bytes: bytes, g_bytes: bytes, n: int) -> tuple[np.ndarray, np.ndarray]:
    P = np.frombuffer(p_bytes).reshape(n, 3)
    G = np.frombuffer(g_bytes).reshape(-1, 4, 4)
    dist, idx = cKDTree(P).query(symmetric_model_points(P, G).reshape(-1, 3))
    return idx.reshape(len(G), n), dist.reshape(len(G), n)


def symmetry_permutations(
    model_points: np.ndarray, symmetries: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-keypoint maps of the group: ``index[m, n]`` is the keypoint nearest to
    ``S_m · p_n`` and ``dist[m, n]`` (mm) how near; both (M, N), cached per model."""
    P = np.ascontiguousarray(model_points, dtype=np.float64)
    G = np.ascontiguousarray(symmetries, dtype=np.float64)
    return _nearest_cached(P.tobytes(), G.tobytes(), len(P))


def relabel_to_reference(
    obs: MultiViewKeypoints, model_points: np.ndarray, symmetries: np.ndarray, tau_px: float,
    max_dist_mm: float, sampson: str = "distance",
) -> MultiViewKeypoints | None:
    """Observations re-indexed so that every view (approximately) uses the labelling of
    one reference view: a pose-free hypothesis for stage 1 when no two views share an
    element.

    View b's keypoint m is the physical point of reference-view keypoint n when
    ``p_m ≈ E p_n`` with E = S_b⁻¹ S_ref; for each view the element E whose re-indexed
    keypoints best satisfy the epipolar constraint with the reference view (MSAC on the
    Sampson distance, tau_px) is taken, and keypoint n of view b becomes its keypoint
    ``index[E, n]`` (invisible where that keypoint is farther than max_dist_mm from
    E p_n). The reference is the view with most usable keypoints. None when fewer than
    2 views have usable keypoints.

    ``sampson``: "distance" scores each keypoint by ``1 - (d / tau)²`` for Sampson
    distances d < tau (px); "squared" uses the squared Sampson error e = d² (px², the
    form of the paper's Eq. 11) in the same MSAC kernel with threshold tau²:
    ``1 - (e / tau²)²``.
    """
    usable = obs.usable()
    counts = usable.sum(axis=1)
    if (counts >= 3).sum() < 2:
        return None
    ref = int(np.argmax(counts))
    perm, dist = symmetry_permutations(model_points, symmetries)  # (M, N)
    others = np.flatnonzero((counts >= 3) & (np.arange(obs.num_views) != ref))
    F = fundamental_from_cameras(obs.K[ref], obs.T_cam_world[ref], obs.K[others],
                                 obs.T_cam_world[others])  # (B, 3, 3)
    kp_b = obs.keypoints[others][:, perm]  # (B, M, N, 2): view b re-indexed by each E
    ok = usable[others][:, perm] & usable[ref] & (dist <= max_dist_mm)  # (B, M, N)
    x_a = np.broadcast_to(np.where(usable[ref, :, None], obs.keypoints[ref], 0.0), kp_b.shape)
    with np.errstate(all="ignore"):
        d = sampson_distance(F[:, None], x_a, np.where(ok[..., None], kp_b, 0.0))
    if sampson == "squared":
        e, tau = d * d, tau_px * tau_px
    else:
        e, tau = d, tau_px
    s = np.where(ok & (e < tau), 1.0 - (e / tau) ** 2, 0.0).sum(axis=2)  # (B, M)
    best = np.argmax(s, axis=1)
    rows = np.arange(len(others))
    kp = obs.keypoints.copy()
    vis = np.zeros_like(obs.visible)
    vis[ref] = obs.visible[ref]
    kp[others] = kp_b[rows, best]
    vis[others] = ok[rows, best]
    w = None
    if obs.weights is not None:
        w = obs.weights.copy()
        w[others] = obs.weights[others][:, perm][rows, best]
    return MultiViewKeypoints(kp, vis, obs.K, obs.T_cam_world, w)
