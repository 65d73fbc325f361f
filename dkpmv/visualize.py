"""Pictures a person looks at: pose overlays (the paper's Fig. 5) and keypoint tracks.

Contours are the outlines of the model's silhouette at a pose, rasterised from the
projected mesh triangles (no renderer needed). Images are (H, W) grayscale or (H, W, 3)
RGB uint8; outputs are (H, W, 3) RGB uint8.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from dkpmv.data.crops import rasterize_silhouette
from dkpmv.geometry.crop import CropWindow

__all__ = ["COLORS", "to_rgb", "silhouette_mask", "draw_pose_contours", "draw_tracks",
           "write_png"]

#: RGB colours: correct within (5 mm, 10°), wrong, ground truth unknown.
COLORS = {"correct": (40, 220, 40), "wrong": (230, 40, 40), "unknown": (40, 200, 230)}


def to_rgb(image: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, 3) uint8 -> (H, W, 3) RGB uint8 copy."""
    image = np.asarray(image)
    if image.ndim == 2:
        return np.repeat(image[..., None], 3, axis=2).copy()
    if image.ndim == 3 and image.shape[2] == 3:
        return image.copy()
    raise ValueError(f"image: expected (H, W) or (H, W, 3), got {image.shape}")


def silhouette_mask(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray,
                    T_cam_obj: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """(H, W) uint8 {0, 1} unoccluded silhouette of a mesh (mm) at T_cam_obj (4, 4)."""
    W, H = image_size
    side = float(max(W, H))
    window = CropWindow(cx=side / 2.0 - 0.5, cy=side / 2.0 - 0.5, side=side, size=int(side))
    return rasterize_silhouette(vertices, faces, K, T_cam_obj, window)[:H, :W]


def draw_pose_contours(
    image: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    T_cam_world: np.ndarray,
    T_world_obj: np.ndarray,
    status: Sequence[str],
    thickness: int = 2,
) -> np.ndarray:
    """Outline the model at each pose in one view.

    Args:
        image: the view's image. vertices (P, 3) / faces (F, 3): the mesh, object frame, mm.
        K: (3, 3). T_cam_world: (4, 4). T_world_obj: (E, 4, 4) estimated poses.
        status: per pose, a key of :data:`COLORS` ("correct", "wrong", "unknown").
    """
    out = to_rgb(image)
    H, W = out.shape[:2]
    T_world_obj = np.asarray(T_world_obj, dtype=np.float64).reshape(-1, 4, 4)
    if len(status) != len(T_world_obj):
        raise ValueError(f"status: expected {len(T_world_obj)} entries, got {len(status)}")
    for T, st in zip(T_world_obj, status):
        mask = silhouette_mask(vertices, faces, K, T_cam_world @ T, (W, H))
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, COLORS[st], thickness, lineType=cv2.LINE_AA)
    return out


def draw_tracks(
    images: Sequence[np.ndarray],
    keypoints: Sequence[np.ndarray],
    visible: Sequence[np.ndarray],
    assignment: Sequence[np.ndarray],
    max_width: int = 640,
) -> np.ndarray:
    """A grid of the V views with every detection's visible keypoints, coloured by track.

    Args:
        images: V images. keypoints: per view (I_v, N, 2) px. visible: per view (I_v, N).
        assignment: per view (I_v,) track index of each detection (-1 = unmatched, grey).
        max_width: width of each tile in the grid, px.
    """
    n_tracks = max([int(np.max(a)) + 1 for a in assignment if len(a)] + [1])
    hues = np.linspace(0, 179, n_tracks, endpoint=False).astype(np.uint8)
    palette = cv2.cvtColor(np.stack([hues, np.full_like(hues, 230), np.full_like(hues, 255)],
                                    axis=1)[None], cv2.COLOR_HSV2RGB)[0]
    tiles = []
    for img, kp, vis, a in zip(images, keypoints, visible, assignment):
        tile = to_rgb(img)
        scale = min(1.0, max_width / tile.shape[1])
        tile = cv2.resize(tile, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        for i in range(len(kp)):
            color = (128, 128, 128) if a[i] < 0 else tuple(int(c) for c in palette[a[i]])
            pts = np.round(kp[i][vis[i]] * scale).astype(int)
            for u, v in pts:
                cv2.circle(tile, (int(u), int(v)), 2, color, -1, lineType=cv2.LINE_AA)
        tiles.append(tile)
    h = max(t.shape[0] for t in tiles)
    w = max(t.shape[1] for t in tiles)
    cols = min(4, len(tiles))
    rows = -(-len(tiles) // cols)
    grid = np.zeros((rows * h, cols * w, 3), np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, cols)
        grid[r * h:r * h + t.shape[0], c * w:c * w + t.shape[1]] = t
    return grid


def write_png(path, image_rgb: np.ndarray) -> None:
    """Write an RGB image as PNG atomically (temp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.asarray(image_rgb), cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError(f"could not encode PNG for {path}")
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(buf.tobytes())
    os.replace(tmp, path)
