"""Pictures a person looks at: pose overlays (the paper's Fig. 5), keypoint tracks, and
error-coloured keypoints in a network's crops (Figs. 3, 7, 8; the training's TensorBoard
panels and ``scripts/show_keypoints.py`` both draw them with :func:`draw_keypoint_errors`).

Contours are the outlines of the model's silhouette at a pose, rasterised from the
projected mesh triangles (no renderer needed). Images are (H, W) grayscale or (H, W, 3)
RGB uint8; outputs are (H, W, 3) RGB uint8.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from dkpmv.data.crops import rasterize_silhouette
from dkpmv.geometry.crop import CropWindow
from dkpmv.io import atomic_write_bytes

__all__ = ["COLORS", "ERROR_BOUNDS_CELLS", "ERROR_COLORS", "LABEL_COLOR", "UNSCORED_COLOR",
           "to_rgb", "silhouette_mask", "draw_pose_contours", "draw_tracks", "error_colors",
           "keypoint_errors_cells", "decoded_cell_px", "draw_keypoint_errors",
           "draw_keypoint_grid", "write_png"]

#: RGB colours: correct within (5 mm, 10°), wrong, ground truth unknown.
COLORS = {"correct": (40, 220, 40), "wrong": (230, 40, 40), "unknown": (40, 200, 230)}

#: The fixed error scale of predicted keypoints, in grid cells (cell = S / 2^L crop px, the
#: network's finest cell): error <= 1 cell green, <= 2 yellow, < 4 orange, >= 4 red.
ERROR_BOUNDS_CELLS = (1.0, 2.0, 4.0)
#: RGB of the four bins of :data:`ERROR_BOUNDS_CELLS` (green, yellow, orange, red).
ERROR_COLORS = ((40, 220, 40), (240, 220, 30), (250, 140, 20), (230, 40, 40))
#: RGB of the labels (rings) and of predictions without a label to score against.
LABEL_COLOR = (0, 255, 255)
UNSCORED_COLOR = (150, 150, 150)
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_BACKGROUND = (24, 24, 24)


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


def error_colors(errors_cells: np.ndarray) -> np.ndarray:
    """RGB uint8 (..., 3) of errors (...) in grid cells on the fixed scale
    (:data:`ERROR_BOUNDS_CELLS`, :data:`ERROR_COLORS`); NaN gets :data:`UNSCORED_COLOR`."""
    e = np.asarray(errors_cells, dtype=np.float64)
    lo, mid, hi = ERROR_BOUNDS_CELLS
    with np.errstate(invalid="ignore"):
        bins = (e > lo).astype(np.int64) + (e > mid) + (e >= hi)
    out = np.asarray(ERROR_COLORS, np.uint8)[bins]
    out[~np.isfinite(e)] = UNSCORED_COLOR
    return out


def keypoint_errors_cells(labels: np.ndarray, pred: np.ndarray, label_mask: np.ndarray,
                          pred_mask: np.ndarray, cell_px: float) -> np.ndarray:
    """(N,) error of each prediction in grid cells, NaN where it is not scored.

    Args:
        labels, pred: (N, 2) crop pixels of the labels and the predictions.
        label_mask, pred_mask: (N,) bool, which labels / predictions exist (e.g. ROI bits);
            a keypoint is scored where both do and both are finite.
        cell_px: the grid cell in crop pixels (S / 2^L).
    """
    if not cell_px > 0:
        raise ValueError(f"cell_px: expected > 0, got {cell_px}")
    t = np.asarray(labels, dtype=np.float64)
    q = np.asarray(pred, dtype=np.float64)
    scored = (np.asarray(label_mask, bool) & np.asarray(pred_mask, bool)
              & np.all(np.isfinite(t), axis=-1) & np.all(np.isfinite(q), axis=-1))
    with np.errstate(invalid="ignore"):
        err = np.linalg.norm(q - t, axis=-1) / float(cell_px)
    return np.where(scored, err, np.nan)


def decoded_cell_px(pred: np.ndarray, crop_size: int, max_levels: int = 16,
                    atol: float = 1e-3) -> float | None:
    """The grid cell (crop px) that decoded keypoints (..., 2) lie on, or None.

    A network's predictions are cell centres ``(index + 0.5) * cell - 0.5`` of a
    ``2^L x 2^L`` grid; the centres of one level lie on no other level's, so L is the
    level at which every ``(u + 0.5) / cell - 0.5`` is an integer (within ``atol`` cells).
    None for predictions that are not decoded cell centres (or none finite).
    """
    u = np.asarray(pred, dtype=np.float64).reshape(-1)
    u = u[np.isfinite(u)]
    if u.size == 0:
        return None
    for level in range(1, max_levels + 1):
        cell = crop_size / 2**level
        x = (u + 0.5) / cell - 0.5
        if np.all(np.abs(x - np.round(x)) <= atol):
            return float(cell)
    return None


def _text_scale(text: str, max_width: int, scale: float, thickness: int = 1) -> float:
    """The largest font scale <= ``scale`` (in steps of 5 %, at least 0.25) at which
    ``text`` fits in ``max_width`` px."""
    while scale > 0.25 and cv2.getTextSize(text, _FONT, scale, thickness)[0][0] > max_width:
        scale = max(0.25, scale * 0.95)
    return scale


def _put_caption(canvas: np.ndarray, texts: Sequence[str], scale: float) -> None:
    """Write the first of ``texts`` that fits at a readable size (else the last, shrunk)
    in white on a dark box at the top left of ``canvas`` (in place)."""
    width = canvas.shape[1] - 4
    text = next((t for t in texts if _text_scale(t, width, scale) >= min(scale, 0.4)),
                texts[-1])
    scale = _text_scale(text, width, scale)
    (w, h), base = cv2.getTextSize(text, _FONT, scale, 1)
    cv2.rectangle(canvas, (0, 0), (w + 4, h + base + 4), _BACKGROUND, -1)
    cv2.putText(canvas, text, (2, h + 2), _FONT, scale, (255, 255, 255), 1, cv2.LINE_AA)


def draw_keypoint_errors(
    crop: np.ndarray,
    labels: np.ndarray,
    pred: np.ndarray,
    label_mask: np.ndarray,
    pred_mask: np.ndarray,
    cell_px: float,
    upscale: int = 4,
    caption: str | None = None,
) -> np.ndarray:
    """One crop with its labels and the predictions coloured by their error.

    Labels are :data:`LABEL_COLOR` rings; each prediction is a dot coloured by its error
    on the fixed scale of :func:`error_colors` (grid cells), joined to its label by a line
    of the same colour; predictions without a label are :data:`UNSCORED_COLOR`.

    Args:
        crop: (S, S) or (S, S, 3) uint8, the network's input crop.
        labels, pred: (N, 2) crop pixels. label_mask, pred_mask: (N,) bool: which labels
            and which predictions are drawn (scored where both are, see
            :func:`keypoint_errors_cells`).
        cell_px: the network's grid cell in crop pixels (S / 2^L), the unit of the scale.
        upscale: integer zoom of the drawing (nearest neighbour).
        caption: text at the top left; None: the median error of the scored keypoints,
            ``"median 1.2 cells (2.4 px)"`` in cells and crop pixels (shorter forms when
            the panel is narrow); "": none.

    Returns:
        (S * upscale, S * upscale, 3) uint8 RGB.
    """
    if upscale < 1:
        raise ValueError(f"upscale: expected an integer >= 1, got {upscale}")
    z = int(upscale)
    canvas = cv2.resize(to_rgb(np.asarray(crop, np.uint8)), None, fx=z, fy=z,
                        interpolation=cv2.INTER_NEAREST)
    err = keypoint_errors_cells(labels, pred, label_mask, pred_mask, cell_px)
    colors = error_colors(err)
    t = (np.asarray(labels, np.float64) + 0.5) * z - 0.5
    q = (np.asarray(pred, np.float64) + 0.5) * z - 0.5
    draw_t = np.asarray(label_mask, bool) & np.all(np.isfinite(t), axis=-1)
    draw_q = np.asarray(pred_mask, bool) & np.all(np.isfinite(q), axis=-1)
    scored = np.isfinite(err)
    dot = max(1, (z + 1) // 2)
    ring = dot + 2
    for i in np.flatnonzero(scored):
        cv2.line(canvas, _pt(t[i]), _pt(q[i]), _rgb(colors[i]), 1, cv2.LINE_AA)
    for i in np.flatnonzero(draw_t):
        cv2.circle(canvas, _pt(t[i]), ring, LABEL_COLOR, 1, cv2.LINE_8)  # crisp ring
    for i in np.flatnonzero(draw_q):
        cv2.circle(canvas, _pt(q[i]), dot, _rgb(colors[i]), -1, cv2.LINE_AA)
    texts = [caption] if caption is not None else ["no scored keypoints", "none scored"]
    if caption is None and scored.any():
        m = float(np.median(err[scored]))
        texts = [f"median {m:.1f} cells ({m * cell_px:.1f} px)", f"median {m:.1f} cells",
                 f"{m:.1f} cells"]
    if texts[0]:
        _put_caption(canvas, texts, 0.35 + 0.05 * z)
    return canvas


def _pt(x: np.ndarray) -> tuple[int, int]:
    return int(round(float(x[0]))), int(round(float(x[1])))


def _rgb(c: np.ndarray) -> tuple[int, int, int]:
    return int(c[0]), int(c[1]), int(c[2])


def _legend(width: int, scale: float = 0.45) -> np.ndarray:
    """(h, width, 3) strip explaining the colours: labels and the error scale in cells."""
    lo, mid, hi = (f"{b:g}" for b in ERROR_BOUNDS_CELLS)
    items = [(LABEL_COLOR, "label", 1), (ERROR_COLORS[0], f"<= {lo} cell", -1),
             (ERROR_COLORS[1], f"<= {mid} cells", -1), (ERROR_COLORS[2], f"< {hi} cells", -1),
             (ERROR_COLORS[3], f">= {hi} cells", -1), (UNSCORED_COLOR, "no label", -1)]
    widths = [cv2.getTextSize(text, _FONT, scale, 1)[0][0] for _, text, _ in items]
    (_, h), _ = cv2.getTextSize("Ag", _FONT, scale, 1)
    need = 6 + sum(28 + w for w in widths)
    strip = np.full((h + 12, max(width, need), 3), _BACKGROUND, np.uint8)
    x, y = 6, h + 5
    for (color, text, fill), w in zip(items, widths):
        cv2.circle(strip, (x + 5, y - h // 2), 5, color, fill, cv2.LINE_AA)
        cv2.putText(strip, text, (x + 14, y), _FONT, scale, (230, 230, 230), 1, cv2.LINE_AA)
        x += 28 + w
    if strip.shape[1] > width:  # a narrow grid: squeeze the strip to fit
        strip = cv2.resize(strip, (width, strip.shape[0]), interpolation=cv2.INTER_AREA)
    return strip


def _text_block(lines: Sequence[str], width: int, scale: float, height: int | None = None
                ) -> np.ndarray:
    """(h, width, 3) dark block with ``lines`` of white text, each shrunk to fit."""
    (_, h), base = cv2.getTextSize("Ag", _FONT, scale, 1)
    line_h = h + base + 4
    block = np.full((height or line_h * len(lines) + 4, width, 3), _BACKGROUND, np.uint8)
    for k, text in enumerate(lines):
        sc = _text_scale(text, width - 8, scale)
        cv2.putText(block, text, (4, 2 + (k + 1) * line_h - base - 2), _FONT, sc,
                    (255, 255, 255), 1, cv2.LINE_AA)
    return block


def draw_keypoint_grid(
    panels: Sequence[Sequence[np.ndarray]],
    column_titles: Sequence[str],
    row_titles: Sequence[str] | None = None,
    gap: int = 4,
    font_scale: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """A grid of panels (rows = crops, columns = models) under a legend and a header.

    Args:
        panels: R rows of C (h, w, 3) uint8 images (e.g. :func:`draw_keypoint_errors`);
            cells are padded to the largest panel.
        column_titles: C titles; ``"\\n"`` separates lines (e.g. label, then median error).
        row_titles: R texts for a left margin (e.g. scene / view / instance), or None.
        gap: px between cells.
        font_scale: OpenCV font scale of the titles.

    Returns:
        ``(image, origins)``: (H, W, 3) uint8 RGB, the colour legend, the column header,
        then the R rows; (R, C, 2) int (y, x) of each panel's top-left pixel in it.
    """
    R = len(panels)
    C = len(column_titles)
    if R == 0 or any(len(row) != C for row in panels):
        raise ValueError(f"panels: expected R >= 1 rows of {C} panels (one per column title), "
                         f"got rows of {[len(row) for row in panels]}")
    if row_titles is not None and len(row_titles) != R:
        raise ValueError(f"row_titles: expected {R} entries, got {len(row_titles)}")
    h = max(p.shape[0] for row in panels for p in row)
    w = max(p.shape[1] for row in panels for p in row)
    margin = 0
    if row_titles is not None:
        margin = max(cv2.getTextSize(t, _FONT, font_scale, 1)[0][0] for t in row_titles) + 12
    width = margin + C * w + (C + 1) * gap
    titles = [t.split("\n") for t in column_titles]
    n_lines = max(len(t) for t in titles)
    block_h = _text_block([""] * n_lines, w, font_scale).shape[0]
    cells = [_text_block(t, w, font_scale, block_h) for t in titles]
    header = np.full((cells[0].shape[0], width, 3), _BACKGROUND, np.uint8)
    body = np.full((R * (h + gap) + gap, width, 3), _BACKGROUND, np.uint8)
    ys = gap + np.arange(R) * (h + gap)
    xs = margin + gap + np.arange(C) * (w + gap)
    for c in range(C):
        header[:, xs[c]:xs[c] + w] = cells[c]
        for r in range(R):
            p = panels[r][c]
            body[ys[r]:ys[r] + p.shape[0], xs[c]:xs[c] + p.shape[1]] = p
    for r, text in enumerate(row_titles or []):
        cv2.putText(body, text, (6, int(ys[r]) + h // 2), _FONT, font_scale, (255, 255, 255), 1,
                    cv2.LINE_AA)
    legend = _legend(width)
    top = legend.shape[0] + header.shape[0]
    origins = np.stack(np.broadcast_arrays(top + ys[:, None], xs[None, :]), axis=-1)
    return np.concatenate([legend, header, body], axis=0), origins.astype(np.int64)


def write_png(path, image_rgb: np.ndarray) -> None:
    """Write an RGB image as PNG atomically (:func:`dkpmv.io.atomic_write_bytes`)."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(np.asarray(image_rgb), cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError(f"could not encode PNG for {path}")
    atomic_write_bytes(path, buf.tobytes())
