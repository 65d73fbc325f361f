"""Square crop windows: the map between image pixels and crop pixels.

A crop of ``size`` x ``size`` pixels covers a square of side ``side`` image pixels centred
at ``center``. Pixel centres are at integer coordinates in both frames, so the crop's
continuous extent is [-0.5, size - 0.5) and the image square's is
[center - side/2, center + side/2). The same map is used to make training labels
(image -> crop) and to read predictions back (crop -> image): :class:`CropWindow` for one
crop, :func:`images_to_crops` / :func:`crops_to_image` for a stack of M crops given as the
(M, 4) arrays of :meth:`CropWindow.as_array` (one formula serves both).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CropWindow", "crop_window_from_box", "images_to_crops", "crops_to_image",
           "crops_contain"]


@dataclass(frozen=True)
class CropWindow:
    """A square crop: centre (cx, cy) and side in image pixels, output size in crop pixels."""

    cx: float
    cy: float
    side: float
    size: int

    @property
    def scale(self) -> float:
        """Crop pixels per image pixel."""
        return self.size / self.side

    @property
    def x0(self) -> float:
        """Image x of the crop's left edge (continuous)."""
        return self.cx - self.side / 2.0

    @property
    def y0(self) -> float:
        """Image y of the crop's top edge (continuous)."""
        return self.cy - self.side / 2.0

    def image_to_crop(self, uv_image: np.ndarray) -> np.ndarray:
        """Map image pixels (..., 2) to crop pixels (..., 2)."""
        return _image_to_crop(uv_image, np.array([self.x0, self.y0]), self.scale)

    def crop_to_image(self, uv_crop: np.ndarray) -> np.ndarray:
        """Map crop pixels (..., 2) to image pixels (..., 2)."""
        return _crop_to_image(uv_crop, np.array([self.x0, self.y0]), self.scale)

    def affine_image_to_crop(self) -> np.ndarray:
        """The (2, 3) affine matrix A with crop = A @ [u, v, 1] (OpenCV warpAffine form)."""
        s = self.scale
        return np.array(
            [
                [s, 0.0, (0.5 - self.x0) * s - 0.5],
                [0.0, s, (0.5 - self.y0) * s - 0.5],
            ]
        )

    def contains_crop(self, uv_crop: np.ndarray) -> np.ndarray:
        """Boolean (...,): crop-pixel points inside the crop's extent [-0.5, size - 0.5)."""
        return _contains(np.asarray(uv_crop, dtype=np.float64), self.size)

    def as_array(self) -> np.ndarray:
        """(4,) float array (cx, cy, side, size) for batching."""
        return np.array([self.cx, self.cy, self.side, float(self.size)])

    @classmethod
    def from_array(cls, a: np.ndarray) -> CropWindow:
        """Inverse of :meth:`as_array`."""
        a = np.asarray(a, dtype=np.float64).reshape(4)
        return cls(float(a[0]), float(a[1]), float(a[2]), int(round(a[3])))


def crop_window_from_box(box_xyxy: np.ndarray, size: int, enlarge: float = 1.5) -> CropWindow:
    """Square crop around a box (x1, y1, x2, y2) in image pixels, side = enlarge * max(w, h)."""
    box = np.asarray(box_xyxy, dtype=np.float64).reshape(-1)
    if box.shape != (4,) or not np.all(np.isfinite(box)):
        raise ValueError(f"box_xyxy: expected 4 finite floats (x1, y1, x2, y2), got {box_xyxy!r}")
    if size <= 0 or enlarge <= 0:
        raise ValueError(f"size and enlarge must be positive, got size={size}, enlarge={enlarge}")
    w = max(box[2] - box[0], 1.0)
    h = max(box[3] - box[1], 1.0)
    return CropWindow(
        cx=float((box[0] + box[2]) / 2.0),
        cy=float((box[1] + box[3]) / 2.0),
        side=float(enlarge * max(w, h)),
        size=int(size),
    )


def _image_to_crop(uv: np.ndarray, origin: np.ndarray, scale) -> np.ndarray:
    """crop = (image + 0.5 - origin) * scale - 0.5 (origin: the square's top-left corner)."""
    return (np.asarray(uv, dtype=np.float64) + 0.5 - origin) * scale - 0.5


def _crop_to_image(uv: np.ndarray, origin: np.ndarray, scale) -> np.ndarray:
    """image = (crop + 0.5) / scale + origin - 0.5, the inverse of :func:`_image_to_crop`."""
    return (np.asarray(uv, dtype=np.float64) + 0.5) / scale + origin - 0.5


def _contains(uv: np.ndarray, size) -> np.ndarray:
    """Boolean (...,) of crop pixels uv (..., 2) inside [-0.5, size - 0.5) (size
    broadcasting against uv) and finite."""
    inside = (uv >= -0.5) & (uv < size - 0.5)
    return np.all(inside, axis=-1) & np.all(np.isfinite(uv), axis=-1)


def _window_arrays(windows: np.ndarray, points: np.ndarray, name: str):
    """Origins (M, 1, 2) and scales (M, 1, 1) of (M, 4) windows, points as (M, N, 2)."""
    w = np.asarray(windows, dtype=np.float64)
    uv = np.asarray(points, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] != 4:
        raise ValueError(f"windows: expected shape (M, 4) (cx, cy, side, size), got {w.shape}")
    if uv.ndim != 3 or uv.shape[0] != w.shape[0] or uv.shape[2] != 2:
        raise ValueError(f"{name}: expected shape ({w.shape[0]}, N, 2), got {uv.shape}")
    origin = (w[:, :2] - w[:, 2:3] / 2.0)[:, None, :]
    scale = (w[:, 3] / w[:, 2])[:, None, None]
    return uv, origin, scale


def images_to_crops(uv_image: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """Image pixels (M, N, 2) -> crop pixels (M, N, 2), crop m through windows[m] (M, 4)
    (:meth:`CropWindow.as_array` rows); batched :meth:`CropWindow.image_to_crop`."""
    uv, origin, scale = _window_arrays(windows, uv_image, "uv_image")
    return _image_to_crop(uv, origin, scale)


def crops_to_image(uv_crop: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """Crop pixels (M, N, 2) -> image pixels (M, N, 2), crop m through windows[m] (M, 4)
    (:meth:`CropWindow.as_array` rows); batched :meth:`CropWindow.crop_to_image`."""
    uv, origin, scale = _window_arrays(windows, uv_crop, "uv_crop")
    return _crop_to_image(uv, origin, scale)


def crops_contain(uv_crop: np.ndarray, windows: np.ndarray) -> np.ndarray:
    """Boolean (M, N): crop pixels (M, N, 2) of crop m inside windows[m]'s (M, 4) extent;
    batched :meth:`CropWindow.contains_crop`."""
    uv, _, _ = _window_arrays(windows, uv_crop, "uv_crop")
    return _contains(uv, np.asarray(windows, dtype=np.float64)[:, 3, None, None])
