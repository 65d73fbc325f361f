"""2D boxes of instances: from instance masks, or by projecting the model (ROBI ships none).

Boxes are (x1, y1, x2, y2) in image pixels, continuous extents: pixel centres are at
integers, so a mask covering columns 3..7 has x1 = 2.5 and x2 = 7.5, and a projected
silhouette's box is the min/max of its projected vertices. Missing boxes are NaN rows.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from dkpmv.geometry.camera import check_intrinsics, project_points
from dkpmv.geometry.transforms import check_transforms

__all__ = [
    "box_from_binary_mask", "boxes_from_mask", "boxes_from_projection", "clip_boxes", "box_sizes",
]


def box_from_binary_mask(mask: np.ndarray) -> np.ndarray:
    """Box (4,) xyxy of the true pixels of a (H, W) boolean mask; NaN when it has none."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise ValueError(f"mask: expected shape (H, W), got {mask.shape}")
    rows = np.flatnonzero(mask.any(axis=1))
    if len(rows) == 0:
        return np.full(4, np.nan)
    cols = np.flatnonzero(mask.any(axis=0))
    return np.array([cols[0] - 0.5, rows[0] - 0.5, cols[-1] + 0.5, rows[-1] + 0.5])


def boxes_from_mask(mask: np.ndarray, ids: np.ndarray) -> np.ndarray:
    """Boxes (M, 4) of the pixels equal to each id in an instance mask.

    Args:
        mask: (H, W) integer instance ids, 0 = background.
        ids: (M,) positive ids to box.

    Returns:
        (M, 4) float64 xyxy; NaN rows for ids with no pixels.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2 or not np.issubdtype(mask.dtype, np.integer):
        raise ValueError(f"mask: expected an integer array (H, W), got {mask.dtype} {mask.shape}")
    ids = np.asarray(ids, dtype=np.int64).reshape(-1)
    if np.any(ids <= 0):
        raise ValueError(f"ids: expected positive instance ids (0 is background), got {ids}")
    out = np.full((len(ids), 4), np.nan)
    if len(ids) == 0:
        return out
    labels = np.where(mask > 0, mask, 0).astype(np.int64)
    slices = ndimage.find_objects(labels, max_label=int(ids.max()))
    for k, i in enumerate(ids):
        s = slices[i - 1]
        if s is not None:
            out[k] = [s[1].start - 0.5, s[0].start - 0.5, s[1].stop - 0.5, s[0].stop - 0.5]
    return out


def boxes_from_projection(vertices: np.ndarray, K: np.ndarray, T_cam_obj: np.ndarray,
                          image_size: tuple[int, int] | None = None) -> np.ndarray:
    """Boxes (M, 4) of the projected model vertices of M instances.

    Args:
        vertices: (P, 3) model vertices, mm, object frame.
        K: (3, 3) intrinsics.
        T_cam_obj: (M, 4, 4) object -> camera, mm.
        image_size: ``(width, height)``; when given, boxes are clipped to the image and
            boxes that miss it become NaN.

    Returns:
        (M, 4) float64 xyxy; NaN rows for instances with a vertex at or behind the camera
        plane (their projection is unbounded).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise ValueError(f"vertices: expected shape (P, 3) with P >= 1, got {vertices.shape}")
    K = check_intrinsics(K)
    if K.shape != (3, 3):
        raise ValueError(f"K: expected shape (3, 3), got {K.shape}")
    T = check_transforms(T_cam_obj, "T_cam_obj")
    if T.ndim != 3:
        raise ValueError(f"T_cam_obj: expected shape (M, 4, 4), got {T.shape}")
    x_cam = np.einsum("mij,pj->mpi", T[:, :3, :3], vertices) + T[:, None, :3, 3]
    uv, z = project_points(K, x_cam)
    out = np.concatenate([uv.min(axis=1), uv.max(axis=1)], axis=1)
    out[np.any(z <= 0, axis=1)] = np.nan
    if image_size is not None:
        out = clip_boxes(out, image_size)
    return out


def clip_boxes(boxes: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """Clip xyxy boxes (M, 4) to the image extent [-0.5, W - 0.5] x [-0.5, H - 0.5].

    Boxes with no area inside the image become NaN.
    """
    boxes = np.array(boxes, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise ValueError(f"boxes: expected shape (M, 4), got {boxes.shape}")
    w, h = image_size
    boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], -0.5, w - 0.5)
    boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], -0.5, h - 0.5)
    with np.errstate(invalid="ignore"):
        empty = ~((boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1]))
    boxes[empty] = np.nan
    return boxes


def box_sizes(boxes: np.ndarray) -> np.ndarray:
    """(M, 2) widths and heights of xyxy boxes (M, 4)."""
    boxes = np.asarray(boxes, dtype=np.float64)
    return boxes[..., 2:] - boxes[..., :2]
