"""Fixing what the greedy, seed-pair-first track construction gets wrong: re-choosing
members' relabellings against the rest of their track (:func:`relabel_members`), ejecting
members that disagree with their track and offering unmatched detections to the tracks that
lack their view (:func:`repair_tracks`)."""

from __future__ import annotations

import numpy as np

from dkpmv.geometry.triangulation import solve3x3
from dkpmv.matching.config import Track
from dkpmv.matching.costs import (
    assign_pairs,
    epipolar_candidates,
    paired_reprojection,
    reduce_errors,
    retriangulated_errors,
)
from dkpmv.matching.tracks import track_normals, track_rows

__all__ = ["merge_fragments", "relabel_members", "repair_tracks"]


def relabel_members(tracks, M, kpR, visR, normals, K, T_cw, N, cfg, cue=None) -> None:
    """Re-choose every member's relabelling against the rest of its track (in place): the
    element whose keypoints best fit, by 2D reprojection error, the points triangulated
    from the track's other members. Seeds and joins chose it with one or two views and a
    1D (epipolar) or depth-free cue; with the whole track a wrong element stands out."""
    rows = [track_rows(t, M) for t in tracks]
    Q, n = track_normals(rows, normals, visR, N)
    for w in range(len(kpR)):
        a = np.array([k for k, r in enumerate(rows) if w in r], dtype=np.int64)
        if a.size == 0:
            continue
        own = np.array([rows[k][w] for k in a])
        Qo = Q[a] - normals(w, own)  # leave the member out
        no = n[a] - visR[w][own]
        X = solve3x3(Qo[..., :3, :3], -Qo[..., :3, 3])
        X[no < 2] = np.nan
        inst = own // M
        allowed = np.ones((len(a), M), dtype=bool)  # (P, M) relabellings worth a cost
        if cue is not None:  # each member against its track's other members' orientation
            R_ref = cue.tracks([tracks[int(k)] for k in a], skip=w)
            allowed = cue.agree(R_ref, w, inst, paired=True) | (np.arange(M) == (own % M)[:, None])
        # cost only the allowed relabellings (with the cue's nearest element: two of 28)
        k = int(allowed.sum(axis=1).max())
        elems = np.argsort(~allowed, axis=1, kind="stable")[:, :k]  # (P, k), allowed first
        cand = inst[:, None] * M + elems
        c = paired_reprojection(X, kpR[w][cand], visR[w][cand], K[w], T_cw[w], cfg,
                                msac_px=cfg.reprojection_threshold_px)
        cost = np.full((len(a), M), np.inf)
        np.put_along_axis(cost, elems, np.where(np.take_along_axis(allowed, elems, 1), c,
                                                np.inf), axis=1)
        best = np.argmin(cost, axis=1)
        rows_ = np.arange(len(a))
        current = cost[rows_, own % M]
        # Switch only for a clear improvement: a member with few keypoints left has noisy
        # costs, and its seed/join choice was made with the re-triangulated cost.
        keep = ~(cost[rows_, best] < 0.8 * current)
        best[keep] = (own % M)[keep]
        for k, e in zip(a, best):
            tracks[int(k)].relabeling[w] = int(e)


def merge_fragments(pairs, M, kpR, visR, normals, K, T_cw, N, join_thr, cfg, cue=None
                    ) -> list[Track]:
    """Two-member tracks that are one object seen by two disjoint view pairs (a split the
    seed-pair-first construction leaves when neither pair's detections joined the other's
    track, and the re-offer only offers detections to tracks of 3+ members): track b
    merges into a when each of b's members, under its best relabelling (the one the
    orientation ``cue`` agrees with, where one is given), re-triangulates with a's members
    under ``join_thr``. Returns the surviving tracks (merged in place)."""
    alive = list(pairs)
    out: list[Track] = []
    while alive:
        a = alive.pop(0)
        Q, n = track_normals([track_rows(a, M)], normals, visR, N)
        for b in list(alive):
            if set(a.members) & set(b.members):
                continue
            joins = {}
            for w, i in b.members.items():
                rows = i * M + np.arange(M)
                err, ok = retriangulated_errors(Q, n, kpR[w][rows], visR[w][rows],
                                                normals(w, rows), K[w], T_cw[w])
                cost = reduce_errors(err, ok, cfg.reduction, cfg.min_common_keypoints)  # (M,)
                if cue is not None:
                    cost[~cue.agree(cue.track(a)[None], w, np.array([i]))[0, 0]] = np.inf
                m = int(np.argmin(cost))
                if not cost[m] <= join_thr:
                    break
                joins[w] = (i, m, float(cost[m]))
            else:
                for w, (i, m, c) in joins.items():
                    a.members[w], a.relabeling[w], a.costs_px[w] = i, m, c
                alive.remove(b)
                Q, n = track_normals([track_rows(a, M)], normals, visR, N)
        out.append(a)
    return out


def repair_tracks(tracks, assignment, M, kpR, visR, normals, K, T_cw, N, join_thr, cfg, *,
                  centres, radii, cue=None) -> list[Track]:
    """Fix what the greedy, seed-pair-first construction gets wrong (in place on
    ``assignment``; returns the new track list):

    1. every member of a track with 3+ members is checked against the track's points
       (triangulated from all members, as a candidate is scored when it joins; the
       configured statistic); members above ``join_thr`` are ejected (a wrong seed: a
       neighbour on the same epipolar line of the closest view pair);
    2. tracks left with two members are dissolved, and every detection in no track is
       offered to every track that lacks its view (re-triangulated cost over all
       relabellings, one-to-one per view under ``join_thr``; only pairs that pass the
       epipolar test of :func:`~dkpmv.matching.costs.epipolar_candidates` on two of the
       track's members, with the instances' keypoint ``centres`` and ``radii``), so a
       fragment of an object joins the object's main track;
    3. a dissolved pair whose two detections found no track is restored, and restored
       pairs that are fragments of one object merge (:func:`merge_fragments`).

    Before 1, with symmetries, every member's relabelling in a track of 4+ members is
    re-chosen against the rest of its track (``relabel_rounds`` times, :func:`relabel_members`).
    With an orientation ``cue`` (:class:`~dkpmv.matching.orientation.OrientationCue`) the
    relabellings re-chosen are those that agree with the track's orientation; a join
    offered in 2 takes the agreeing element where there is one and is scored under every
    relabelling where there is none (``MatchingConfig.orientation_reoffer_veto`` false), so
    a detection the cue kept out of its object's track still joins it.
    """
    big = [t for t in tracks if len(t.members) >= 3]
    wide = [t for t in tracks if len(t.members) >= 4]  # 3+ views left out of one member
    if wide and M > 1:
        for _ in range(cfg.relabel_rounds):
            relabel_members(wide, M, kpR, visR, normals, K, T_cw, N, cfg, cue)
    if big:
        member_rows = [track_rows(t, M) for t in big]
        Q, n = track_normals(member_rows, normals, visR, N)
        X = solve3x3(Q[..., :3, :3], -Q[..., :3, 3])  # (T, N, 3) from every member
        X[n < 2] = np.nan
        for w in range(len(assignment)):  # one batch per view: its members of all tracks
            a = np.array([k for k, r in enumerate(member_rows) if w in r], dtype=np.int64)
            if a.size == 0:
                continue
            rows = np.array([member_rows[k][w] for k in a])
            err = paired_reprojection(X[a], kpR[w][rows][:, None], visR[w][rows][:, None],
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
        member_rows = [track_rows(tracks[k], M) for k in open_t]
        Q, n_seen = track_normals(member_rows, normals, visR, N)
        # the re-triangulated cost only where the cheap epipolar test on two of the
        # track's members lets the detection through
        t_idx, f_idx = np.nonzero(epipolar_candidates(
            tracks, open_t, None, w, free_w, centres, radii, K, T_cw, join_thr,
            member_views=[sorted(tracks[k].members)[:2] for k in open_t]))
        rows_w = free_w[f_idx, None] * M + np.arange(M)  # (P, M)
        err, ok = retriangulated_errors(Q[t_idx, None], n_seen[t_idx, None], kpR[w][rows_w],
                                         visR[w][rows_w], normals(w, rows_w), K[w], T_cw[w])
        CM = np.full((len(open_t), free_w.size, M), np.inf)  # (T, F, M)
        CM[t_idx, f_idx] = reduce_errors(err, ok, cfg.reduction, cfg.min_common_keypoints)
        if cue is not None:  # without the re-offer veto: the agreeing element, else any
            CM[~cue.agree(cue.tracks([tracks[k] for k in open_t]), w, free_w,
                          veto=cue.veto and cfg.orientation_reoffer_veto)] = np.inf
        elem = np.argmin(CM, axis=2)
        C = np.take_along_axis(CM, elem[..., None], axis=2)[..., 0]
        for a, c in assign_pairs(C, join_thr, cfg.assignment):
            t = tracks[open_t[int(a)]]
            inst = int(free_w[c])
            t.members[w] = inst
            t.relabeling[w] = int(elem[a, c])
            t.costs_px[w] = float(C[a, c])
            assignment[w][inst] = open_t[int(a)]
    restored = [t for t in pairs if all(assignment[w][i] < 0 for w, i in t.members.items())]
    tracks += merge_fragments(restored, M, kpR, visR, normals, K, T_cw, N, join_thr, cfg, cue)
    # Renumber: the assignment is the tracks' membership.
    for a in assignment:
        a[:] = -1
    for k, t in enumerate(tracks):
        for w, i in t.members.items():
            assignment[w][i] = k
    return tracks
