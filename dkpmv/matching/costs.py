"""The matcher's distances, all (instance, instance, keypoint) at once, and the one-to-one
assignment of candidates to tracks.

* seed pairs: :func:`pair_sampson_distances` (epipolar, under F from the known cameras),
  :func:`mutual_nearest_pairs`;
* joining a track: :func:`reprojection_costs` (the track's current points) or
  :func:`candidate_reprojection_costs` (the track re-triangulated with the candidate);
* :func:`reduce_errors` reduces per-keypoint errors by the configured statistic;
  :func:`epipolar_candidates` prunes, :func:`assign_pairs` assigns.

Pixels are image pixels; points world mm; projection is
:func:`dkpmv.geometry.camera.project_world_points`, DLT :mod:`dkpmv.geometry.triangulation`.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from dkpmv.geometry.camera import project_world_points
from dkpmv.geometry.epipolar import fundamental_from_cameras, pairwise_sampson_distance
from dkpmv.geometry.triangulation import dlt_normal_matrices, solve3x3

__all__ = [
    "reduce_errors",
    "pair_sampson_distances",
    "mutual_nearest_pairs",
    "reprojection_costs",
    "candidate_reprojection_costs",
    "retriangulated_errors",
    "paired_reprojection",
    "assign_pairs",
    "instance_extents",
    "epipolar_candidates",
    "noise_scale",
]


def reduce_errors(
    err: np.ndarray, mask: np.ndarray, statistic: str | float, min_count: int
) -> np.ndarray:
    """Reduce ``err`` over the last axis where ``mask``; inf when too few entries.

    ``statistic``: ``"mean"``, ``"median"`` or a quantile in (0, 1).
    """
    mask = mask & np.isfinite(err)
    count = mask.sum(axis=-1)
    if statistic == "mean":
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.where(mask, err, 0.0).sum(axis=-1) / count
    else:
        # Linear-interpolated quantile of the masked entries (as np.nanquantile, but a plain
        # sort with masked entries pushed to the end is several times faster).
        q = 0.5 if statistic == "median" else float(statistic)
        e = np.sort(np.where(mask, err, np.inf), axis=-1)
        pos = q * np.maximum(count - 1, 0)
        lo = np.floor(pos).astype(np.int64)
        hi = np.minimum(lo + 1, np.maximum(count - 1, 0))
        v_lo = np.take_along_axis(e, lo[..., None], axis=-1)[..., 0]
        v_hi = np.take_along_axis(e, hi[..., None], axis=-1)[..., 0]
        with np.errstate(invalid="ignore"):
            out = v_lo + (v_hi - v_lo) * (pos - lo)
    return np.where(count >= max(min_count, 1), out, np.inf)


def pair_sampson_distances(kp_u: np.ndarray, vis_u: np.ndarray, kp_v: np.ndarray,
                           vis_v: np.ndarray, F_vu: np.ndarray, min_common: int = 1,
                           statistic: str | float = "mean") -> np.ndarray:
    """(A, B) mean (or median) Sampson distance (px) between all instance pairs of two views.

    Args:
        kp_u, kp_v: (A, N, 2) and (B, N, 2) keypoints, pixels.
        vis_u, vis_v: (A, N) and (B, N) visibility.
        F_vu: (3, 3) with x_v^T F_vu x_u = 0.
        min_common: pairs with fewer co-visible keypoints get inf.
    """
    d = pairwise_sampson_distance(F_vu, np.where(vis_u[..., None], kp_u, 0.0),
                                  np.where(vis_v[..., None], kp_v, 0.0))  # (A, B, N)
    return reduce_errors(d, vis_u[:, None] & vis_v[None], statistic, min_common)


def mutual_nearest_pairs(D: np.ndarray, threshold: float) -> np.ndarray:
    """(P, 2) index pairs (i, j) that are each other's nearest in D (A, B) with D < threshold."""
    if D.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    j_of_i = np.argmin(D, axis=1)
    i_of_j = np.argmin(D, axis=0)
    i = np.arange(D.shape[0])
    ok = (i_of_j[j_of_i] == i) & (D[i, j_of_i] < threshold)
    return np.stack([i[ok], j_of_i[ok]], axis=1)


def reprojection_costs(points: np.ndarray, kp_w: np.ndarray, vis_w: np.ndarray,
                       K_w: np.ndarray, T_w: np.ndarray, min_common: int = 1,
                       statistic: str | float = "mean") -> np.ndarray:
    """(T, F) mean (or median) reprojection error (px) of T tracks' points in F instances.

    Args:
        points: (T, N, 3) world points, NaN where unknown.
        kp_w: (F, N, 2) keypoints of the candidate instances in view w; vis_w (F, N).
        K_w: (3, 3); T_w: (4, 4) world -> camera of view w.
    """
    uv, z = project_world_points(points, K_w[None], T_w[None])
    uv, z = uv[:, 0], z[:, 0]  # (T, N, 2), (T, N)
    known = np.all(np.isfinite(uv), axis=-1) & (z > 0)
    err = np.linalg.norm(uv[:, None] - kp_w[None], axis=-1)  # (T, F, N)
    return reduce_errors(err, known[:, None] & vis_w[None], statistic, min_common)


def candidate_reprojection_costs(
    Q_track: np.ndarray,
    n_track: np.ndarray,
    kp_w: np.ndarray,
    vis_w: np.ndarray,
    K_w: np.ndarray,
    T_w: np.ndarray,
    min_common: int = 1,
    statistic: str | float = "mean",
    Q_candidates: np.ndarray | None = None,
) -> np.ndarray:
    """(T, F) reprojection error (px) in view w of each track's points re-triangulated with
    each candidate instance of w added, all (track, candidate, keypoint) at once.

    The points come from the linear least-squares DLT of the members' and the candidate's
    observations (normal equations, closed-form 3x3 solves); the error is measured in the
    candidate's own view. For a short-baseline track the candidate fixes the poorly known
    depth, so the error is its distance from the members' viewing rays; for a
    well-constrained track it is the plain reprojection error of the track's points.

    Args:
        Q_track: (T, N, 4, 4) summed DLT normal matrices of the tracks' members.
        n_track: (T, N) number of member views seeing each keypoint.
        kp_w: (F, N, 2) candidate keypoints in view w; vis_w: (F, N).
        K_w: (3, 3); T_w: (4, 4) world -> camera of view w.
        Q_candidates: optional precomputed (F, N, 4, 4) normal matrices of the candidates.
    """
    if Q_candidates is None:
        Q_candidates = dlt_normal_matrices(K_w, T_w, kp_w, vis_w)
    err, ok = retriangulated_errors(Q_track[:, None], n_track[:, None], kp_w[None],
                                    vis_w[None], Q_candidates[None], K_w, T_w)
    return reduce_errors(err, ok, statistic, min_common)


def retriangulated_errors(Q_track, n_track, kp_w, vis_w, Q_cand, K_w, T_w):
    """Per-keypoint errors (..., N) of :func:`candidate_reprojection_costs` for broadcast
    leading dims: Q_track (..., N, 4, 4), n_track (..., N), kp_w (..., N, 2), vis_w and
    Q_cand likewise. Returns ``(err, ok)``."""
    vis_w = vis_w & np.all(np.isfinite(kp_w), axis=-1)
    # Only the symmetric 3x3 block and the last column are needed (x_h = [X, 1]).
    M = Q_track[..., :3, :3] + Q_cand[..., :3, :3]
    b = -(Q_track[..., :3, 3] + Q_cand[..., :3, 3])
    ok = (n_track >= 1) & vis_w  # two or more views
    X = solve3x3(M, b)
    uv, z = project_world_points(X, K_w[None], T_w[None])
    uv, z = uv[..., 0, :, :], z[..., 0, :]
    err = np.hypot(uv[..., 0] - kp_w[..., 0], uv[..., 1] - kp_w[..., 1])
    return err, ok & (z > 0)


def paired_reprojection(X, kp, vis, K_w, T_w, cfg, msac_px: float | None = None
                         ) -> np.ndarray:
    """(P, M) reduced reprojection error (px) of P tracks' points X (P, N, 3) in view w
    against their candidates' M relabellings kp (P, M, N, 2), vis (P, M, N).

    ``msac_px``: instead of ``cfg``'s statistic, the MSAC cost: the mean over the commonly
    seen keypoints of min(e², msac_px²), square-rooted (uses every keypoint, not the middle
    one, so small systematic shifts count; outliers cost at most ``msac_px``)."""
    uv, z = project_world_points(X, K_w[None], T_w[None])  # (P, 1, N, 2), (P, 1, N)
    known = np.all(np.isfinite(uv), axis=-1) & (z > 0)
    err = np.hypot(uv[..., 0] - kp[..., 0], uv[..., 1] - kp[..., 1])
    if msac_px is None:
        return reduce_errors(err, known & vis, cfg.reduction, cfg.min_common_keypoints)
    ok = known & vis & np.isfinite(err)
    cnt = ok.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.sqrt(np.where(ok, np.minimum(err, msac_px) ** 2, 0.0).sum(axis=-1) / cnt)
    return np.where(cnt >= max(cfg.min_common_keypoints, 1), c, np.inf)


def assign_pairs(cost: np.ndarray, threshold: float, method: str) -> np.ndarray:
    """(P, 2) one-to-one (row, col) pairs with cost < threshold."""
    if cost.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    ok = np.isfinite(cost) & (cost < threshold)
    if method == "hungarian":
        big = np.where(ok, cost, threshold * 10.0 + 1e6)
        r, c = linear_sum_assignment(big)
        keep = ok[r, c]
        return np.stack([r[keep], c[keep]], axis=1)
    pairs = []
    used_r = np.zeros(cost.shape[0], bool)
    used_c = np.zeros(cost.shape[1], bool)
    flat = np.argsort(np.where(ok, cost, np.inf), axis=None, kind="stable")
    for k in flat[: int(ok.sum())]:
        r, c = np.unravel_index(k, cost.shape)
        if not (used_r[r] or used_c[c]):
            used_r[r] = used_c[c] = True
            pairs.append((r, c))
    return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)


def instance_extents(kp: np.ndarray, vis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre (I, 2) and radius (I,) px of each instance's visible keypoints (NaN, 0 when
    none is visible): the object-level cue of :func:`epipolar_candidates`."""
    n = vis.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where(vis[..., None], kp, 0.0).sum(axis=1) / n[:, None]
        r = np.where(vis, np.linalg.norm(kp - c[:, None], axis=-1), 0.0).max(axis=1,
                                                                               initial=0.0)
    return c, r


def epipolar_candidates(tracks, ids, seed_views, w, free_w, centres, radii, K, T_cw,
                         margin_px: float, member_views=None) -> np.ndarray:
    """(T, F) bool: the free instances of view w that may belong to each track ``ids``:
    the epipolar (Sampson) distance between the instance's keypoint centre and the centre
    of the track's member in each of ``seed_views`` (the views (u, v) every track has; or
    ``member_views``, per track a sequence of its member views) is below the two parts'
    image radii plus ``margin_px``.

    Label-free (a relabelling permutes keypoints, not their centre) and loose on purpose
    (occlusion moves a visible centre by up to a radius); it only spares the
    re-triangulated cost of instances that cannot be the object."""
    ok = np.ones((len(ids), free_w.size), dtype=bool)
    if len(ids) == 0:
        return ok
    per_track = member_views if member_views is not None else [seed_views] * len(ids)
    c_w, r_w = centres[w][free_w], radii[w][free_w]
    for s in sorted({int(s) for views in per_track for s in views}):
        rows = np.array([k for k, views in enumerate(per_track) if s in views])
        inst = np.array([tracks[ids[k]].members[s] for k in rows])
        F_ws = fundamental_from_cameras(K[s], T_cw[s], K[w], T_cw[w])
        d = pairwise_sampson_distance(F_ws, centres[s][inst, None], c_w[:, None])[..., 0]
        ok[rows] &= ~(d > radii[s][inst, None] + r_w[None] + margin_px)  # NaN centres pass
    return ok


def noise_scale(D: np.ndarray, cap: float) -> float | None:
    """Robust scale (px) of a seed pair's distances: the median of its mutual-nearest
    distances below ``cap`` (true pairs dominate them); None when there are none."""
    pairs = mutual_nearest_pairs(D, cap)
    if len(pairs) == 0:
        return None
    return float(np.median(D[pairs[:, 0], pairs[:, 1]]))
