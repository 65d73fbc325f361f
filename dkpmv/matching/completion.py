"""Completing tracks in the views where the detector missed their object.

A track seen in two or more views fixes where its object is in 3D, so in a view with no
detection of it the object's projection is known. :func:`propose_completions` places a
box there (the model keypoints at a rough pose fitted to the track's triangulated points,
:func:`rough_track_pose`); the caller drops the boxes a detection already covers, predicts
keypoints in the others and :func:`verify_completions` keeps those whose keypoints the
track's 3D points explain, by the matcher's join rule (the reprojection error of the
track's points, reduced by the matcher's statistic, under the best symmetry relabelling,
below the join gate). A missed detection of a visible part is recovered this way; a box
on a part hidden in that view finds its occluder's keypoints, which the track's points do
not fit.

Units and frames: world mm, ``T_cam_world`` (V, 4, 4), image px (integer pixel centres).
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass

import numpy as np

from dkpmv.geometry.camera import project_world_points
from dkpmv.geometry.epipolar import sampson_distance
from dkpmv.geometry.transforms import transform_points
from dkpmv.geometry.umeyama import umeyama
from dkpmv.matching.config import Track
from dkpmv.matching.costs import reduce_errors
from dkpmv.matching.relabel import check_relabelings, relabel

__all__ = ["Completion", "propose_boxes", "propose_completions", "rough_track_pose",
           "seed_pair_costs", "verify_completions"]


@dataclass(frozen=True)
class Completion:
    """A box proposed for track ``track`` in view ``view``.

    Fields: track (index into the match result's tracks); view; box_xyxy (4,) image px,
    clipped to the image.
    """

    track: int
    view: int
    box_xyxy: np.ndarray


def rough_track_pose(points_3d: np.ndarray, model_points: np.ndarray, rounds: int = 10,
                     min_points: int = 4) -> np.ndarray | None:
    """T_world_obj (4, 4) aligning the model keypoints to a track's triangulated points.

    Args:
        points_3d: (N, 3) the track's keypoints, world mm, NaN where unknown (in the
            labelling of the track's first seed view, i.e. the model keypoints under one
            symmetry element: any element gives the same box).
        model_points: (N, 3) model keypoints, object frame, mm.
        rounds: at most this many trimmed refits against triangulated outliers of bad
            keypoints: the first keeps the better half of the points, the others those
            within 3x the median residual, until the kept set no longer changes (two
            3x-median rounds from the all-points fit left ~0.5 % of poses with 20 % gross
            outliers pulled off; this, 1 in 10^4).
        min_points: fewer finite points give None.
    """
    P = np.asarray(points_3d, dtype=np.float64)
    M = np.asarray(model_points, dtype=np.float64)
    if P.shape != M.shape or P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"points_3d, model_points: expected equal (N, 3) shapes, got "
                         f"{P.shape} and {M.shape}")
    ok = np.all(np.isfinite(P), axis=1)
    if ok.sum() < max(min_points, 3):
        return None
    src, dst = M[ok], P[ok]
    w = np.ones(len(src))
    T = umeyama(src, dst, w)
    for k in range(rounds):
        r = np.linalg.norm(transform_points(T, src) - dst, axis=1)
        factor = 1.0 if k == 0 else 3.0
        kept = (r <= max(factor * float(np.median(r)), 1e-9)).astype(np.float64)
        if kept.sum() < 3 or np.array_equal(kept, w):
            break
        w = kept
        T = umeyama(src, dst, w)
    return T


def propose_boxes(T_world_obj: np.ndarray, skip: Sequence[Collection[int]],
                  model_points: np.ndarray, K: np.ndarray, T_cam_world: np.ndarray,
                  image_sizes: np.ndarray, min_inside: float = 0.5) -> list[Completion]:
    """Boxes of the model keypoints' projections at P poses, in every view but the skipped.

    Args:
        T_world_obj: (P, 4, 4) object poses, world mm (rows with NaN: skipped).
        skip: per pose, the views to leave out (those that already see it).
        model_points: (N, 3) model keypoints, object frame, mm.
        K: (V, 3, 3); T_cam_world: (V, 4, 4) world -> camera.
        image_sizes: (V, 2) (W, H) px of the views.
        min_inside: the fraction of the projected box that must lie inside the image
            (and every keypoint in front of the camera).

    Returns:
        one :class:`Completion` per (pose, view) proposed, by pose then view; its
        ``track`` is the pose's index.
    """
    T = np.asarray(T_world_obj, dtype=np.float64).reshape(-1, 4, 4)
    if len(skip) != len(T):
        raise ValueError(f"skip: expected one collection of views per pose ({len(T)}), "
                         f"got {len(skip)}")
    sizes = np.asarray(image_sizes, dtype=np.float64).reshape(-1, 2)
    V = len(sizes)
    if np.asarray(K).shape[0] != V:
        raise ValueError(f"image_sizes, K: expected {V} views each, got {V} and "
                         f"{np.asarray(K).shape[0]}")
    lo, hi = np.full((V, 2), -0.5), sizes - 0.5
    out: list[Completion] = []
    for p in np.flatnonzero(np.all(np.isfinite(T), axis=(1, 2))):
        uv, z = project_world_points(transform_points(T[p], model_points), K,
                                     T_cam_world)                          # (V, N, 2), (V, N)
        in_front = np.all(z > 0, axis=1)
        box = np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1)  # NaN behind
        clipped = np.concatenate([np.clip(box[:, :2], lo, hi), np.clip(box[:, 2:], lo, hi)],
                                 axis=1)
        area = np.prod(box[:, 2:] - box[:, :2], axis=1)
        inside = np.prod(np.clip(clipped[:, 2:] - clipped[:, :2], 0, None), axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            ok = in_front & (area > 0) & (inside / area >= min_inside)
        out.extend(Completion(track=int(p), view=int(v), box_xyxy=clipped[v].copy())
                   for v in np.flatnonzero(ok) if v not in skip[p])
    return out


def propose_completions(tracks: Sequence[Track], model_points: np.ndarray, K: np.ndarray,
                        T_cam_world: np.ndarray, image_sizes: np.ndarray,
                        min_inside: float = 0.5) -> list[Completion]:
    """Boxes for the tracks' objects in the views where a track has no member.

    Args:
        tracks: the matcher's tracks (``points_3d`` set; fewer than two members: skipped).
        model_points: (N, 3) model keypoints, object frame, mm.
        K: (V, 3, 3); T_cam_world: (V, 4, 4) world -> camera.
        image_sizes: (V, 2) (W, H) px of the views.
        min_inside: the fraction of the projected box that must lie inside the image.

    Returns:
        one :class:`Completion` per (track, view) proposed, by track then view.
    """
    poses = np.full((len(tracks), 4, 4), np.nan)
    for t, track in enumerate(tracks):
        if len(track.members) >= 2 and track.points_3d is not None:
            T_world_obj = rough_track_pose(track.points_3d, model_points)
            if T_world_obj is not None:
                poses[t] = T_world_obj
    return propose_boxes(poses, [set(t.members) for t in tracks], model_points, K,
                         T_cam_world, image_sizes, min_inside)


def seed_pair_costs(kp_seed: np.ndarray, vis_seed: np.ndarray, kp_cand: np.ndarray,
                    vis_cand: np.ndarray, F_cand_seed: np.ndarray,
                    relabelings: np.ndarray | None, statistic: str | float = "median",
                    min_common: int = 1, allowed: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The seed cost of F (single-view seed, proposed box) pairs of two views.

    The matcher's seed rule for a pair of detections: the Sampson distance of the
    candidate's keypoints to the seed's epipolar lines, reduced by the matcher's
    statistic, under the best symmetry relabelling of the candidate.

    Args:
        kp_seed, kp_cand: (F, N, 2) px; vis_seed, vis_cand: (F, N).
        F_cand_seed: (3, 3), or (F, 3, 3) one per pair, fundamental matrices with
            x_cand^T F x_seed = 0.
        relabelings: (M, N) the matcher's relabellings (-1 = no partner) or None.
        statistic, min_common: the matcher's reduction and its minimum keypoint count.
        allowed: optional (F, M) bool, the relabellings each pair may take (the matcher's
            orientation cue, :func:`~dkpmv.matching.orientation.orientation_agreement`);
            the others cost inf.

    Returns:
        (cost (F,) px, inf where too few keypoints are shared or no relabelling is
        allowed; row (F,) the relabelling that maps the candidate onto the seed's
        labelling).
    """
    ks, kc = np.asarray(kp_seed, np.float64), np.asarray(kp_cand, np.float64)
    vs, vc = np.asarray(vis_seed, bool), np.asarray(vis_cand, bool)
    F, N = vs.shape
    if ks.shape != (F, N, 2) or kc.shape != (F, N, 2) or vc.shape != (F, N):
        raise ValueError(f"kp_seed, vis_seed, kp_cand, vis_cand: expected ({F}, {N}, 2), "
                         f"({F}, {N}), ({F}, {N}, 2), ({F}, {N}); got {ks.shape}, "
                         f"{vs.shape}, {kc.shape}, {vc.shape}")
    kc_r, vc_r = _every_relabelling(kc, vc, relabelings)                   # (F, M, N, ...)
    Fm = np.asarray(F_cand_seed, np.float64)
    if Fm.shape not in ((3, 3), (F, 3, 3)):
        raise ValueError(f"F_cand_seed: expected (3, 3) or ({F}, 3, 3), got {Fm.shape}")
    xs = np.broadcast_to(np.where(vs[..., None], ks, 0.0)[:, None], kc_r.shape)
    xc = np.where(vc_r[..., None], kc_r, 0.0)
    d = sampson_distance(Fm.reshape(-1, 1, 3, 3), xs, xc)                  # (F, M, N)
    cost = reduce_errors(d, vs[:, None] & vc_r, statistic, min_common)     # (F, M)
    if allowed is not None:
        if np.shape(allowed) != cost.shape:
            raise ValueError(f"allowed: expected shape {cost.shape}, got {np.shape(allowed)}")
        cost = np.where(allowed, cost, np.inf)
    return _best_relabelling(cost)


def verify_completions(points_3d: np.ndarray, keypoints: np.ndarray, visible: np.ndarray,
                       K_w: np.ndarray, T_w: np.ndarray, relabelings: np.ndarray | None,
                       statistic: str | float = "median", min_common: int = 1
                       ) -> tuple[np.ndarray, np.ndarray]:
    """The join cost of F proposed boxes of one view, each against its own track.

    Args:
        points_3d: (F, N, 3) each proposal's track points, world mm (NaN: unknown).
        keypoints: (F, N, 2) keypoints predicted in the proposals' boxes, px; visible (F, N).
        K_w: (3, 3); T_w: (4, 4) world -> camera of the view.
        relabelings: (M, N) the matcher's symmetry relabellings (row m maps the candidate's
            keypoints onto the track's labelling: its keypoint n is keypoint
            ``relabelings[m, n]``, -1 = no partner), or None (identity only).
        statistic, min_common: the matcher's reduction and its minimum keypoint count.

    Returns:
        (cost (F,) px, inf where too few keypoints are shared; row (F,) the relabelling
        that gives it).
    """
    X = np.asarray(points_3d, dtype=np.float64)
    kp = np.asarray(keypoints, dtype=np.float64)
    vis = np.asarray(visible, dtype=bool)
    F, N = vis.shape
    if X.shape != (F, N, 3) or kp.shape != (F, N, 2):
        raise ValueError(f"points_3d, keypoints, visible: expected ({F}, {N}, 3), "
                         f"({F}, {N}, 2), ({F}, {N}); got {X.shape}, {kp.shape}, {vis.shape}")
    kp_r, vis_r = _every_relabelling(kp, vis, relabelings)                 # (F, M, N, ...)
    uv, z = project_world_points(X, K_w[None], T_w[None])                  # (F, 1, N, ...)
    uv, z = uv[:, 0], z[:, 0]
    known = np.all(np.isfinite(uv), axis=-1) & (z > 0)                     # (F, N)
    err = np.linalg.norm(uv[:, None] - kp_r, axis=-1)                      # (F, M, N)
    cost = reduce_errors(err, known[:, None] & vis_r, statistic, min_common)   # (F, M)
    return _best_relabelling(cost)


def _every_relabelling(kp: np.ndarray, vis: np.ndarray, relabelings: np.ndarray | None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """(F, M, N, 2) and (F, M, N): each of F keypoint sets under each relabelling (the
    matcher's :func:`~dkpmv.matching.relabel.relabel`, unflattened)."""
    F, N = vis.shape
    perm = check_relabelings(relabelings, N)
    kp_r, vis_r = relabel(kp, vis, perm, None)
    return kp_r.reshape(F, len(perm), N, 2), vis_r.reshape(F, len(perm), N)


def _best_relabelling(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F,) the lowest of each row of ``cost`` (F, M) and (F,) its relabelling."""
    best = np.argmin(cost, axis=1)
    return cost[np.arange(len(cost)), best], best
