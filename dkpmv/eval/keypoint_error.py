"""Symmetry-aware 2D keypoint error of the keypoint source on test scenes.

For a detection whose ground-truth instance is known (``detector=gt``), the error of a
predicted keypoint is its image distance to the projection of the same model keypoint
under the instance's ground-truth pose, taken for the symmetry element that fits the
detection best (the labels of a SAT network are defined only up to the object's group).
This is the quantity the training reports as ``sym_err_img_px`` on validation crops, here
measured on the evaluation's own views, in full-image pixels.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dkpmv.geometry.camera import project_points

__all__ = ["keypoint_error_summary", "symmetric_keypoint_errors"]


def symmetric_keypoint_errors(
    keypoints: Sequence[np.ndarray],
    visible: Sequence[np.ndarray],
    gt_ids: Sequence[np.ndarray],
    K: np.ndarray,
    T_cam_world: np.ndarray,
    T_world_obj: np.ndarray,
    keypoints_3d: np.ndarray,
    symmetries: np.ndarray | None = None,
) -> np.ndarray:
    """Per-keypoint image errors (px) of every detection with a ground-truth instance.

    Args:
        keypoints: per view v, (I_v, N, 2) predicted image pixels.
        visible: per view, (I_v, N) bool: which predictions the source calls visible
            (only those are scored).
        gt_ids: per view, (I_v,) int ground-truth instance index into ``T_world_obj``
            (-1: none; such detections are skipped).
        K: (V, 3, 3) intrinsics; T_cam_world: (V, 4, 4) extrinsics (mm).
        T_world_obj: (G, 4, 4) ground-truth poses (mm).
        keypoints_3d: (N, 3) model keypoints (mm), in the order of the predictions.
        symmetries: (M, 4, 4) the object's group (identity included), or None (identity).

    Returns:
        (E,) float64 errors in image pixels, over all scored keypoints of all views.
    """
    P = np.asarray(keypoints_3d, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"keypoints_3d: expected shape (N, 3), got {P.shape}")
    G = np.eye(4)[None] if symmetries is None else np.asarray(symmetries, dtype=np.float64)
    if G.ndim != 3 or G.shape[1:] != (4, 4):
        raise ValueError(f"symmetries: expected shape (M, 4, 4), got {G.shape}")
    if not (len(keypoints) == len(visible) == len(gt_ids) == len(K) == len(T_cam_world)):
        raise ValueError("keypoints, visible, gt_ids, K, T_cam_world: expected one entry "
                         f"per view, got {len(keypoints)}, {len(visible)}, {len(gt_ids)}, "
                         f"{len(K)}, {len(T_cam_world)}")
    P_sym = np.einsum("mij,nj->mni", G[:, :3, :3], P) + G[:, None, :3, 3]  # (M, N, 3)
    out: list[np.ndarray] = []
    for v in range(len(keypoints)):
        ids = np.asarray(gt_ids[v], dtype=np.int64)
        keep = ids >= 0
        if not np.any(keep):
            continue
        uv_pred = np.asarray(keypoints[v], dtype=np.float64)[keep]  # (I, N, 2)
        vis = np.asarray(visible[v], dtype=bool)[keep]
        T = np.asarray(T_cam_world[v], dtype=np.float64) @ np.asarray(T_world_obj)[ids[keep]]
        x_cam = (np.einsum("iab,mnb->imna", T[:, :3, :3], P_sym)
                 + T[:, None, None, :3, 3])  # (I, M, N, 3)
        uv_gt, _ = project_points(np.asarray(K[v], dtype=np.float64)[None, None], x_cam)
        err = np.linalg.norm(uv_gt - uv_pred[:, None], axis=-1)  # (I, M, N)
        masked = np.where(vis[:, None], err, np.nan)
        with np.errstate(invalid="ignore"):
            counts = vis.sum(axis=1)
            mean = np.nansum(masked, axis=2) / np.maximum(counts, 1)[:, None]
        best = np.argmin(np.where(np.isfinite(mean), mean, np.inf), axis=1)  # (I,)
        chosen = err[np.arange(len(best)), best]  # (I, N)
        out.append(chosen[vis & np.isfinite(chosen)])
    return np.concatenate(out) if out else np.zeros(0)


def keypoint_error_summary(errors: np.ndarray) -> dict[str, float]:
    """Median, 90th percentile and the share above 10 px of (E,) errors (NaN when empty)."""
    e = np.asarray(errors, dtype=np.float64)
    if e.size == 0:
        return {"median": float("nan"), "p90": float("nan"), "over_10px": float("nan"),
                "count": 0.0}
    return {"median": float(np.median(e)), "p90": float(np.percentile(e, 90)),
            "over_10px": float(np.mean(e > 10.0)), "count": float(e.size)}
