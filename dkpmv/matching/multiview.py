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
its track's labelling, so the track's triangulation combines physical points. Under noise
that minimum picks wrong elements of a large group; with per-detection orientations
(single-view PnP, :mod:`~dkpmv.matching.orientation`) only the element nearest in
orientation, within a noise-adapted gate, is scored.

Gates: the fixed pixel thresholds suit ~1 px keypoints; ``adaptive_thresholds`` widens
them with the noise scale measured on the first seed pair (see :class:`MatchingConfig`).

Inputs are per view: keypoints (I_v, N, 2) image pixels and visibility (I_v, N) bool of the
same N model keypoints (from the keypoint network), K (V, 3, 3) and T_cam_world (V, 4, 4).
Only NumPy/SciPy are used; the fundamental matrix and Sampson distance come from
:mod:`dkpmv.geometry.epipolar`, projection and DLT from :mod:`dkpmv.geometry`.

The package, by job: :mod:`~dkpmv.matching.config` (config and results),
:mod:`~dkpmv.matching.costs` (distances, assignment), :mod:`~dkpmv.matching.relabel`
(symmetry relabellings), :mod:`~dkpmv.matching.tracks` (tracks' triangulation),
:mod:`~dkpmv.matching.repair` (post-construction repair); this module seeds and grows
the tracks. Precision / recall against ground truth is :mod:`dkpmv.eval.matching_metrics`.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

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
from dkpmv.matching.orientation import OrientationCue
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
    orientations: Sequence[np.ndarray] | None = None,
    element_rotations: np.ndarray | None = None,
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
        orientations: optional, per view (I_v, 3, 3) world-frame orientation of each
            detection under its own labelling (:func:`~dkpmv.matching.orientation.
            detection_orientations`; NaN = unknown). With ``config.orientation_gate_deg``,
            a seed pair or a join is only scored under the relabellings whose orientation
            agrees with the track's (:class:`~dkpmv.matching.orientation.OrientationCue`).
        element_rotations: (M, 3, 3) rotation parts of the group behind ``relabelings``
            (row m = relabelling m); required with ``orientations`` and ``relabelings``.

    Returns:
        :class:`MatchResult`. Deterministic; invariant to the order of instances in a view
        (up to the order of the tracks).
    """
    cfg = config or MatchingConfig()
    t0 = time.perf_counter()
    kps_all, viss_all, K, T_cw = check_inputs(keypoints, visible, K, T_cam_world)
    N_all = next((kp.shape[1] for kp in kps_all if kp.shape[0]), 0)
    perm = check_relabelings(relabelings, N_all) if N_all else np.zeros((1, 0), np.int64)
    S = _Views.build(kps_all, viss_all, K, T_cw, perm, cfg.max_keypoints)
    S.cue = _orientation_cue(orientations, element_rotations, perm.shape[0], kps_all, cfg)
    assignment = [np.full(len(kp), -1, dtype=np.int64) for kp in kps_all]
    tracks: list[Track] = []
    active = [v for v in range(S.V) if len(kps_all[v]) > 0]
    centers = camera_centers(T_cw) if S.V else np.zeros((0, 3))
    pairs = sorted(
        (float(np.linalg.norm(centers[u] - centers[v])), u, v)
        for a, u in enumerate(active)
        for v in active[a + 1 :]
    )
    pairs = [p for p in pairs if p[0] >= cfg.min_baseline_mm]
    if not cfg.seed_all_pairs:
        pairs = pairs[:1]
    plain = not cfg.candidate_triangulation
    seed_thr, join_thr = cfg.sampson_threshold_px, cfg.reprojection_threshold_px
    noise_px = None
    dropped = None  # a cue dropped as too noisy (its gate is reported, not used)

    for _, u, v in pairs:
        free_u = np.flatnonzero(assignment[u] < 0)
        free_v = np.flatnonzero(assignment[v] < 0)
        if free_u.size == 0 or free_v.size == 0:
            continue
        DM = _seed_distances(S, u, v, free_u, free_v, cfg)  # (A, B, M)
        D = DM.min(axis=2)
        if cfg.adaptive_thresholds and noise_px is None:
            noise_px = noise_scale(D, cfg.sampson_threshold_px * cfg.max_threshold_scale)
            if noise_px is not None:
                scale = np.clip(cfg.adaptive_factor * noise_px / cfg.sampson_threshold_px,
                                cfg.min_threshold_scale, cfg.max_threshold_scale)
                seed_thr = cfg.sampson_threshold_px * scale
                join_thr = cfg.reprojection_threshold_px * scale
        if (S.cue is not None and cfg.orientation_adaptive_factor is not None
                and not S.cue.calibrated):
            # the orientation noise of the pairs the keypoint distances alone match
            matched = mutual_nearest_pairs(D, seed_thr)
            if not S.cue.calibrate(
                    S.cue.pair_angles(u, free_u[matched[:, 0]], v, free_v[matched[:, 1]]),
                    cfg.orientation_adaptive_factor, cfg.orientation_gate_deg,
                    cfg.orientation_max_gate_deg):
                dropped, S.cue = S.cue, None
        if S.cue is not None:  # u's own labelling is the reference
            DM[~S.cue.agree(S.cue.of(u, free_u), v, free_v)] = np.inf
        elem = np.argmin(DM, axis=2)
        D = np.take_along_axis(DM, elem[..., None], axis=2)[..., 0]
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
        points = S.triangulate([tracks[t] for t in new]) if plain else None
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
            if plain:
                C, elem_w = _plain_costs(S, points, [tracks[t] for t in new], w, free_w, cfg)
            else:
                C, elem_w = _retriangulated_costs(S, tracks, new, (u, v), w, free_w, join_thr,
                                                  cfg)
            joined = assign_pairs(C, join_thr, cfg.assignment)
            for r, c in joined:
                tid = new[int(r)]
                inst = int(free_w[c])
                tracks[tid].members[w] = inst
                tracks[tid].relabeling[w] = int(elem_w[r, c])
                tracks[tid].costs_px[w] = float(C[r, c])
                assignment[w][inst] = tid
            if plain and len(joined):
                points = S.triangulate([tracks[t] for t in new])
    if cfg.repair and not plain and tracks:
        tracks = repair_tracks(tracks, assignment, S.M, S.kpR, S.visR, S.normals, K, T_cw, S.N,
                               join_thr, cfg, cue=S.cue, centres=S.centres, radii=S.radii)
    if tracks:  # final points from every member of every track, one batched DLT
        pts = triangulate_full(tracks, kps_all, viss_all, perm, K, T_cw)
        for k, track in enumerate(tracks):
            track.points_3d = pts[k]
    timings = {"total": (time.perf_counter() - t0) * 1e3}
    cue = S.cue or dropped
    return MatchResult(tracks, assignment, timings,
                       thresholds_px=(float(seed_thr), float(join_thr)), noise_px=noise_px,
                       orientation_gate_deg=None if cue is None else cue.gate_deg,
                       orientation_used=S.cue is not None)


@dataclass
class _Views:
    """The per-view arrays :func:`match_instances` scores: row ``i * M + m`` of view v is
    instance i relabelled by element m (M = 1: the instances), restricted to the distance
    keypoints (N of them); plus each instance's keypoint centre and radius, and a cache of
    the rows' DLT normal matrices (a member is scored against every further view)."""

    kpR: list[np.ndarray]
    visR: list[np.ndarray]
    K: np.ndarray
    T_cw: np.ndarray
    M: int
    N: int
    centres: list[np.ndarray]
    radii: list[np.ndarray]
    _Q: list[np.ndarray] = field(default_factory=list)
    _have: list[np.ndarray] = field(default_factory=list)
    cue: OrientationCue | None = None

    @classmethod
    def build(cls, kps, viss, K, T_cw, perm, max_keypoints) -> _Views:
        N_all = perm.shape[1]
        sub = None
        if max_keypoints and N_all > max_keypoints:
            # An evenly spread fixed subset: plenty to tell instances apart, and much cheaper.
            sub = np.unique(np.round(np.linspace(0, N_all - 1, max_keypoints)).astype(int))
        rel = [relabel(kp, vs, perm, sub) for kp, vs in zip(kps, viss)]
        extents = [instance_extents(kp, vs) for kp, vs in zip(kps, viss)]
        N = next((r[0].shape[1] for r, kp in zip(rel, kps) if len(kp)), 0)
        return cls([r[0] for r in rel], [r[1] for r in rel], K, T_cw, perm.shape[0], N,
                   [e[0] for e in extents], [e[1] for e in extents],
                   [np.zeros((0,)) for _ in kps], [np.zeros(len(r[0]), bool) for r in rel])

    @property
    def V(self) -> int:
        return len(self.kpR)

    def normals(self, w: int, rows: np.ndarray) -> np.ndarray:
        """DLT normal matrices (*rows.shape, N, 4, 4) of view w's rows (computed once)."""
        if self._Q[w].size == 0:
            self._Q[w] = np.zeros((len(self.kpR[w]), self.N, 4, 4))
        todo = np.unique(rows[~self._have[w][rows]])
        if todo.size:
            self._Q[w][todo] = dlt_normal_matrices(self.K[w], self.T_cw[w], self.kpR[w][todo],
                                                   self.visR[w][todo])
            self._have[w][todo] = True
        return self._Q[w][rows]

    def rows(self, instances: np.ndarray) -> np.ndarray:
        """(F, M) rows of every relabelling of ``instances`` (F,)."""
        return instances[:, None] * self.M + np.arange(self.M)

    def triangulate(self, tracks: list[Track]) -> np.ndarray:
        """(T, N, 3) DLT points of the tracks from their members' rows."""
        return triangulate_members([track_rows(t, self.M) for t in tracks], self.kpR,
                                   self.visR, self.K, self.T_cw, self.N)


def _seed_distances(S: _Views, u, v, free_u, free_v, cfg) -> np.ndarray:
    """(A, B, M) Sampson distances of view u's free instances (their own labelling) to
    view v's under each relabelling."""
    F_vu = fundamental_from_cameras(S.K[u], S.T_cw[u], S.K[v], S.T_cw[v])
    rows_v = S.rows(free_v).reshape(-1)
    DM = pair_sampson_distances(
        S.kpR[u][free_u * S.M], S.visR[u][free_u * S.M],  # element 0: u's own labelling
        S.kpR[v][rows_v], S.visR[v][rows_v], F_vu, cfg.min_common_keypoints, cfg.reduction,
    ).reshape(free_u.size, free_v.size, S.M)
    return DM


def _plain_costs(S: _Views, points, tracks, w, free_w, cfg) -> tuple[np.ndarray, np.ndarray]:
    """(T, F) reprojection cost of the tracks' current points (T, N, 3) in view w's free
    instances (best relabelling), and (T, F) that relabelling."""
    rows_w = S.rows(free_w).reshape(-1)
    CM = reprojection_costs(points, S.kpR[w][rows_w], S.visR[w][rows_w], S.K[w], S.T_cw[w],
                            cfg.min_common_keypoints, cfg.reduction
                            ).reshape(len(points), free_w.size, S.M)
    if S.cue is not None:
        CM[~S.cue.agree(S.cue.tracks(tracks), w, free_w)] = np.inf
    elem_w = np.argmin(CM, axis=2)
    return np.take_along_axis(CM, elem_w[..., None], axis=2)[..., 0], elem_w


def _retriangulated_costs(S: _Views, tracks, new, seed_views, w, free_w, join_thr, cfg
                          ) -> tuple[np.ndarray, np.ndarray]:
    """(T, F) cost of each new track re-triangulated with each free instance of view w
    (inf where pruned), and (T, F) the chosen relabelling."""
    Q, n_seen = track_normals([track_rows(tracks[t], S.M) for t in new], S.normals, S.visR,
                              S.N)
    # Only (track, candidate) pairs that pass the cheap, depth-free, label-free epipolar
    # test on the seed members get the re-triangulated cost.
    t_idx, f_idx = np.nonzero(epipolar_candidates(
        tracks, new, seed_views, w, free_w, S.centres, S.radii, S.K, S.T_cw, join_thr))
    rows_all = S.rows(free_w[f_idx])  # (P, M)
    agree = None
    if S.cue is not None:
        agree = S.cue.agree(S.cue.tracks([tracks[t] for t in new]), w, free_w)[t_idx, f_idx]
    rows_p = _candidate_rows(S, Q, n_seen, t_idx, rows_all, agree, w, cfg)
    err, ok = retriangulated_errors(
        Q[t_idx, None], n_seen[t_idx, None], S.kpR[w][rows_p], S.visR[w][rows_p],
        S.normals(w, rows_p), S.K[w], S.T_cw[w])
    CP = reduce_errors(err, ok, cfg.reduction, cfg.min_common_keypoints)  # (P, k)
    if agree is not None:
        CP[~np.take_along_axis(agree, rows_p % S.M, axis=1)] = np.inf
    C = np.full((len(new), free_w.size), np.inf)
    elem_w = np.zeros((len(new), free_w.size), dtype=np.int64)
    if len(t_idx):
        best = np.argmin(CP, axis=1)
        C[t_idx, f_idx] = CP[np.arange(len(t_idx)), best]
        elem_w[t_idx, f_idx] = rows_p[np.arange(len(t_idx)), best] % S.M
    return C, elem_w


def _candidate_rows(S: _Views, Q, n_seen, t_idx, rows_all, agree, w, cfg) -> np.ndarray:
    """(P, k) the relabellings of each (track, candidate) pair worth the re-triangulated
    cost: the elements the orientation cue lets through where they are at most
    ``candidate_elements`` (with ``orientation_nearest``, the one nearest element), else the
    ``candidate_elements`` whose keypoints best fit the track's current points by plain
    reprojection (a poorly known depth shifts the pattern, it does not change which element
    fits it)."""
    P, M = rows_all.shape
    k = cfg.candidate_elements
    if M <= k:
        return rows_all
    key = np.zeros((P, M)) if agree is None else np.where(agree, 0.0, np.inf)
    need = np.ones(P, bool) if agree is None else agree.sum(axis=1) > k
    if need.any():
        X = solve3x3(Q[..., :3, :3], -Q[..., :3, 3])  # (T, N, 3) current points
        X[n_seen < 2] = np.nan
        few = slice(None, None, max(1, S.N // 32))  # 32 keypoints rank elements
        rows_n = rows_all[need]
        plain = paired_reprojection(
            X[t_idx[need]][:, few], S.kpR[w][rows_n][..., few, :],
            S.visR[w][rows_n][..., few], S.K[w], S.T_cw[w], cfg)
        # An undefined plain cost (too few of the 32 keypoints seen by the track's points)
        # ranks after the defined ones but before every element the cue rules out: an
        # agreeing element must not be cut because its cheap cost could not be computed.
        big = np.finfo(float).max
        key[need] = np.where(np.isinf(key[need]), np.inf,
                             np.nan_to_num(plain, nan=big, posinf=big))
    if agree is not None:
        k = min(k, max(1, int(agree.sum(axis=1).max(initial=1))))
    top = np.argsort(key, axis=1, kind="stable")[:, :k]
    return np.take_along_axis(rows_all, top, axis=1)


def _orientation_cue(orientations, element_rotations, M: int, kps, cfg: MatchingConfig
                     ) -> OrientationCue | None:
    """The orientation cue of one call (None: no orientations or no gate)."""
    if orientations is None or cfg.orientation_gate_deg is None:
        return None
    if len(orientations) != len(kps):
        raise ValueError(f"orientations: expected {len(kps)} views, got {len(orientations)}")
    for v, (R, kp) in enumerate(zip(orientations, kps)):
        if np.shape(R) != (len(kp), 3, 3):
            raise ValueError(f"orientations[{v}]: expected shape ({len(kp)}, 3, 3), got "
                             f"{np.shape(R)}")
    G = np.eye(3)[None] if element_rotations is None else np.asarray(element_rotations)
    if G.shape != (M, 3, 3):
        raise ValueError(f"element_rotations: expected shape ({M}, 3, 3) (one per "
                         f"relabelling), got {G.shape}")
    return OrientationCue(orientations, G, cfg.orientation_gate_deg, cfg.orientation_nearest,
                          cfg.orientation_veto)


class MultiViewMatcher:
    """Callable wrapper holding a :class:`MatchingConfig` (what the pipeline instantiates)."""

    def __init__(self, config: MatchingConfig | None = None) -> None:
        self.config = config or MatchingConfig()

    def __call__(self, keypoints, visible, K, T_cam_world, relabelings=None,
                 orientations=None, element_rotations=None) -> MatchResult:
        return match_instances(keypoints, visible, K, T_cam_world, self.config, relabelings,
                               orientations, element_rotations)

    match = __call__
