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
:mod:`dkpmv.geometry.epipolar`, projection and DLT from :mod:`dkpmv.geometry`.

The package, by job: :mod:`~dkpmv.matching.config` (config and results),
:mod:`~dkpmv.matching.costs` (distances, assignment), :mod:`~dkpmv.matching.relabel`
(symmetry relabellings), :mod:`~dkpmv.matching.tracks` (tracks' triangulation),
:mod:`~dkpmv.matching.repair` (post-construction repair), :mod:`~dkpmv.matching.scores`
(precision / recall against ground truth); this module seeds and grows the tracks.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from dkpmv.geometry.camera import camera_centers, check_intrinsics
from dkpmv.geometry.epipolar import fundamental_from_cameras
from dkpmv.geometry.transforms import check_transforms
from dkpmv.geometry.triangulation import dlt_normal_matrices, solve3x3
from dkpmv.matching.config import MatchingConfig, MatchResult, Track
from dkpmv.matching.costs import (
    assign_pairs,
    epipolar_candidates,
    instance_extents,
    mutual_nearest_pairs,
    noise_scale,
    pair_sampson_distances,
    paired_reprojection,
    reduce_errors,
    reprojection_costs,
    retriangulated_errors,
)
from dkpmv.matching.relabel import check_relabelings, relabel
from dkpmv.matching.repair import repair_tracks
from dkpmv.matching.tracks import track_normals, track_rows, triangulate_full, triangulate_members

__all__ = ["MultiViewMatcher", "match_instances"]


def check_inputs(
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
    kps_all, viss_all, K, T_cw = check_inputs(keypoints, visible, K, T_cam_world)
    V = len(kps_all)
    N_all = next((kp.shape[1] for kp in kps_all if kp.shape[0]), 0)
    perm = check_relabelings(relabelings, N_all) if N_all else np.zeros((1, 0), np.int64)
    M = perm.shape[0]
    sub = None
    if cfg.max_keypoints and N_all > cfg.max_keypoints:
        # An evenly spread fixed subset: plenty to tell instances apart, and much cheaper.
        sub = np.unique(np.round(np.linspace(0, N_all - 1, cfg.max_keypoints)).astype(int))
    # Row i * M + m of view v: instance i relabelled by element m (M = 1: the instance).
    rel = [relabel(kps_all[v], viss_all[v], perm, sub) for v in range(V)]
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
            Q_cache[w][todo] = dlt_normal_matrices(K[w], T_cw[w], kpR[w][todo], visR[w][todo])
            Q_have[w][todo] = True
        return Q_cache[w][rows]

    extents = [instance_extents(kps_all[v], viss_all[v]) for v in range(V)]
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
            noise_px = noise_scale(D, cfg.sampson_threshold_px * cfg.max_threshold_scale)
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
            points = triangulate_members([track_rows(tracks[t], M) for t in new],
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
            member_rows = [track_rows(tracks[t], M) for t in new]
            if not plain:
                Q, n_seen = track_normals(member_rows, normals, visR, N)
                # The relabelling of each (track, candidate): the element whose keypoints
                # best satisfy the epipolar constraints with the two seed members (cheap
                # and depth-free); then one re-triangulated cost per pair, not M.
                t_idx, f_idx = np.nonzero(epipolar_candidates(
                    tracks, new, (u, v), w, free_w, centres, radii, K, T_cw, join_thr))
                # Relabellings worth the re-triangulated cost: the k that best fit the
                # track's current points by plain reprojection (a poorly known depth shifts
                # the pattern, it does not change which element fits it).
                rows_all = free_w[f_idx, None] * M + np.arange(M)  # (P, M)
                if M > cfg.candidate_elements:
                    X = solve3x3(Q[..., :3, :3], -Q[..., :3, 3])  # (T, N, 3) current points
                    X[n_seen < 2] = np.nan
                    few = slice(None, None, max(1, N // 32))  # 32 keypoints rank elements
                    plain_cost = paired_reprojection(
                        X[t_idx][:, few], kpR[w][rows_all][..., few, :],
                        visR[w][rows_all][..., few], K[w], T_cw[w], cfg)
                    k = cfg.candidate_elements
                    top = np.argsort(plain_cost, axis=1, kind="stable")[:, :k]
                    rows_p = np.take_along_axis(rows_all, top, axis=1)
                else:
                    rows_p = rows_all
                err, ok = retriangulated_errors(
                    Q[t_idx, None], n_seen[t_idx, None], kpR[w][rows_p], visR[w][rows_p],
                    normals(w, rows_p), K[w], T_cw[w])
                CP = reduce_errors(err, ok, cfg.reduction, cfg.min_common_keypoints)  # (P, k)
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
            joined = assign_pairs(C, join_thr, cfg.assignment)
            for r, c in joined:
                tid = new[int(r)]
                inst = int(free_w[c])
                tracks[tid].members[w] = inst
                tracks[tid].relabeling[w] = int(elem_w[r, c])
                tracks[tid].costs_px[w] = float(C[r, c])
                assignment[w][inst] = tid
            if plain and len(joined):
                points = triangulate_members(
                    [track_rows(tracks[t], M) for t in new],
                    kpR, visR, K, T_cw, N)
    if cfg.repair and not plain and tracks:
        tracks = repair_tracks(tracks, assignment, M, kpR, visR, normals, K, T_cw, N,
                                join_thr, cfg)
    if tracks:  # final points from every member of every track, one batched DLT
        pts = triangulate_full(tracks, kps_all, viss_all, perm, K, T_cw)
        for k, track in enumerate(tracks):
            track.points_3d = pts[k]
    timings = {"total": (time.perf_counter() - t0) * 1e3}
    return MatchResult(tracks, assignment, timings,
                       thresholds_px=(float(seed_thr), float(join_thr)), noise_px=noise_px)


class MultiViewMatcher:
    """Callable wrapper holding a :class:`MatchingConfig` (what the pipeline instantiates)."""

    def __init__(self, config: MatchingConfig | None = None) -> None:
        self.config = config or MatchingConfig()

    def __call__(self, keypoints, visible, K, T_cam_world, relabelings=None) -> MatchResult:
        return match_instances(keypoints, visible, K, T_cam_world, self.config, relabelings)

    match = __call__
