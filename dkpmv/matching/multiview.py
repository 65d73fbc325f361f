"""Multi-view instance matching (DESIGN.md §1 step 3): detections of one object type in V
calibrated views -> tracks of (view, instance) that see the same physical object.

Algorithm (:func:`match_instances`):
1. View pairs (among views with detections) are visited in increasing camera baseline.
   The first pair is the closest-baseline pair of the design; later pairs only seed tracks
   for instances still unmatched (objects missed in the first pair's views, or seen in
   only some views), when ``MatchingConfig.seed_all_pairs`` is on.
2. For a pair (u, v) the distance between instance i in u and j in v is the median (the
   paper says mean: ``statistic="mean"``; the median survives outlier keypoints) Sampson
   distance, under F_vu from the known cameras, over the keypoints visible
   in both; all (i, j) at once as one array op. Mutual nearest pairs below
   ``sampson_threshold_px`` (with at least ``min_common_keypoints``) seed tracks.
3. Each seed's co-visible keypoints are triangulated (DLT in normalised camera coordinates).
   The remaining views are visited in order of their distance to the pair; in each, every
   track gets at most one still-unmatched instance, the one whose visible keypoints best fit
   the track's 3D points by mean reprojection error (Hungarian or greedy unique assignment,
   ``reprojection_threshold_px``). After each view the tracks' points are re-triangulated
   from all their members, so later views are scored against a wider-baseline cloud.
4. Detections that fit nothing (false detections, objects seen in one view only) stay
   unmatched; they never join a track because every admission is thresholded.

Symmetric objects (SAT labels, DESIGN.md §7): a SAT network labels each view with its own
symmetry element, so keypoint n of view u and keypoint n of view v are different physical
points whenever the elements differ. With ``relabelings`` (the group's keypoint
permutations, :func:`keypoint_relabelings`) every distance above is the minimum over the
group of the distance after relabelling the second instance's keypoints, all elements in
the same array op as the instances; each member records the relabelling that maps it onto
its track's labelling, so the track's triangulation combines physical points.

Gates: the fixed pixel thresholds suit ~1 px keypoints; ``adaptive_thresholds`` widens
them with the noise scale measured on the first seed pair (see :class:`MatchingConfig`).

Inputs are per view: keypoints (I_v, N, 2) image pixels and visibility (I_v, N) bool of the
same N model keypoints (from the keypoint network), K (V, 3, 3) and T_cam_world (V, 4, 4).
Only NumPy/SciPy are used; the fundamental matrix and Sampson distance come from
:mod:`dkpmv.geometry.epipolar`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from dkpmv.geometry.camera import camera_centers, check_intrinsics, project_world_points
from dkpmv.geometry.epipolar import fundamental_from_cameras, pairwise_sampson_distance
from dkpmv.geometry.transforms import check_transforms

__all__ = [
    "MatchingConfig",
    "Track",
    "MatchResult",
    "MultiViewMatcher",
    "match_instances",
    "keypoint_relabelings",
    "pair_sampson_distances",
    "reprojection_costs",
    "candidate_reprojection_costs",
    "triangulate_tracks",
    "mutual_nearest_pairs",
    "MatchingScores",
    "matching_precision_recall",
]


@dataclass(frozen=True)
class MatchingConfig:
    """Parameters of :func:`match_instances` (configs/matching/default.yaml).

    Fields:
        sampson_threshold_px: largest Sampson distance (px, per ``statistic``) of a seed pair.
        reprojection_threshold_px: largest reprojection error (px, per ``statistic``) for
            an instance of another view to join a track.
        min_common_keypoints: keypoints that must be visible in both instances (pair) or
            triangulated and visible (other views) for a distance to be defined.
        statistic: how a distance reduces its keypoints' errors: ``"mean"`` (the paper's
            wording; breaks down with ~10% outlier keypoints), ``"median"`` (default), or
            ``"quantile"`` (the ``quantile``-th: survives ~30% outlier keypoints per view,
            since a keypoint is clean in a distance only if it is clean in every view
            involved, but lets more false detections through than the median).
        quantile: the quantile used by ``statistic="quantile"``, in (0, 1).
        assignment: ``"hungarian"`` (optimal one-to-one) or ``"greedy"`` (cheapest first) in
            the non-seed views.
        seed_all_pairs: also seed tracks from further view pairs, by baseline, for instances
            still unmatched; off = only the closest pair seeds tracks.
        retriangulate: with ``candidate_triangulation`` off, re-triangulate each track from
            all its members after every view (the candidate mode always uses all members).
        candidate_triangulation: score a candidate instance of view w by the reprojection
            error in w of the track's points triangulated from its members AND the candidate
            (:func:`candidate_reprojection_costs`); off = the plain reprojection error of the
            track's current points (:func:`reprojection_costs`). On is robust to the large
            depth uncertainty of a short-baseline seed pair; with many members both agree.
        worst_view: (candidate scoring) a keypoint's error is the worst over the candidate's
            view and the track's member views after re-triangulation with the candidate, not
            the candidate's view alone; rejects more wrong candidates with clean keypoints,
            but is hurt by outlier keypoints (an outlier in any member view counts), so off.
        max_keypoints: distances use an evenly spread fixed subset of at most this many
            keypoints (None = all); the tracks' ``points_3d`` always use all keypoints.
        min_baseline_mm: view pairs closer than this are skipped (degenerate epipolar
            geometry).
        adaptive_thresholds: scale both thresholds with the observed keypoint noise: the
            robust scale s of the first seed pair's distances (median of its mutual-nearest
            distances below ``max_threshold_scale`` x ``sampson_threshold_px``) gives the
            factor clip(``adaptive_factor`` s / ``sampson_threshold_px``,
            ``min_threshold_scale``, ``max_threshold_scale``). Accurate keypoints tighten
            the gates (a neighbouring part under some symmetry relabelling no longer fits
            within the fixed pixels); a weaker network widens them (losing precision
            gradually) instead of losing recall at a fixed pixel value. Off = the fixed
            values.
        adaptive_factor: gate in multiples of the noise scale.
        max_threshold_scale, min_threshold_scale: the most the gates may widen / tighten.
        candidate_elements: (symmetric objects, candidate scoring) how many of a
            candidate's symmetry relabellings get the re-triangulated cost: those whose
            keypoints best fit the track's current points by plain reprojection (the
            others, up to 26 for the Gear, are not scored).
        repair: after construction, eject members that disagree with the rest of their
            track and offer every unmatched detection to the tracks that
            lack its view, so wrong seeds and fragments are fixed (``_repair_tracks``).
        relabel_rounds: (symmetric objects, with ``repair``) rounds of re-choosing each
            member's relabelling against its track's other members (2D reprojection).
    """

    sampson_threshold_px: float = 6.0
    reprojection_threshold_px: float = 10.0
    min_common_keypoints: int = 6
    statistic: str = "median"
    quantile: float = 0.25
    assignment: str = "hungarian"
    seed_all_pairs: bool = True
    retriangulate: bool = True
    candidate_triangulation: bool = True
    max_keypoints: int | None = 64
    worst_view: bool = False
    min_baseline_mm: float = 1.0
    adaptive_thresholds: bool = True
    adaptive_factor: float = 3.0
    max_threshold_scale: float = 4.0
    min_threshold_scale: float = 1.0
    candidate_elements: int = 4
    repair: bool = True
    relabel_rounds: int = 2

    def __post_init__(self) -> None:
        if self.candidate_elements < 1:
            raise ValueError("MatchingConfig.candidate_elements: expected >= 1, got "
                             f"{self.candidate_elements}")
        if (self.adaptive_factor <= 0 or self.max_threshold_scale < 1.0
                or not 0.0 < self.min_threshold_scale <= 1.0):
            raise ValueError("MatchingConfig: expected adaptive_factor > 0, "
                             "max_threshold_scale >= 1 and 0 < min_threshold_scale <= 1, got "
                             f"{self.adaptive_factor}, {self.max_threshold_scale}, "
                             f"{self.min_threshold_scale}")
        if self.sampson_threshold_px <= 0 or self.reprojection_threshold_px <= 0:
            raise ValueError("MatchingConfig: thresholds must be > 0 px")
        if self.min_common_keypoints < 1:
            raise ValueError("MatchingConfig.min_common_keypoints: expected >= 1")
        if self.statistic not in ("mean", "median", "quantile"):
            raise ValueError(
                "MatchingConfig.statistic: expected 'mean', 'median' or 'quantile', "
                f"got {self.statistic!r}"
            )
        if not 0.0 < self.quantile < 1.0:
            raise ValueError(f"MatchingConfig.quantile: expected in (0, 1), got {self.quantile}")
        if self.assignment not in ("hungarian", "greedy"):
            raise ValueError(
                "MatchingConfig.assignment: expected 'hungarian' or 'greedy', "
                f"got {self.assignment!r}"
            )

    @property
    def reduction(self) -> str | float:
        """``statistic`` as the distance functions take it ("mean", "median" or a quantile)."""
        return self.quantile if self.statistic == "quantile" else self.statistic


@dataclass
class Track:
    """One physical object: which instance it is in each view that sees it.

    Fields:
        members: view index -> instance index in that view (at least two views).
        seed_views: the view pair (u, v) that seeded the track.
        costs_px: view index -> cost with which the member joined (mean Sampson distance
            for the seed views, mean reprojection error for the others), px.
        points_3d: (N, 3) keypoints triangulated from all members, world frame, mm; NaN
            where fewer than two members see a keypoint.
        relabeling: view index -> row m of the matcher's ``relabelings`` that maps the
            member's keypoints onto the first seed view's labelling (keypoint n of the
            member is its keypoint ``relabelings[m, n]``); all 0 without symmetries.
    """

    members: dict[int, int]
    seed_views: tuple[int, int]
    costs_px: dict[int, float] = field(default_factory=dict)
    points_3d: np.ndarray | None = None
    relabeling: dict[int, int] = field(default_factory=dict)

    @property
    def views(self) -> list[int]:
        return sorted(self.members)

    def __len__(self) -> int:
        return len(self.members)


@dataclass
class MatchResult:
    """Tracks plus the per-view assignment.

    Fields:
        tracks: list of :class:`Track`.
        assignment: per view, (I_v,) int track index of every instance, -1 = unmatched.
        timings_ms: wall time of the matching, ms (``{"total": ...}``).
        thresholds_px: the (seed, join) gates used, px (the fixed ones, or widened by the
            noise scale with ``adaptive_thresholds``).
        noise_px: the robust noise scale of the first seed pair, px (None when not
            estimated).
    """

    tracks: list[Track]
    assignment: list[np.ndarray]
    timings_ms: dict[str, float] = field(default_factory=dict)
    thresholds_px: tuple[float, float] | None = None
    noise_px: float | None = None

    @property
    def unmatched(self) -> list[tuple[int, int]]:
        """(view, instance) pairs that belong to no track."""
        return [(v, int(i)) for v, a in enumerate(self.assignment) for i in np.flatnonzero(a < 0)]


def _reduce(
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


def pair_sampson_distances(
    kp_u: np.ndarray,
    vis_u: np.ndarray,
    kp_v: np.ndarray,
    vis_v: np.ndarray,
    F_vu: np.ndarray,
    min_common: int = 1,
    statistic: str | float = "mean",
) -> np.ndarray:
    """(A, B) mean (or median) Sampson distance (px) between all instance pairs of two views.

    Args:
        kp_u, kp_v: (A, N, 2) and (B, N, 2) keypoints, pixels.
        vis_u, vis_v: (A, N) and (B, N) visibility.
        F_vu: (3, 3) with x_v^T F_vu x_u = 0.
        min_common: pairs with fewer co-visible keypoints get inf.
    """
    d = pairwise_sampson_distance(F_vu, np.where(vis_u[..., None], kp_u, 0.0),
                                  np.where(vis_v[..., None], kp_v, 0.0))  # (A, B, N)
    return _reduce(d, vis_u[:, None] & vis_v[None], statistic, min_common)


def mutual_nearest_pairs(D: np.ndarray, threshold: float) -> np.ndarray:
    """(P, 2) index pairs (i, j) that are each other's nearest in D (A, B) with D < threshold."""
    if D.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    j_of_i = np.argmin(D, axis=1)
    i_of_j = np.argmin(D, axis=0)
    i = np.arange(D.shape[0])
    ok = (i_of_j[j_of_i] == i) & (D[i, j_of_i] < threshold)
    return np.stack([i[ok], j_of_i[ok]], axis=1)


def triangulate_tracks(
    kp: np.ndarray, vis: np.ndarray, K: np.ndarray, T_cam_world: np.ndarray
) -> np.ndarray:
    """Linear (DLT) triangulation of T tracks' keypoints from their member views at once.

    Least squares on the stacked DLT rows (normal equations, closed-form 3x3 solves), exact
    for noise-free observations.

    Args:
        kp: (T, W, N, 2) pixels of each track's instance in each of W views.
        vis: (T, W, N) bool, False where the view is not a member or the keypoint is unseen.
        K: (W, 3, 3); T_cam_world: (W, 4, 4).

    Returns:
        (T, N, 3) world points, mm; NaN where fewer than two views see a keypoint or the
        point falls behind a camera that sees it.
    """
    vis = vis & np.all(np.isfinite(kp), axis=-1)
    # Sum of the per-view DLT normal matrices, then the inhomogeneous solve (X_h = [X, 1]);
    # rows in normalised camera coordinates keep it well conditioned.
    Q = sum(_normal_matrices(kp[:, w], vis[:, w], K[w], T_cam_world[w]) for w in range(kp.shape[1]))
    X = _solve3(Q[..., :3, :3], -Q[..., :3, 3])
    n_views = vis.sum(axis=1)  # (T, N)
    with np.errstate(invalid="ignore"):
        z = np.einsum("wj,tnj->tnw", T_cam_world[:, 2, :3], X) + T_cam_world[:, 2, 3]
    behind = np.any((z <= 0) & np.moveaxis(vis, 1, 2), axis=-1)
    bad = (n_views < 2) | behind | ~np.all(np.isfinite(X), axis=-1)
    X[bad] = np.nan
    return X


def reprojection_costs(
    points: np.ndarray,
    kp_w: np.ndarray,
    vis_w: np.ndarray,
    K_w: np.ndarray,
    T_w: np.ndarray,
    min_common: int = 1,
    statistic: str | float = "mean",
) -> np.ndarray:
    """(T, F) mean (or median) reprojection error (px) of T tracks' points in F instances.

    Args:
        points: (T, N, 3) world points, NaN where unknown.
        kp_w: (F, N, 2) keypoints of the candidate instances in view w; vis_w (F, N).
        K_w: (3, 3); T_w: (4, 4) world -> camera of view w.
    """
    Tn, N, _ = points.shape
    uv, z = project_world_points(points.reshape(-1, 3), K_w[None], T_w[None])
    uv = uv.reshape(Tn, N, 2)
    known = np.all(np.isfinite(uv), axis=-1) & (z.reshape(Tn, N) > 0)
    err = np.linalg.norm(uv[:, None] - kp_w[None], axis=-1)  # (T, F, N)
    return _reduce(err, known[:, None] & vis_w[None], statistic, min_common)


def _normal_matrices(
    kp: np.ndarray, vis: np.ndarray, K: np.ndarray, T_cw: np.ndarray
) -> np.ndarray:
    """DLT normal matrices A^T A (..., N, 4, 4) of keypoints (..., N, 2) seen in one view.

    Rows are built in normalised camera coordinates (K^-1 [u, v, 1]); unseen keypoints
    (``vis`` False or non-finite) contribute zero.
    """
    vis = vis & np.all(np.isfinite(kp), axis=-1)
    kp = np.where(vis[..., None], kp, 0.0)
    Kinv = np.linalg.inv(K)
    x = kp[..., 0] * Kinv[0, 0] + kp[..., 1] * Kinv[0, 1] + Kinv[0, 2]
    y = kp[..., 1] * Kinv[1, 1] + Kinv[1, 2]
    P = T_cw[:3, :]
    a1 = x[..., None] * P[2] - P[0]
    a2 = y[..., None] * P[2] - P[1]
    Q = a1[..., :, None] * a1[..., None, :] + a2[..., :, None] * a2[..., None, :]
    return Q * vis[..., None, None]


def _track_normals(member_rows, normals, viss, N) -> tuple[np.ndarray, np.ndarray]:
    """Summed normal matrices (T, N, 4, 4) and view counts (T, N) of tracks' members
    ({view: row} each); ``normals(w, rows)`` gives view w's rows' matrices."""
    Q = np.zeros((len(member_rows), N, 4, 4))
    n = np.zeros((len(member_rows), N), dtype=np.int64)
    for w in sorted({w for r in member_rows for w in r}):
        a = np.array([k for k, r in enumerate(member_rows) if w in r])
        rows = np.array([member_rows[k][w] for k in a])
        Q[a] += normals(w, rows)
        n[a] += viss[w][rows]
    return Q, n


def _solve3(M: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve batched 3x3 systems M x = b, (..., 3, 3) and (..., 3), by the adjugate.

    Much faster than LAPACK for many tiny systems; singular systems give non-finite x.
    """
    m = [[M[..., i, j] for j in range(3)] for i in range(3)]
    # Columns of adj(M): r1 x r2, r2 x r0, r0 x r1 (r_i the rows of M).
    c0 = (
        m[1][1] * m[2][2] - m[1][2] * m[2][1],
        m[1][2] * m[2][0] - m[1][0] * m[2][2],
        m[1][0] * m[2][1] - m[1][1] * m[2][0],
    )
    c1 = (
        m[2][1] * m[0][2] - m[2][2] * m[0][1],
        m[2][2] * m[0][0] - m[2][0] * m[0][2],
        m[2][0] * m[0][1] - m[2][1] * m[0][0],
    )
    c2 = (
        m[0][1] * m[1][2] - m[0][2] * m[1][1],
        m[0][2] * m[1][0] - m[0][0] * m[1][2],
        m[0][0] * m[1][1] - m[0][1] * m[1][0],
    )
    det = m[0][0] * c0[0] + m[0][1] * c0[1] + m[0][2] * c0[2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    adj_b = np.stack([c0[k] * b0 + c1[k] * b1 + c2[k] * b2 for k in range(3)], axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        return adj_b / det[..., None]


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
    members: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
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
        members: optional ``(kp (T, W, N, 2), vis (T, W, N), K (W, 3, 3), T_cw (W, 4, 4))`` of
            the tracks' members in W views; then each keypoint's error is the worst over the
            candidate's view and the member views that see it, so a candidate that drags the
            re-triangulated points away from the members is rejected too.
    """
    if Q_candidates is None:
        Q_candidates = _normal_matrices(kp_w, vis_w, K_w, T_w)
    aligned = None
    if members is not None:  # member arrays aligned with the (T, F) leading dims
        kp_m, vis_m, K_m, T_m = members
        aligned = (kp_m[:, None], vis_m[:, None], K_m, T_m)
    err, ok = _retriangulated_errors(Q_track[:, None], n_track[:, None], kp_w[None],
                                     vis_w[None], Q_candidates[None], K_w, T_w, aligned)
    return _reduce(err, ok, statistic, min_common)


def _retriangulated_errors(Q_track, n_track, kp_w, vis_w, Q_cand, K_w, T_w, members=None):
    """Per-keypoint errors (..., N) of :func:`candidate_reprojection_costs` for broadcast
    leading dims: Q_track (..., N, 4, 4), n_track (..., N), kp_w (..., N, 2), vis_w and
    Q_cand likewise; ``members`` = (kp (..., W, N, 2), vis (..., W, N), K (W, 3, 3),
    T (W, 4, 4)) or None. Returns ``(err, ok)``."""
    vis_w = vis_w & np.all(np.isfinite(kp_w), axis=-1)
    # Only the symmetric 3x3 block and the last column are needed (x_h = [X, 1]).
    M = Q_track[..., :3, :3] + Q_cand[..., :3, :3]
    b = -(Q_track[..., :3, 3] + Q_cand[..., :3, 3])
    ok = (n_track >= 1) & vis_w  # two or more views
    X = _solve3(M, b)
    R, t = T_w[:3, :3], T_w[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = X @ R.T + t
        z = xc[..., 2]
        u = K_w[0, 0] * xc[..., 0] / z + K_w[0, 1] * xc[..., 1] / z + K_w[0, 2]
        v = K_w[1, 1] * xc[..., 1] / z + K_w[1, 2]
        err = np.hypot(u - kp_w[..., 0], v - kp_w[..., 1])
        if members is not None:
            kp_m, vis_m, K_m, T_m = members
            for k in range(kp_m.shape[-3]):
                xm = X @ T_m[k, :3, :3].T + T_m[k, :3, 3]
                um = (
                    K_m[k, 0, 0] * xm[..., 0] / xm[..., 2]
                    + K_m[k, 0, 1] * xm[..., 1] / xm[..., 2]
                    + K_m[k, 0, 2]
                )
                vm = K_m[k, 1, 1] * xm[..., 1] / xm[..., 2] + K_m[k, 1, 2]
                em = np.hypot(um - kp_m[..., k, :, 0], vm - kp_m[..., k, :, 1])
                em = np.where(vis_m[..., k, :], em, 0.0)
                err = np.maximum(err, np.where(np.isfinite(em), em, np.inf))
    return err, ok & (z > 0)


def _assign(cost: np.ndarray, threshold: float, method: str) -> np.ndarray:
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


def _check_inputs(
    keypoints: Sequence[np.ndarray], visible: Sequence[np.ndarray], K, T_cam_world
) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray, np.ndarray]:
    K = check_intrinsics(K)
    T_cam_world = check_transforms(T_cam_world, "T_cam_world")
    V = len(keypoints)
    if K.shape != (V, 3, 3) or T_cam_world.shape != (V, 4, 4) or len(visible) != V:
        raise ValueError(
            f"K, T_cam_world, visible: expected ({V}, 3, 3), ({V}, 4, 4) and {V} views like "
            f"keypoints, got {K.shape}, {T_cam_world.shape}, {len(visible)}"
        )
    kps, viss = [], []
    N = None
    for v in range(V):
        kp = np.asarray(keypoints[v], dtype=np.float64)
        vs = np.asarray(visible[v], dtype=bool)
        if kp.ndim != 3 or kp.shape[-1] != 2:
            raise ValueError(f"keypoints[{v}]: expected shape (I, N, 2), got {kp.shape}")
        if kp.shape[0] > 0:
            if N is None:
                N = kp.shape[1]
            if kp.shape[1] != N:
                raise ValueError(f"keypoints[{v}]: expected N = {N} keypoints, got {kp.shape}")
        if vs.shape != kp.shape[:2]:
            raise ValueError(f"visible[{v}]: expected shape {kp.shape[:2]}, got {vs.shape}")
        viss.append(vs & np.all(np.isfinite(kp), axis=-1))
        kps.append(kp)
    return kps, viss, K, T_cam_world


def keypoint_relabelings(
    model_points: np.ndarray, symmetries: np.ndarray | None, tol_mm: float = 1e-3
) -> np.ndarray | None:
    """Keypoint permutations of a symmetry group, as :func:`match_instances` takes them.

    Row m maps keypoint n to the keypoint ``index[m, n]`` nearest to ``S_m · p_n``; -1 where
    that keypoint is farther than ``tol_mm`` (no exact partner: the keypoint set is not
    closed under S_m there; keypoints sampled as symmetry orbits, see
    :mod:`dkpmv.objects.keypoints`, are closed up to ``N mod |G|`` of them).

    Args:
        model_points: (N, 3) model keypoints, object frame, mm.
        symmetries: (M, 4, 4) group, identity first, or None.
        tol_mm: largest distance of a partner, mm.

    Returns:
        (M, N) int64, or None when ``symmetries`` is None or holds only the identity.
    """
    from dkpmv.pose.symmetry import check_symmetries, symmetry_permutations

    G = check_symmetries(symmetries)
    if G is None or len(G) < 2:
        return None
    index, dist = symmetry_permutations(np.asarray(model_points, dtype=np.float64), G)
    return np.where(dist <= tol_mm, index, -1).astype(np.int64)


def _check_relabelings(relabelings, N: int) -> np.ndarray:
    if relabelings is None:
        return np.arange(N, dtype=np.int64)[None]
    perm = np.asarray(relabelings)
    if perm.ndim != 2 or perm.shape[1] != N or perm.dtype.kind not in "iu":
        raise ValueError(f"relabelings: expected (M, {N}) int keypoint indices, got "
                         f"{perm.shape} {perm.dtype}")
    if perm.min() < -1 or perm.max() >= N:
        raise ValueError(f"relabelings: expected indices in [-1, {N}), got "
                         f"[{perm.min()}, {perm.max()}]")
    return perm.astype(np.int64)


def _relabel(kp: np.ndarray, vis: np.ndarray, perm: np.ndarray, sub: np.ndarray | None
             ) -> tuple[np.ndarray, np.ndarray]:
    """Every instance under every relabelling: (I * M, n, 2) and (I * M, n), row i * M + m
    holding instance i's keypoints ``perm[m]`` (restricted to the columns ``sub``)."""
    P = perm if sub is None else perm[:, sub]  # (M, n)
    ok = P >= 0
    Pc = np.maximum(P, 0)
    I, (M, n) = kp.shape[0], P.shape
    if I == 0:
        return np.zeros((0, n, 2)), np.zeros((0, n), dtype=bool)
    kr = kp[:, Pc]  # (I, M, n, 2)
    vr = vis[:, Pc] & ok[None]
    return kr.reshape(I * M, n, 2), vr.reshape(I * M, n)


def _noise_scale(D: np.ndarray, cap: float) -> float | None:
    """Robust scale (px) of a seed pair's distances: the median of its mutual-nearest
    distances below ``cap`` (true pairs dominate them); None when there are none."""
    pairs = mutual_nearest_pairs(D, cap)
    if len(pairs) == 0:
        return None
    return float(np.median(D[pairs[:, 0], pairs[:, 1]]))


def match_instances(
    keypoints: Sequence[np.ndarray],
    visible: Sequence[np.ndarray],
    K: np.ndarray,
    T_cam_world: np.ndarray,
    config: MatchingConfig | None = None,
    relabelings: np.ndarray | None = None,
) -> MatchResult:
    """Group per-view instances of one object type into multi-view tracks.

    Args:
        keypoints: per view v, (I_v, N, 2) keypoint pixels of its I_v detected instances
            (I_v may be 0).
        visible: per view v, (I_v, N) bool predicted visibility (ROI bit).
        K: (V, 3, 3) intrinsics; T_cam_world: (V, 4, 4) world -> camera.
        config: :class:`MatchingConfig`.
        relabelings: optional (M, N) keypoint permutations of the object's symmetry group
            (:func:`keypoint_relabelings`; identity first, -1 = no partner), for keypoints
            labelled per view with the view's own symmetry element (SAT). Every distance is
            then the minimum over the M relabellings of the second instance's keypoints,
            and each track member records the relabelling that maps it onto the labelling
            of the track's first seed view (``Track.relabeling``). None = one labelling.

    Returns:
        :class:`MatchResult`. Deterministic; invariant to the order of instances in a view
        (up to the order of the tracks).
    """
    cfg = config or MatchingConfig()
    t0 = time.perf_counter()
    kps_all, viss_all, K, T_cw = _check_inputs(keypoints, visible, K, T_cam_world)
    V = len(kps_all)
    N_all = next((kp.shape[1] for kp in kps_all if kp.shape[0]), 0)
    perm = _check_relabelings(relabelings, N_all) if N_all else np.zeros((1, 0), np.int64)
    M = perm.shape[0]
    sub = None
    if cfg.max_keypoints and N_all > cfg.max_keypoints:
        # An evenly spread fixed subset: plenty to tell instances apart, and much cheaper.
        sub = np.unique(np.round(np.linspace(0, N_all - 1, cfg.max_keypoints)).astype(int))
    # Row i * M + m of view v: instance i relabelled by element m (M = 1: the instance).
    rel = [_relabel(kps_all[v], viss_all[v], perm, sub) for v in range(V)]
    kpR = [r[0] for r in rel]
    visR = [r[1] for r in rel]
    n_inst = [kp.shape[0] for kp in kps_all]
    assignment = [np.full(n, -1, dtype=np.int64) for n in n_inst]
    tracks: list[Track] = []
    active = [v for v in range(V) if n_inst[v] > 0]
    centers = camera_centers(T_cw) if V else np.zeros((0, 3))
    pairs = sorted(
        (float(np.linalg.norm(centers[u] - centers[v])), u, v)
        for a, u in enumerate(active)
        for v in active[a + 1 :]
    )
    pairs = [p for p in pairs if p[0] >= cfg.min_baseline_mm]
    if not cfg.seed_all_pairs:
        pairs = pairs[:1]
    N = kpR[active[0]].shape[1] if active else 0
    plain = not cfg.candidate_triangulation
    Q_cache = [np.zeros((0,)) for _ in range(V)]
    Q_have = [np.zeros(len(kpR[v]), dtype=bool) for v in range(V)]

    def normals(w: int, rows: np.ndarray) -> np.ndarray:
        """DLT normal matrices (*rows.shape, N, 4, 4) of view w's relabelled rows (computed
        once per row: members are scored against every further view)."""
        if Q_cache[w].size == 0:
            Q_cache[w] = np.zeros((len(kpR[w]), N, 4, 4))
        todo = np.unique(rows[~Q_have[w][rows]])
        if todo.size:
            Q_cache[w][todo] = _normal_matrices(kpR[w][todo], visR[w][todo], K[w], T_cw[w])
            Q_have[w][todo] = True
        return Q_cache[w][rows]

    extents = [_instance_extents(kps_all[v], viss_all[v]) for v in range(V)]
    centres = [e[0] for e in extents]
    radii = [e[1] for e in extents]
    seed_thr, join_thr = cfg.sampson_threshold_px, cfg.reprojection_threshold_px
    noise_px = None

    for _, u, v in pairs:
        free_u = np.flatnonzero(assignment[u] < 0)
        free_v = np.flatnonzero(assignment[v] < 0)
        if free_u.size == 0 or free_v.size == 0:
            continue
        F_vu = fundamental_from_cameras(K[u], T_cw[u], K[v], T_cw[v])
        rows_v = (free_v[:, None] * M + np.arange(M)).reshape(-1)
        DM = pair_sampson_distances(
            kpR[u][free_u * M],  # the first view keeps its own labelling (element 0)
            visR[u][free_u * M],
            kpR[v][rows_v],
            visR[v][rows_v],
            F_vu,
            cfg.min_common_keypoints,
            cfg.reduction,
        ).reshape(free_u.size, free_v.size, M)
        elem = np.argmin(DM, axis=2)
        D = np.take_along_axis(DM, elem[..., None], axis=2)[..., 0]
        if cfg.adaptive_thresholds and noise_px is None:
            noise_px = _noise_scale(D, cfg.sampson_threshold_px * cfg.max_threshold_scale)
            if noise_px is not None:
                scale = np.clip(cfg.adaptive_factor * noise_px / cfg.sampson_threshold_px,
                                cfg.min_threshold_scale, cfg.max_threshold_scale)
                seed_thr = cfg.sampson_threshold_px * scale
                join_thr = cfg.reprojection_threshold_px * scale
        seeds = mutual_nearest_pairs(D, seed_thr)
        if seeds.size == 0:
            continue
        new = []
        for i, j in seeds:
            tid = len(tracks)
            iu, iv = int(free_u[i]), int(free_v[j])
            cost = float(D[i, j])
            tracks.append(Track({u: iu, v: iv}, (u, v), {u: cost, v: cost},
                                relabeling={u: 0, v: int(elem[i, j])}))
            assignment[u][iu] = assignment[v][iv] = tid
            new.append(tid)
        if plain:
            points = _triangulate([_member_rows(tracks[t], M) for t in new],
                                  kpR, visR, K, T_cw, N)
        # Remaining views, nearest to the seed pair first.
        others = [w for w in active if w not in (u, v)]
        dist = [
            min(np.linalg.norm(centers[w] - centers[u]), np.linalg.norm(centers[w] - centers[v]))
            for w in others
        ]
        for w in [others[k] for k in np.argsort(dist, kind="stable")]:
            free_w = np.flatnonzero(assignment[w] < 0)
            if free_w.size == 0:
                continue
            rows_w = (free_w[:, None] * M + np.arange(M)).reshape(-1)  # (F * M,)
            member_rows = [_member_rows(tracks[t], M) for t in new]
            if not plain:
                Q, n_seen = _track_normals(member_rows, normals, visR, N)
                # The relabelling of each (track, candidate): the element whose keypoints
                # best satisfy the epipolar constraints with the two seed members (cheap
                # and depth-free); then one re-triangulated cost per pair, not M.
                t_idx, f_idx = np.nonzero(_epipolar_candidates(
                    tracks, new, (u, v), w, free_w, centres, radii, K, T_cw, join_thr))
                # Relabellings worth the re-triangulated cost: the k that best fit the
                # track's current points by plain reprojection (a poorly known depth shifts
                # the pattern, it does not change which element fits it).
                rows_all = free_w[f_idx, None] * M + np.arange(M)  # (P, M)
                if M > cfg.candidate_elements:
                    X = _solve3(Q[..., :3, :3], -Q[..., :3, 3])  # (T, N, 3) current points
                    X[n_seen < 2] = np.nan
                    few = slice(None, None, max(1, N // 32))  # 32 keypoints rank elements
                    plain_cost = _paired_reprojection(
                        X[t_idx][:, few], kpR[w][rows_all][..., few, :],
                        visR[w][rows_all][..., few], K[w], T_cw[w], cfg)
                    k = cfg.candidate_elements
                    top = np.argsort(plain_cost, axis=1, kind="stable")[:, :k]
                    rows_p = np.take_along_axis(rows_all, top, axis=1)
                else:
                    rows_p = rows_all
                aligned = None
                if cfg.worst_view:
                    kp_m, vis_m, K_m, T_m = _member_arrays(member_rows, kpR, visR, K, T_cw, N)
                    aligned = (kp_m[t_idx, None], vis_m[t_idx, None], K_m, T_m)
                err, ok = _retriangulated_errors(
                    Q[t_idx, None], n_seen[t_idx, None], kpR[w][rows_p], visR[w][rows_p],
                    normals(w, rows_p), K[w], T_cw[w], aligned)
                CP = _reduce(err, ok, cfg.reduction, cfg.min_common_keypoints)  # (P, k)
                C = np.full((len(new), free_w.size), np.inf)
                elem_w = np.zeros((len(new), free_w.size), dtype=np.int64)
                if len(t_idx):
                    best = np.argmin(CP, axis=1)
                    C[t_idx, f_idx] = CP[np.arange(len(t_idx)), best]
                    elem_w[t_idx, f_idx] = rows_p[np.arange(len(t_idx)), best] % M
            else:
                CM = reprojection_costs(
                    points,
                    kpR[w][rows_w],
                    visR[w][rows_w],
                    K[w],
                    T_cw[w],
                    cfg.min_common_keypoints,
                    cfg.reduction,
                ).reshape(len(new), free_w.size, M)
                elem_w = np.argmin(CM, axis=2)
                C = np.take_along_axis(CM, elem_w[..., None], axis=2)[..., 0]
            joined = _assign(C, join_thr, cfg.assignment)
            for r, c in joined:
                tid = new[int(r)]
                inst = int(free_w[c])
                tracks[tid].members[w] = inst
                tracks[tid].relabeling[w] = int(elem_w[r, c])
                tracks[tid].costs_px[w] = float(C[r, c])
                assignment[w][inst] = tid
            if plain and cfg.retriangulate and len(joined):
                points = _triangulate(
                    [_member_rows(tracks[t], M) for t in new],
                    kpR, visR, K, T_cw, N)
    if cfg.repair and not plain and tracks:
        tracks = _repair_tracks(tracks, assignment, M, kpR, visR, normals, K, T_cw, N,
                                join_thr, cfg)
    if tracks:  # final points from every member of every track, one batched DLT
        pts = _triangulate_full(tracks, kps_all, viss_all, perm, K, T_cw)
        for k, track in enumerate(tracks):
            track.points_3d = pts[k]
    timings = {"total": (time.perf_counter() - t0) * 1e3}
    return MatchResult(tracks, assignment, timings,
                       thresholds_px=(float(seed_thr), float(join_thr)), noise_px=noise_px)


def _relabel_members(tracks, M, kpR, visR, normals, K, T_cw, N, cfg) -> None:
    """Re-choose every member's relabelling against the rest of its track (in place): the
    element whose keypoints best fit, by 2D reprojection error, the points triangulated
    from the track's other members. Seeds and joins chose it with one or two views and a
    1D (epipolar) or depth-free cue; with the whole track a wrong element stands out."""
    rows = [_member_rows(t, M) for t in tracks]
    Q, n = _track_normals(rows, normals, visR, N)
    for w in range(len(kpR)):
        a = np.array([k for k, r in enumerate(rows) if w in r], dtype=np.int64)
        if a.size == 0:
            continue
        own = np.array([rows[k][w] for k in a])
        Qo = Q[a] - normals(w, own)  # leave the member out
        no = n[a] - visR[w][own]
        X = _solve3(Qo[..., :3, :3], -Qo[..., :3, 3])
        X[no < 2] = np.nan
        inst = own // M
        cand = inst[:, None] * M + np.arange(M)  # (P, M) every relabelling of the member
        cost = _paired_reprojection(X, kpR[w][cand], visR[w][cand], K[w], T_cw[w], cfg,
                                    msac_px=cfg.reprojection_threshold_px)
        best = np.argmin(cost, axis=1)
        rows_ = np.arange(len(a))
        current = cost[rows_, own % M]
        # Switch only for a clear improvement: a member with few keypoints left has noisy
        # costs, and its seed/join choice was made with the re-triangulated cost.
        keep = ~(cost[rows_, best] < 0.8 * current)
        best[keep] = (own % M)[keep]
        for k, e in zip(a, best):
            tracks[int(k)].relabeling[w] = int(e)


def _repair_tracks(tracks, assignment, M, kpR, visR, normals, K, T_cw, N, join_thr, cfg
                   ) -> list[Track]:
    """Fix what the greedy, seed-pair-first construction gets wrong (in place on
    ``assignment``; returns the new track list):

    1. every member of a track with 3+ members is checked against the track's points
       (triangulated from all members, as a candidate is scored when it joins; the
       configured statistic); members above ``join_thr`` are ejected (a wrong seed: a
       neighbour on the same epipolar line of the closest view pair);
    2. tracks left with two members are dissolved, and every detection in no track is
       offered to every track that lacks its view (re-triangulated cost over all
       relabellings, one-to-one per view under ``join_thr``), so a fragment of an object
       joins the object's main track;
    3. a dissolved pair whose two detections found no track is restored.

    Before 1, with symmetries, every member's relabelling in a track of 4+ members is
    re-chosen against the rest of its track (``relabel_rounds`` times, :func:`_relabel_members`).
    """
    big = [t for t in tracks if len(t.members) >= 3]
    wide = [t for t in tracks if len(t.members) >= 4]  # 3+ views left out of one member
    if wide and M > 1:
        for _ in range(cfg.relabel_rounds):
            _relabel_members(wide, M, kpR, visR, normals, K, T_cw, N, cfg)
    if big:
        member_rows = [_member_rows(t, M) for t in big]
        Q, n = _track_normals(member_rows, normals, visR, N)
        X = _solve3(Q[..., :3, :3], -Q[..., :3, 3])  # (T, N, 3) from every member
        X[n < 2] = np.nan
        for w in range(len(assignment)):  # one batch per view: its members of all tracks
            a = np.array([k for k, r in enumerate(member_rows) if w in r], dtype=np.int64)
            if a.size == 0:
                continue
            rows = np.array([member_rows[k][w] for k in a])
            err = _paired_reprojection(X[a], kpR[w][rows][:, None], visR[w][rows][:, None],
                                       K[w], T_cw[w], cfg)[:, 0]
            for k in a[~(err <= join_thr)]:
                t = big[int(k)]
                assignment[w][t.members.pop(w)] = -1
                t.relabeling.pop(w)
                t.costs_px.pop(w, None)
    pairs = [t for t in tracks if len(t.members) == 2]
    for t in pairs:
        for w, i in t.members.items():
            assignment[w][i] = -1
    tracks = [t for t in tracks if len(t.members) >= 3]
    for w in range(len(assignment)):
        free_w = np.flatnonzero(assignment[w] < 0)
        open_t = [k for k, t in enumerate(tracks) if w not in t.members]
        if free_w.size == 0 or not open_t:
            continue
        member_rows = [_member_rows(tracks[k], M) for k in open_t]
        Q, n_seen = _track_normals(member_rows, normals, visR, N)
        rows_w = free_w[:, None] * M + np.arange(M)  # (F, M)
        err, ok = _retriangulated_errors(Q[:, None, None], n_seen[:, None, None],
                                         kpR[w][rows_w][None], visR[w][rows_w][None],
                                         normals(w, rows_w)[None], K[w], T_cw[w])
        CM = _reduce(err, ok, cfg.reduction, cfg.min_common_keypoints)  # (T, F, M)
        elem = np.argmin(CM, axis=2)
        C = np.take_along_axis(CM, elem[..., None], axis=2)[..., 0]
        for a, c in _assign(C, join_thr, cfg.assignment):
            t = tracks[open_t[int(a)]]
            inst = int(free_w[c])
            t.members[w] = inst
            t.relabeling[w] = int(elem[a, c])
            t.costs_px[w] = float(C[a, c])
            assignment[w][inst] = open_t[int(a)]
    for t in pairs:
        if all(assignment[w][i] < 0 for w, i in t.members.items()):
            tracks.append(t)
    # Renumber: the assignment is the tracks' membership.
    for a in assignment:
        a[:] = -1
    for k, t in enumerate(tracks):
        for w, i in t.members.items():
            assignment[w][i] = k
    return tracks


def _paired_reprojection(X, kp, vis, K_w, T_w, cfg, msac_px: float | None = None
                         ) -> np.ndarray:
    """(P, M) reduced reprojection error (px) of P tracks' points X (P, N, 3) in view w
    against their candidates' M relabellings kp (P, M, N, 2), vis (P, M, N).

    ``msac_px``: instead of ``cfg``'s statistic, the MSAC cost: the mean over the commonly
    seen keypoints of min(e², msac_px²), square-rooted (uses every keypoint, not the middle
    one, so small systematic shifts count; outliers cost at most ``msac_px``)."""
    uv, z = project_world_points(X.reshape(-1, 3), K_w[None], T_w[None])
    uv = uv.reshape(X.shape[0], 1, X.shape[1], 2)
    known = (np.all(np.isfinite(uv), axis=-1) & (z.reshape(uv.shape[:3]) > 0))
    err = np.hypot(uv[..., 0] - kp[..., 0], uv[..., 1] - kp[..., 1])
    if msac_px is None:
        return _reduce(err, known & vis, cfg.reduction, cfg.min_common_keypoints)
    ok = known & vis & np.isfinite(err)
    cnt = ok.sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.sqrt(np.where(ok, np.minimum(err, msac_px) ** 2, 0.0).sum(axis=-1) / cnt)
    return np.where(cnt >= max(cfg.min_common_keypoints, 1), c, np.inf)


def _instance_extents(kp: np.ndarray, vis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre (I, 2) and radius (I,) px of each instance's visible keypoints (NaN, 0 when
    none is visible): the object-level cue of :func:`_epipolar_candidates`."""
    n = vis.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        c = np.where(vis[..., None], kp, 0.0).sum(axis=1) / n[:, None]
        r = np.where(vis, np.linalg.norm(kp - c[:, None], axis=-1), 0.0).max(axis=1,
                                                                               initial=0.0)
    return c, r


def _epipolar_candidates(tracks, ids, seed_views, w, free_w, centres, radii, K, T_cw,
                         margin_px: float) -> np.ndarray:
    """(T, F) bool: the free instances of view w that may belong to each track seeded by
    ``seed_views``: the epipolar (Sampson) distance between the instance's keypoint centre
    and each seed member's is below the two parts' image radii plus ``margin_px``.

    Label-free (a relabelling permutes keypoints, not their centre) and loose on purpose
    (occlusion moves a visible centre by up to a radius); it only spares the
    re-triangulated cost of instances that cannot be the object."""
    ok = np.ones((len(ids), free_w.size), dtype=bool)
    c_w, r_w = centres[w][free_w], radii[w][free_w]
    for s in seed_views:
        inst = np.array([tracks[t].members[s] for t in ids])
        F_ws = fundamental_from_cameras(K[s], T_cw[s], K[w], T_cw[w])
        d = pairwise_sampson_distance(F_ws, centres[s][inst, None], c_w[:, None])[..., 0]
        ok &= ~(d > radii[s][inst, None] + r_w[None] + margin_px)  # NaN centres pass
    return ok


def _member_rows(track: Track, M: int) -> dict[int, int]:
    """View -> row ``instance * M + relabelling`` of a track's members in the per-view
    relabelled arrays of :func:`match_instances`."""
    return {w: i * M + track.relabeling[w] for w, i in track.members.items()}


def _triangulate_full(tracks, kps, viss, perm, K, T_cw) -> np.ndarray:
    """(T, N, 3) DLT points of every track from all N keypoints of its members, each
    member re-indexed by its relabelling ``perm[relabeling]`` (invisible without a
    partner)."""
    N = perm.shape[1]
    views = sorted({w for t in tracks for w in t.members})
    kp = np.full((len(tracks), len(views), N, 2), np.nan)
    vis = np.zeros((len(tracks), len(views), N), dtype=bool)
    for a, t in enumerate(tracks):
        for b, w in enumerate(views):
            if w in t.members:
                idx = perm[t.relabeling[w]]
                kp[a, b] = kps[w][t.members[w]][np.maximum(idx, 0)]
                vis[a, b] = viss[w][t.members[w]][np.maximum(idx, 0)] & (idx >= 0)
    return triangulate_tracks(kp, vis, K[views], T_cw[views])


def _member_arrays(member_rows, kps, viss, K, T_cw, N):
    """Keypoints (T, W, N, 2), visibility (T, W, N), K (W, 3, 3), T_cam_world (W, 4, 4) of
    tracks' members ({view: row} each) over the W views any of them uses."""
    views = sorted({w for r in member_rows for w in r})
    kp = np.zeros((len(member_rows), len(views), N, 2))
    vis = np.zeros((len(member_rows), len(views), N), dtype=bool)
    for a, r in enumerate(member_rows):
        for b, w in enumerate(views):
            row = r.get(w)
            if row is not None:
                kp[a, b] = kps[w][row]
                vis[a, b] = viss[w][row]
    return kp, vis, K[views], T_cw[views]


def _triangulate(member_rows, kps, viss, K, T_cw, N) -> np.ndarray:
    """(T, N, 3) DLT points of tracks' members ({view: row} each) over their views."""
    kp, vis, Kw, Tw = _member_arrays(member_rows, kps, viss, K, T_cw, N)
    kp = np.where(vis[..., None], kp, np.nan)
    return triangulate_tracks(kp, vis, Kw, Tw)


class MultiViewMatcher:
    """Callable wrapper holding a :class:`MatchingConfig` (what the pipeline instantiates)."""

    def __init__(self, config: MatchingConfig | None = None) -> None:
        self.config = config or MatchingConfig()

    def __call__(self, keypoints, visible, K, T_cam_world, relabelings=None) -> MatchResult:
        return match_instances(keypoints, visible, K, T_cam_world, self.config, relabelings)

    match = __call__


@dataclass(frozen=True)
class MatchingScores:
    """Quality of tracks against a known ground-truth assignment.

    Fields:
        precision: correct track memberships / all track memberships (1.0 with no tracks).
        recall: correct memberships / matchable detections (true detections of objects
            detected in at least two views; 1.0 when there are none).
        n_members: (view, instance) memberships over all tracks.
        n_correct: memberships whose ground-truth object is the track's object.
        n_matchable: the recall denominator.
        n_tracks: predicted tracks; n_objects: ground-truth objects detected in >= 2 views.
        false_unmatched: fraction of false detections (gt id < 0) left out of every track
            (1.0 when there are none).
    """

    precision: float
    recall: float
    n_members: int
    n_correct: int
    n_matchable: int
    n_tracks: int
    n_objects: int
    false_unmatched: float


def matching_precision_recall(
    result: MatchResult | Sequence[np.ndarray], gt_ids: Sequence[np.ndarray]
) -> MatchingScores:
    """Score tracks against the ground truth of which object each detection is.

    A track's object is the most frequent ground-truth id among its members (ties: the
    smallest id); when several tracks claim one object, the track with more members of it
    keeps it (then the earlier track) and the others count as wrong. A membership is correct
    when its detection is the track's object.

    Args:
        result: a :class:`MatchResult` or its per-view assignment arrays (I_v,) (-1 = none).
        gt_ids: per view, (I_v,) int ground-truth object id of each detection, -1 for a false
            detection.
    """
    assignment = result.assignment if isinstance(result, MatchResult) else list(result)
    if len(assignment) != len(gt_ids):
        raise ValueError(f"gt_ids: expected {len(assignment)} views, got {len(gt_ids)}")
    members: dict[int, list[int]] = {}
    views_of_obj: dict[int, set[int]] = {}
    n_false = n_false_un = 0
    for v, (a, g) in enumerate(zip(assignment, gt_ids)):
        a = np.asarray(a)
        g = np.asarray(g)
        if a.shape != g.shape:
            raise ValueError(f"gt_ids[{v}]: expected shape {a.shape}, got {g.shape}")
        for t, gid in zip(a.tolist(), g.tolist()):
            if gid >= 0:
                views_of_obj.setdefault(gid, set()).add(v)
            else:
                n_false += 1
                n_false_un += t < 0
            if t >= 0:
                members.setdefault(t, []).append(gid)
    matchable_objs = {o for o, vs in views_of_obj.items() if len(vs) >= 2}
    n_matchable = sum(int(np.sum(np.asarray(g) == o)) for g in gt_ids for o in matchable_objs)
    claims = []  # (-count, track, obj)
    for t, gids in members.items():
        real = [x for x in gids if x >= 0]
        if not real:
            continue
        vals, counts = np.unique(real, return_counts=True)
        obj = int(vals[np.argmax(counts)])
        claims.append((-int(counts.max()), t, obj))
    owner: dict[int, int] = {}
    n_correct = n_correct_matchable = 0
    for negc, t, obj in sorted(claims):
        if obj in owner:
            continue
        owner[obj] = t
        n_correct += -negc
        if obj in matchable_objs:
            n_correct_matchable += -negc
    n_members = sum(len(g) for g in members.values())
    return MatchingScores(
        precision=n_correct / n_members if n_members else 1.0,
        recall=n_correct_matchable / n_matchable if n_matchable else 1.0,
        n_members=n_members,
        n_correct=n_correct,
        n_matchable=n_matchable,
        n_tracks=len(members),
        n_objects=len(matchable_objs),
        false_unmatched=n_false_un / n_false if n_false else 1.0,
    )
