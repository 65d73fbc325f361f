"""Pose-error metrics (pure NumPy/SciPy): rotation/translation error, ADD, ADD-S and recalls.

Conventions:
- Poses are rigid 4x4 transforms ``T_frame_obj`` (any common frame: world or camera), mm.
- Estimated and ground-truth poses broadcast against each other over their leading dims:
  ``T_est (*, 4, 4)`` and ``T_gt (*, 4, 4)`` give errors of the broadcast shape ``(*,)``.
  ``T_est[:, None]`` against ``T_gt[None]`` gives the (E, G) matrix used for matching.
- Symmetries ``S`` (M, 4, 4) act in the object frame (BOP form): ``T_gt @ S`` is a pose
  equivalent to ``T_gt``. They should include the identity (``ObjectModel.symmetry_transforms``
  does); when ``symmetries`` is None only the identity is used. A symmetric error is the
  minimum over the symmetry-equivalent ground truths ``T_gt @ S``.
- The (max_rot, max_trans) criterion is evaluated jointly per symmetry: a pose is correct
  when ONE equivalent ground truth is within both thresholds (not the rotation minimum of one
  S combined with the translation minimum of another).
- Thresholds are strict: an error counts as correct when ``error < threshold``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from dkpmv.geometry.transforms import check_transforms, invert_transform
from dkpmv.pose.symmetry import check_symmetries

__all__ = [
    "rotation_translation_errors",
    "rotation_error_deg",
    "translation_error_mm",
    "rt_normalized_error",
    "add_error",
    "adds_error",
    "recall_rt",
    "recall_add",
    "symmetric_add_error",
    "PoseErrors",
    "pose_errors",
    "ADD_MODES",
]

ADD_MODES = ("add", "adds", "min_sym")
"""How the ADD criterion treats an object: plain ADD, ADD-S (nearest neighbour), or the
minimum ADD over the symmetry-equivalent ground truths (``min_sym``)."""

# Upper bound on elements of one (B, M, P) distance block for ADD over symmetries.
_CHUNK_ELEMENTS = 2_000_000


def _broadcast_poses(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    T_est = check_transforms(T_est, "T_est")
    T_gt = check_transforms(T_gt, "T_gt")
    try:
        shape = np.broadcast_shapes(T_est.shape[:-2], T_gt.shape[:-2])
    except ValueError as err:
        raise ValueError(
            f"T_est and T_gt: leading dims do not broadcast: {T_est.shape} vs {T_gt.shape}"
        ) from err
    return (
        np.broadcast_to(T_est, shape + (4, 4)),
        np.broadcast_to(T_gt, shape + (4, 4)),
    )


def _check_points(model_points: np.ndarray) -> np.ndarray:
    P = np.asarray(model_points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] == 0:
        raise ValueError(f"model_points: expected shape (P, 3) with P >= 1, got {P.shape}")
    return P


def rotation_translation_errors(
    T_est: np.ndarray, T_gt: np.ndarray, symmetries: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (deg) and translation (mm) errors against every equivalent ground truth.

    Args:
        T_est, T_gt: (*, 4, 4) poses, broadcast together.
        symmetries: (M, 4, 4) object-frame symmetries or None (identity).

    Returns:
        ``(rot_deg, trans_mm)``, each (*, M): the geodesic angle between R_est and
        R_gt R_S, and ||t_est - (R_gt t_S + t_gt)||.
    """
    T_est, T_gt = _broadcast_poses(T_est, T_gt)
    S = check_symmetries(symmetries, default_identity=True)
    R_rel = np.swapaxes(T_gt[..., :3, :3], -1, -2) @ T_est[..., :3, :3]  # R_gt^T R_est
    # trace((R_gt R_S)^T R_est) = trace(R_S^T R_rel) = sum_ij R_S[ij] R_rel[ij]
    trace = np.einsum("mij,...ij->...m", S[:, :3, :3], R_rel)
    rot = np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))
    t_gt_sym = np.einsum("...ij,mj->...mi", T_gt[..., :3, :3], S[:, :3, 3]) + T_gt[..., None, :3, 3]
    trans = np.linalg.norm(T_est[..., None, :3, 3] - t_gt_sym, axis=-1)
    return rot, trans


def rotation_error_deg(
    T_est: np.ndarray, T_gt: np.ndarray, symmetries: np.ndarray | None = None
) -> np.ndarray:
    """Rotation error (*,) in degrees, minimum over symmetries when given."""
    return rotation_translation_errors(T_est, T_gt, symmetries)[0].min(axis=-1)


def translation_error_mm(
    T_est: np.ndarray, T_gt: np.ndarray, symmetries: np.ndarray | None = None
) -> np.ndarray:
    """Translation error (*,) in mm, minimum over symmetries when given.

    Symmetries with an offset (a rotation axis not through the origin) move the equivalent
    ground truth's origin; without offsets this equals the plain error.
    """
    return rotation_translation_errors(T_est, T_gt, symmetries)[1].min(axis=-1)


def rt_normalized_error(
    T_est: np.ndarray,
    T_gt: np.ndarray,
    max_rot_deg: float,
    max_trans_mm: float,
    symmetries: np.ndarray | None = None,
) -> np.ndarray:
    """Joint (rotation, translation) error normalised by the thresholds, (*,).

    ``min_S max(rot_S / max_rot_deg, trans_S / max_trans_mm)``: below 1 exactly when one
    symmetry-equivalent ground truth is within both thresholds. Used as the ranking error
    of the greedy matching for the (mm, deg) criteria.
    """
    if max_rot_deg <= 0 or max_trans_mm <= 0:
        raise ValueError(
            f"max_rot_deg, max_trans_mm: expected > 0, got {max_rot_deg}, {max_trans_mm}"
        )
    rot, trans = rotation_translation_errors(T_est, T_gt, symmetries)
    return np.maximum(rot / max_rot_deg, trans / max_trans_mm).min(axis=-1)


def recall_rt(
    T_est: np.ndarray,
    T_gt: np.ndarray,
    max_rot_deg: float,
    max_trans_mm: float,
    symmetries: np.ndarray | None = None,
) -> np.ndarray:
    """Bool (*,): some equivalent ground truth is within ``max_trans_mm`` and ``max_rot_deg``."""
    return rt_normalized_error(T_est, T_gt, max_rot_deg, max_trans_mm, symmetries) < 1.0


def _relative_points(T_est: np.ndarray, T_gt: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Estimated model points expressed in the ground-truth object frame, (*, P, 3)."""
    T_rel = invert_transform(T_gt) @ T_est  # T_gtobj_estobj
    return np.einsum("...ij,pj->...pi", T_rel[..., :3, :3], P) + T_rel[..., None, :3, 3]


def add_error(T_est: np.ndarray, T_gt: np.ndarray, model_points: np.ndarray) -> np.ndarray:
    """ADD (*,), mm: mean distance between corresponding model points under both poses."""
    P = _check_points(model_points)
    T_est, T_gt = _broadcast_poses(T_est, T_gt)
    y = _relative_points(T_est, T_gt, P)
    return np.linalg.norm(y - P, axis=-1).mean(axis=-1)


def symmetric_add_error(
    T_est: np.ndarray,
    T_gt: np.ndarray,
    model_points: np.ndarray,
    symmetries: np.ndarray | None = None,
    max_error: float | None = None,
) -> np.ndarray:
    """ADD (*,), mm, minimised over the symmetry-equivalent ground truths ``T_gt @ S``.

    Computed in blocks so that (poses x symmetries x points) never exceeds a few million
    elements, whatever the number of discretised continuous symmetries.

    Args:
        max_error: optional bound (mm) for fast screening: by the triangle inequality ADD is
            at least the distance between the transformed model centroids, so pairs whose
            centroid distance (min over S) is already >= ``max_error`` get that lower bound
            instead of the exact value. Results below ``max_error`` are always exact, which
            is all a thresholded criterion needs (the (E, G) matrices of the evaluation).
    """
    P = _check_points(model_points)
    S = check_symmetries(symmetries, default_identity=True)
    T_est, T_gt = _broadcast_poses(T_est, T_gt)
    shape = T_est.shape[:-2]
    T_rel = (invert_transform(T_gt) @ T_est).reshape(-1, 4, 4)  # (B, 4, 4)
    c = P.mean(axis=0)
    yc = T_rel[:, :3, :3] @ c + T_rel[:, :3, 3]  # (B, 3) centroid of the estimate
    zc = S[:, :3, :3] @ c + S[:, :3, 3]  # (M, 3)
    lower = np.linalg.norm(yc[:, None] - zc[None], axis=-1).min(axis=1)
    out = lower.copy()
    todo = np.arange(len(lower)) if max_error is None else np.flatnonzero(lower < max_error)
    if todo.size:
        R, t = T_rel[todo, :3, :3], T_rel[todo, :3, 3]
        y = np.einsum("bij,pj->bpi", R, P) + t[:, None]  # (b, P, 3)
        z = np.einsum("mij,pj->mpi", S[:, :3, :3], P) + S[:, None, :3, 3]  # (M, P, 3) = S x
        step = max(1, _CHUNK_ELEMENTS // (S.shape[0] * P.shape[0]))
        for start in range(0, len(todo), step):
            blk = y[start : start + step]  # (b, P, 3)
            d = np.linalg.norm(blk[:, None] - z[None], axis=-1).mean(axis=-1)  # (b, M)
            out[todo[start : start + step]] = d.min(axis=1)
    return out.reshape(shape)


def adds_error(
    T_est: np.ndarray,
    T_gt: np.ndarray,
    model_points: np.ndarray,
    tree: cKDTree | None = None,
) -> np.ndarray:
    """ADD-S / ADI (*,), mm: mean distance from each estimated model point to the nearest
    ground-truth model point.

    Args:
        T_est, T_gt: (*, 4, 4) poses, broadcast together.
        model_points: (P, 3) model points, object frame, mm.
        tree: optional prebuilt ``cKDTree(model_points)`` to reuse across calls.
    """
    P = _check_points(model_points)
    T_est, T_gt = _broadcast_poses(T_est, T_gt)
    if tree is None:
        tree = cKDTree(P)
    y = _relative_points(T_est, T_gt, P)
    d, _ = tree.query(y.reshape(-1, 3), k=1)
    return d.reshape(y.shape[:-1]).mean(axis=-1)


def recall_add(
    T_est: np.ndarray,
    T_gt: np.ndarray,
    model_points: np.ndarray,
    diameter: float,
    threshold: float = 0.1,
    symmetries: np.ndarray | None = None,
    mode: str = "min_sym",
) -> np.ndarray:
    """Bool (*,): the ADD-type error is below ``threshold * diameter``.

    ``mode``: ``"add"`` (plain), ``"adds"`` (ADD-S) or ``"min_sym"`` (ADD minimised over
    ``symmetries``; equals plain ADD when ``symmetries`` is None).
    """
    if diameter <= 0:
        raise ValueError(f"diameter: expected > 0 mm, got {diameter}")
    if mode == "add":
        err = add_error(T_est, T_gt, model_points)
    elif mode == "adds":
        err = adds_error(T_est, T_gt, model_points)
    elif mode == "min_sym":
        err = symmetric_add_error(T_est, T_gt, model_points, symmetries)
    else:
        raise ValueError(f"mode: expected one of {ADD_MODES}, got {mode!r}")
    return err < threshold * diameter


@dataclass(frozen=True)
class PoseErrors:
    """All pose errors of estimates against ground truths, each of the broadcast shape (*,).

    Fields:
        rotation_deg: geodesic rotation error, min over symmetries (deg).
        translation_mm: translation error, min over symmetries (mm).
        add_mm: plain ADD (mm), symmetry-unaware.
        add_sym_mm: ADD minimised over the symmetry-equivalent ground truths (mm).
        adds_mm: ADD-S / ADI nearest-neighbour error (mm).
        rt_5_10: correct at (5 mm, 10 deg), jointly per symmetry.
        rt_2_3: correct at (2 mm, 3 deg), jointly per symmetry.
        add_01d: ``add_sym_mm < 0.1 * diameter``.
    """

    rotation_deg: np.ndarray
    translation_mm: np.ndarray
    add_mm: np.ndarray
    add_sym_mm: np.ndarray
    adds_mm: np.ndarray
    rt_5_10: np.ndarray
    rt_2_3: np.ndarray
    add_01d: np.ndarray


def pose_errors(
    T_est: np.ndarray,
    T_gt: np.ndarray,
    model_points: np.ndarray,
    diameter: float,
    symmetries: np.ndarray | None = None,
) -> PoseErrors:
    """Every metric of the paper for poses (*, 4, 4) against ground truths (*, 4, 4)."""
    rot, trans = rotation_translation_errors(T_est, T_gt, symmetries)
    add_sym = symmetric_add_error(T_est, T_gt, model_points, symmetries)
    if diameter <= 0:
        raise ValueError(f"diameter: expected > 0 mm, got {diameter}")
    return PoseErrors(
        rotation_deg=rot.min(axis=-1),
        translation_mm=trans.min(axis=-1),
        add_mm=add_error(T_est, T_gt, model_points),
        add_sym_mm=add_sym,
        adds_mm=adds_error(T_est, T_gt, model_points),
        rt_5_10=(np.maximum(rot / 10.0, trans / 5.0).min(axis=-1) < 1.0),
        rt_2_3=(np.maximum(rot / 3.0, trans / 2.0).min(axis=-1) < 1.0),
        add_01d=add_sym < 0.1 * diameter,
    )
