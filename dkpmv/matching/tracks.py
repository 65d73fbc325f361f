"""Tracks' 3D points: the members of each track (one row of the per-view relabelled
keypoint arrays per member) and their multi-view DLT
(:mod:`dkpmv.geometry.triangulation`), batched over tracks."""

from __future__ import annotations

import numpy as np

from dkpmv.geometry.triangulation import dlt_normal_matrices, solve_normal_equations
from dkpmv.matching.config import Track

__all__ = ["triangulate_tracks", "track_rows", "track_normals", "triangulate_members",
           "triangulate_full"]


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
    Q = sum(dlt_normal_matrices(K[w], T_cam_world[w], kp[:, w], vis[:, w])
            for w in range(kp.shape[1]))
    X = solve_normal_equations(Q)
    n_views = vis.sum(axis=1)  # (T, N)
    with np.errstate(invalid="ignore"):
        z = np.einsum("wj,tnj->tnw", T_cam_world[:, 2, :3], X) + T_cam_world[:, 2, 3]
    behind = np.any((z <= 0) & np.moveaxis(vis, 1, 2), axis=-1)
    bad = (n_views < 2) | behind | ~np.all(np.isfinite(X), axis=-1)
    X[bad] = np.nan
    return X


def track_rows(track: Track, M: int) -> dict[int, int]:
    """View -> row ``instance * M + relabelling`` of a track's members in the per-view
    relabelled arrays of :func:`match_instances`."""
    return {w: i * M + track.relabeling[w] for w, i in track.members.items()}


def track_normals(member_rows, normals, viss, N) -> tuple[np.ndarray, np.ndarray]:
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


def _triangulate_gathered(members, N, K, T_cw) -> np.ndarray:
    """(T, N, 3) DLT points of tracks whose members are given as ``members[t]``, a
    ``{view: (kp, vis)}`` dict of each member's (N, 2) pixels and (N,) bool visibility;
    stacked over the W views any track uses (NaN pixels elsewhere) for
    :func:`triangulate_tracks`."""
    views = sorted({w for m in members for w in m})
    kp = np.full((len(members), len(views), N, 2), np.nan)
    vis = np.zeros((len(members), len(views), N), dtype=bool)
    for a, m in enumerate(members):
        for b, w in enumerate(views):
            if w in m:
                kp[a, b], vis[a, b] = m[w]
    return triangulate_tracks(kp, vis, K[views], T_cw[views])


def triangulate_members(member_rows, kps, viss, K, T_cw, N) -> np.ndarray:
    """(T, N, 3) DLT points of tracks' members ({view: row} each) over the W views any of
    them uses; ``kps``/``viss`` per view (rows, N, 2) and (rows, N)."""
    return _triangulate_gathered(
        [{w: (np.where(viss[w][row][:, None], kps[w][row], np.nan), viss[w][row])
          for w, row in r.items()} for r in member_rows],
        N, K, T_cw)


def _relabelled_member(kp, vis, idx):
    """One member's (N, 2) pixels and (N,) visibility re-indexed by ``idx`` (N,) (its
    relabelling's row of ``perm``; -1, no partner: invisible)."""
    j = np.maximum(idx, 0)
    return kp[j], vis[j] & (idx >= 0)


def triangulate_full(tracks, kps, viss, perm, K, T_cw) -> np.ndarray:
    """(T, N, 3) DLT points of every track from all N keypoints of its members, each
    member re-indexed by its relabelling ``perm[relabeling]`` (invisible without a
    partner)."""
    return _triangulate_gathered(
        [{w: _relabelled_member(kps[w][i], viss[w][i], perm[t.relabeling[w]])
          for w, i in t.members.items()} for t in tracks],
        perm.shape[1], K, T_cw)
