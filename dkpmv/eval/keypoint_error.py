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
from dataclasses import dataclass

import numpy as np

from dkpmv.pose.symmetry import check_symmetries, project_symmetric_points

__all__ = ["DetectionKeypointErrors", "detection_keypoint_errors", "keypoint_error_summary",
           "symmetric_keypoint_errors"]


@dataclass(frozen=True)
class DetectionKeypointErrors:
    """Symmetry-aware keypoint errors of I detections (one image pixel frame per detection).

    Attributes:
        errors: (I, N) float64 image-pixel distance of each prediction to its label under
            the chosen symmetry element; NaN where not scored (prediction not visible, or
            the label behind the camera).
        element: (I,) int64 index into the symmetry group of the element chosen per
            detection (the one with the smallest mean error over its scored keypoints;
            0, the identity, when nothing is scored).
        labels: (I, N, 2) float64 image pixels of the model keypoints projected under
            ``T_cam_obj @ symmetries[element]`` (NaN behind the camera).
    """

    errors: np.ndarray
    element: np.ndarray
    labels: np.ndarray

    def scored(self) -> np.ndarray:
        """(E,) the finite errors, detection-major: what :func:`symmetric_keypoint_errors`
        returns."""
        return self.errors[np.isfinite(self.errors)]


def _check_model(keypoints_3d: np.ndarray, symmetries: np.ndarray | None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) keypoints and (M, 4, 4) group (identity when None) as float64, shape-checked."""
    P = np.asarray(keypoints_3d, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"keypoints_3d: expected shape (N, 3), got {P.shape}")
    return P, check_symmetries(symmetries, default_identity=True)


def detection_keypoint_errors(
    keypoints: np.ndarray,
    visible: np.ndarray,
    T_cam_obj: np.ndarray,
    K: np.ndarray,
    keypoints_3d: np.ndarray,
    symmetries: np.ndarray | None = None,
) -> DetectionKeypointErrors:
    """Per-detection symmetry-aware errors, the chosen element and its label pixels.

    Args:
        keypoints: (I, N, 2) predicted image pixels.
        visible: (I, N) bool: which predictions the source calls visible (only those are
            scored and take part in choosing the element).
        T_cam_obj: (I, 4, 4) ground-truth pose of each detection's instance in its camera
            (``T_cam_world[v] @ T_world_obj[g]``), mm.
        K: (3, 3) intrinsics shared by all detections, or (I, 3, 3) one per detection.
        keypoints_3d: (N, 3) model keypoints (mm), in the order of the predictions.
        symmetries: (M, 4, 4) the object's group (identity included), or None (identity).

    Returns:
        :class:`DetectionKeypointErrors` with (I, N) errors, (I,) elements, (I, N, 2) labels.
    """
    P, G = _check_model(keypoints_3d, symmetries)
    uv_pred = np.asarray(keypoints, dtype=np.float64)
    vis = np.asarray(visible, dtype=bool)
    T = np.asarray(T_cam_obj, dtype=np.float64)
    I, N = len(T), len(P)
    if uv_pred.shape != (I, N, 2) or vis.shape != (I, N) or T.shape != (I, 4, 4):
        raise ValueError(f"keypoints, visible, T_cam_obj: expected shapes ({I}, {N}, 2), "
                         f"({I}, {N}), ({I}, 4, 4), got {uv_pred.shape}, {vis.shape}, {T.shape}")
    K = np.asarray(K, dtype=np.float64)
    K = np.broadcast_to(K, (I, 3, 3)) if K.shape == (3, 3) else K
    if K.shape != (I, 3, 3):
        raise ValueError(f"K: expected shape (3, 3) or ({I}, 3, 3), got {K.shape}")
    uv_gt, _ = project_symmetric_points(P, G, T, K)  # (I, M, N, 2)
    err = np.linalg.norm(uv_gt - uv_pred[:, None], axis=-1)  # (I, M, N)
    masked = np.where(vis[:, None], err, np.nan)
    with np.errstate(invalid="ignore"):
        counts = vis.sum(axis=1)
        mean = np.nansum(masked, axis=2) / np.maximum(counts, 1)[:, None]
    best = np.argmin(np.where(np.isfinite(mean), mean, np.inf), axis=1)  # (I,)
    rows = np.arange(I)
    chosen = np.where(vis, err[rows, best], np.nan)  # (I, N)
    return DetectionKeypointErrors(errors=chosen, element=best.astype(np.int64),
                                   labels=uv_gt[rows, best])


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

    The flat form of :func:`detection_keypoint_errors`, over the views of a scene.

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
    P, G = _check_model(keypoints_3d, symmetries)
    if not (len(keypoints) == len(visible) == len(gt_ids) == len(K) == len(T_cam_world)):
        raise ValueError("keypoints, visible, gt_ids, K, T_cam_world: expected one entry "
                         f"per view, got {len(keypoints)}, {len(visible)}, {len(gt_ids)}, "
                         f"{len(K)}, {len(T_cam_world)}")
    out: list[np.ndarray] = []
    for v in range(len(keypoints)):
        ids = np.asarray(gt_ids[v], dtype=np.int64)
        keep = ids >= 0
        if not np.any(keep):
            continue
        T = np.asarray(T_cam_world[v], dtype=np.float64) @ np.asarray(T_world_obj)[ids[keep]]
        res = detection_keypoint_errors(np.asarray(keypoints[v])[keep],
                                        np.asarray(visible[v], dtype=bool)[keep], T, K[v], P, G)
        out.append(res.scored())
    return np.concatenate(out) if out else np.zeros(0)


def keypoint_error_summary(errors: np.ndarray) -> dict[str, float]:
    """Median, 90th percentile and the share above 10 px of (E,) errors (NaN when empty)."""
    e = np.asarray(errors, dtype=np.float64)
    if e.size == 0:
        return {"median": float("nan"), "p90": float("nan"), "over_10px": float("nan"),
                "count": 0.0}
    return {"median": float(np.median(e)), "p90": float(np.percentile(e, 90)),
            "over_10px": float(np.mean(e > 10.0)), "count": float(e.size)}
