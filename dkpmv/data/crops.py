"""Training crops and KeypointNet labels from the synthetic layout (DESIGN.md §4, issue 3).

One item is one instance of one frame:

1. its box (from the instance mask; from the projected model when the mask has no pixels),
   jittered in scale and shift, enlarged ``enlarge`` x into a square
   :class:`~dkpmv.geometry.crop.CropWindow` of ``crop_size`` pixels;
2. the crop (``extract_crop``), photometrically augmented, normalised by
   ``to_network_input`` (grayscale repeated to 3 channels);
3. labels: the N model keypoints projected with the pose (its SAT-canonical equivalent
   when ``sat``) into crop pixels, the ROI bit (projection inside the crop, in front of
   the camera), the 2^L binary cell codes, and visible / full silhouette masks at stride 4.

The full (unoccluded) silhouette is rasterised from the projected mesh triangles, no
renderer needed. Randomness: each item draws from ``default_rng([seed, epoch, index])``,
so an item is the same in any DataLoader worker; call :meth:`KeypointCropDataset.set_epoch`
once per epoch for fresh augmentation.

Why one module of over 500 lines: it is the training-crop contract in one place, the
config, the label pieces, the frame split and the dataset that composes them, plus the
two small label-drawing helpers of :mod:`dkpmv.show_dataset`; the pieces are small
functions tested one by one (tests/data/test_crops.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import cv2
import numpy as np
import torch

from dkpmv.data.boxes import box_from_binary_mask, boxes_from_projection
from dkpmv.data.frame_cache import FrameCache
from dkpmv.data.image_ops import extract_crop, to_network_input
from dkpmv.data.robi import (
    SyntheticFrame,
    SyntheticInstance,
    list_synthetic_frames,
    read_synthetic_frame,
)
from dkpmv.data.robi_files import RobiFormatError
from dkpmv.data.sensors import SensorSpec
from dkpmv.geometry.camera import project_points
from dkpmv.geometry.codes import encode_locations
from dkpmv.geometry.crop import CropWindow, crop_window_from_box
from dkpmv.objects.symmetry import CONTINUOUS_STEPS

__all__ = [
    "AugmentConfig",
    "CropConfig",
    "KeypointCropDataset",
    "MASK_STRIDE",
    "augment_crop",
    "keypoint_labels",
    "KeypointLabels",
    "jitter_window",
    "rasterize_silhouette",
    "simplify_for_raster",
    "scene_key",
    "split_frames",
    "load_frames",
    "draw_item",
    "label_grid",
]

#: Output stride of the mask labels (and of the network's mask heads).
MASK_STRIDE = 4


@dataclass
class AugmentConfig:
    """Photometric augmentation of uint8 crops, applied in this order, each with its own
    probability. Intensities are in [0, 255] units, blur sigma and hole sizes in crop
    pixels / crop fractions."""

    contrast_prob: float = 0.5
    contrast: tuple[float, float] = (0.6, 1.4)
    brightness_prob: float = 0.5
    brightness: tuple[float, float] = (-40.0, 40.0)
    blur_prob: float = 0.3
    blur_sigma: tuple[float, float] = (0.3, 1.5)
    noise_prob: float = 0.5
    noise_std: tuple[float, float] = (1.0, 10.0)
    dropout_prob: float = 0.3
    dropout_holes: tuple[int, int] = (1, 4)
    dropout_size: tuple[float, float] = (0.05, 0.25)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name.endswith("_prob"):
                if not 0.0 <= v <= 1.0:
                    raise ValueError(f"AugmentConfig.{f.name}: expected a probability, got {v}")
            else:
                v = tuple(v)
                setattr(self, f.name, v)
                if len(v) != 2 or v[0] > v[1]:
                    raise ValueError(f"AugmentConfig.{f.name}: expected a range (lo, hi) with "
                                     f"lo <= hi, got {v}")


@dataclass
class CropConfig:
    """Crops and labels for KeypointNet training.

    Attributes:
        crop_size: S, crop side in pixels (multiple of 4, 64..256 in practice).
        num_keypoints: N, FPS keypoints of the model (``obj.keypoints(N)``).
        levels: L, bits per axis of the cell codes (a 2^L grid, 2^L <= S).
        enlarge: square side = enlarge * max(box w, box h).
        jitter: box jitter magnitude j (training; 0 = none, validation): the centre moves
            by U(-j, j) x (box w, box h) and the side is scaled by U(1 - j, 1 + j).
        sat: label with the SAT-canonical pose (symmetric objects).
        augment: apply :class:`AugmentConfig` (training) or not (validation).
        augmentation: the photometric augmentation parameters.
        min_visibility: instances with a smaller visible fraction are skipped (0.3: what
            the shipped weights were trained with).
        n_continuous: steps per continuous symmetry axis when more than one axis exists
            (one axis is solved in closed form, see ``ObjectModel.canonical_pose``).
        max_raster_faces: meshes with more triangles are simplified (vertex clustering)
            for the full-silhouette label, see :func:`simplify_for_raster`.
        sensor: intrinsics for frames whose JSON has no ``cam_K``: the run's
            :class:`~dkpmv.data.sensors.SensorSpec` (overrides applied) or a sensor name.
        seed: base seed of the per-item generators.
    """

    crop_size: int = 128
    num_keypoints: int = 256
    levels: int = 6
    enlarge: float = 1.5
    jitter: float = 0.1
    sat: bool = True
    augment: bool = True
    augmentation: AugmentConfig = field(default_factory=AugmentConfig)
    min_visibility: float = 0.3
    n_continuous: int = CONTINUOUS_STEPS
    max_raster_faces: int = 8000
    sensor: SensorSpec | str = "ensenso"
    seed: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.augmentation, dict):
            self.augmentation = AugmentConfig(**self.augmentation)
        S = int(self.crop_size)
        if S < 8 or S % MASK_STRIDE:
            raise ValueError(f"CropConfig.crop_size: expected a multiple of {MASK_STRIDE} "
                             f">= 8, got {self.crop_size}")
        if not 1 <= int(self.levels) <= int(math.log2(S)):
            raise ValueError(f"CropConfig.levels: expected 1..{int(math.log2(S))} for a "
                             f"{S}-pixel crop (cells of at least one pixel), got {self.levels}")
        if int(self.num_keypoints) < 1:
            raise ValueError(f"CropConfig.num_keypoints: expected >= 1, got {self.num_keypoints}")
        if not self.enlarge > 0:
            raise ValueError(f"CropConfig.enlarge: expected > 0, got {self.enlarge}")
        if isinstance(self.jitter, bool) or not 0 <= self.jitter < 1:
            raise ValueError(f"CropConfig.jitter: expected a magnitude in [0, 1), got "
                             f"{self.jitter!r}")
        if not 0 <= self.min_visibility <= 1:
            raise ValueError(f"CropConfig.min_visibility: expected [0, 1], got "
                             f"{self.min_visibility}")

    def to_dict(self) -> dict:
        """Plain dict (``asdict``), e.g. for checkpoints; ``CropConfig(**d)`` is its inverse
        (``__post_init__`` rebuilds the nested augmentation dict)."""
        return asdict(self)


# --------------------------------------------------------------------------- pieces


@dataclass(frozen=True, eq=False)
class KeypointLabels:
    """Keypoint labels of one crop.

    Fields:
        uv: (N, 2) crop pixels (finite; points behind the camera are put outside the crop).
        roi: (N,) bool, projection inside the crop and in front of the camera.
        codes: (N, 2, L) uint8 cell codes, MSB first.
    """

    uv: np.ndarray
    roi: np.ndarray
    codes: np.ndarray


def keypoint_labels(keypoints: np.ndarray, K: np.ndarray, T_cam_obj: np.ndarray,
                    window: CropWindow, levels: int) -> KeypointLabels:
    """Project model keypoints (N, 3) mm with T_cam_obj (4, 4) and K (3, 3) into the crop."""
    keypoints = np.asarray(keypoints, dtype=np.float64)
    if keypoints.ndim != 2 or keypoints.shape[1] != 3:
        raise ValueError(f"keypoints: expected shape (N, 3), got {keypoints.shape}")
    x_cam = keypoints @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
    uv_img, z = project_points(K, x_cam)
    uv = window.image_to_crop(uv_img)
    roi = window.contains_crop(uv) & (z > 0)
    uv = np.where(np.isfinite(uv), uv, -float(window.size))
    return KeypointLabels(uv=uv, roi=roi, codes=encode_locations(uv, window.size, levels))


def jitter_window(box_xyxy: np.ndarray, size: int, enlarge: float, rng: np.random.Generator,
                  scale: float, shift: float) -> CropWindow:
    """Square crop around a box with its side scaled by U(1-scale, 1+scale) and its centre
    shifted by U(-shift, shift) times the box width / height."""
    w0 = crop_window_from_box(box_xyxy, size, enlarge)
    bw = max(box_xyxy[2] - box_xyxy[0], 1.0)
    bh = max(box_xyxy[3] - box_xyxy[1], 1.0)
    ds, dx, dy = rng.uniform(-1.0, 1.0, 3)
    return CropWindow(cx=w0.cx + dx * shift * bw, cy=w0.cy + dy * shift * bh,
                      side=w0.side * (1.0 + ds * scale), size=size)


def rasterize_silhouette(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray,
                         T_cam_obj: np.ndarray, window: CropWindow) -> np.ndarray:
    """Unoccluded silhouette (size, size) uint8 {0, 1} of a mesh in a crop window.

    The silhouette is the union of all projected triangles. Each is filled on its own
    (``cv2.fillPoly`` with several polygons applies an even-odd rule, which would punch
    holes where front and back faces overlap), with 1/16-pixel vertex precision;
    OpenCV also sets boundary pixels, so the result is dilated by up to half a pixel.
    Triangles with a vertex behind the camera or entirely outside the crop are skipped.
    """
    x_cam = vertices @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
    uv_img, z = project_points(K, x_cam)
    uv = window.image_to_crop(uv_img)
    tri = uv[faces]  # (F, 3, 2)
    S = window.size
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    keep = (np.all(z[faces] > 0, axis=1) & np.all(hi >= -1.0, axis=1)
            & np.all(lo <= S, axis=1))
    out = np.zeros((S, S), np.uint8)
    shift = 4
    pts = np.round(tri[keep] * (1 << shift)).astype(np.int32)
    for p in pts:
        cv2.fillConvexPoly(out, p, 1, lineType=cv2.LINE_8, shift=shift)
    return out


def simplify_for_raster(vertices: np.ndarray, faces: np.ndarray, max_faces: int = 8000
                        ) -> tuple[np.ndarray, np.ndarray]:
    """A mesh with at most ``max_faces`` triangles for silhouette rasterisation.

    Vertex clustering on a grid of ``extent / cells`` (cells = 512, 256, ... until few
    enough faces remain): vertices of a cell merge to their mean, degenerate and duplicate
    triangles go. The silhouette moves by at most about one cell; winding is not kept
    (the silhouette does not need it). Meshes already small enough are returned as is.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) <= max_faces:
        return vertices, faces
    lo = vertices.min(axis=0)
    extent = float(np.ptp(vertices, axis=0).max())
    cells = 512
    while True:
        q = np.floor((vertices - lo) / (extent / cells)).astype(np.int64)
        _, inv, counts = np.unique(q, axis=0, return_inverse=True, return_counts=True)
        inv = inv.reshape(-1)
        v = np.zeros((len(counts), 3))
        np.add.at(v, inv, vertices)
        v /= counts[:, None]
        f = inv[faces]
        keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
        f = np.unique(np.sort(f[keep], axis=1), axis=0)
        if len(f) <= max_faces or cells <= 16:
            return v, f
        cells //= 2


def _downsample_mask(mask: np.ndarray, stride: int) -> np.ndarray:
    """(S, S) coverage in [0, 1] -> (S/stride, S/stride) float32 {0, 1}: area mean >= 0.5."""
    S = mask.shape[0]
    small = cv2.resize(mask.astype(np.float32), (S // stride, S // stride),
                       interpolation=cv2.INTER_AREA)
    return (small >= 0.5).astype(np.float32)


def augment_crop(crop: np.ndarray, rng: np.random.Generator, cfg: AugmentConfig) -> np.ndarray:
    """Photometric augmentation of a uint8 crop (S, S) or (S, S, 3); returns uint8."""
    x = crop.astype(np.float32)
    S = x.shape[0]
    if rng.random() < cfg.contrast_prob:
        mean = x.mean()
        x = (x - mean) * rng.uniform(*cfg.contrast) + mean
    if rng.random() < cfg.brightness_prob:
        x = x + rng.uniform(*cfg.brightness)
    if rng.random() < cfg.blur_prob:
        x = cv2.GaussianBlur(x, (0, 0), sigmaX=rng.uniform(*cfg.blur_sigma))
    if rng.random() < cfg.noise_prob:
        x = x + rng.normal(0.0, rng.uniform(*cfg.noise_std), x.shape).astype(np.float32)
    if rng.random() < cfg.dropout_prob:
        n = rng.integers(cfg.dropout_holes[0], cfg.dropout_holes[1] + 1)
        sizes = np.maximum(1, np.round(rng.uniform(*cfg.dropout_size, (n, 2)) * S)).astype(int)
        corners = rng.integers(0, S, (n, 2))
        values = rng.uniform(0, 255, n)
        for (h, w), (y, xx), val in zip(sizes, corners, values):
            x[y:y + h, xx:xx + w] = val
    return np.clip(np.round(x), 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- frames / splits


def scene_key(stem: str) -> str:
    """The scene of a synthetic frame stem: the writer names frames ``<scene>_<view>``,
    so the stem without a trailing ``_<digits>`` (``"000012_03"`` -> ``"000012"``); a stem
    without that suffix is its own scene."""
    head, sep, tail = stem.rpartition("_")
    return head if sep and tail.isdigit() and head else stem


def load_frames(source, sensor: SensorSpec | str = "ensenso") -> list[tuple[Path, SyntheticFrame]]:
    """(obj_dir, frame) pairs from synthetic directories, frame stems or frames.

    ``source``: a path or a sequence whose items are directories (all their complete
    frames), ``(obj_dir, stem)`` pairs, ``(obj_dir, SyntheticFrame)`` pairs or
    ``SyntheticFrame`` objects (located by their own paths).
    """
    if isinstance(source, str | Path):
        source = [source]
    out = []
    for item in source:
        if isinstance(item, SyntheticFrame):
            out.append((item.image_path.parent, item))
        elif isinstance(item, tuple) and len(item) == 2 and isinstance(item[1], SyntheticFrame):
            out.append((Path(item[0]), item[1]))
        elif isinstance(item, tuple) and len(item) == 2 and isinstance(item[1], str):
            out.append((Path(item[0]), read_synthetic_frame(Path(item[0]), item[1], sensor)))
        else:
            obj_dir = Path(item)
            stems = list_synthetic_frames(obj_dir)
            if not stems:
                raise RobiFormatError(f"{obj_dir}: no complete synthetic frames "
                                      f"(<stem>.json with 'T_world2cam')")
            out.extend((obj_dir, read_synthetic_frame(obj_dir, s, sensor)) for s in stems)
    return out


def split_frames(frames: Sequence, val_fraction: float, seed: int = 0,
                 key: Callable[[str], str] = scene_key) -> tuple[list, list]:
    """Hold out whole scenes for validation: (train, val) lists of the input items.

    Items are frames, ``(obj_dir, frame)`` / ``(obj_dir, stem)`` pairs or stems; their
    scene is ``key(stem)`` (together with the directory, when known).
    ``ceil(val_fraction * scenes)`` scenes, chosen by ``default_rng(seed)``, go to
    validation; at least one stays in training.
    """
    if not 0 <= val_fraction < 1:
        raise ValueError(f"val_fraction: expected [0, 1), got {val_fraction}")

    def group(item) -> tuple[str, str]:
        if isinstance(item, tuple):
            stem = item[1] if isinstance(item[1], str) else item[1].stem
            return str(item[0]), key(stem)
        if isinstance(item, SyntheticFrame):
            return str(item.image_path.parent), key(item.stem)
        return "", key(str(item))

    groups = sorted({group(f) for f in frames})
    n_val = min(math.ceil(val_fraction * len(groups)), max(len(groups) - 1, 0))
    perm = np.random.default_rng(seed).permutation(len(groups))
    val_groups = {groups[i] for i in perm[:n_val]}
    train = [f for f in frames if group(f) not in val_groups]
    val = [f for f in frames if group(f) in val_groups]
    return train, val


# --------------------------------------------------------------------------- dataset


class KeypointCropDataset(torch.utils.data.Dataset):
    """Crops of all sufficiently visible instances of synthetic frames, with labels.

    Args:
        source: synthetic object directory(ies) or frames, see :func:`load_frames`.
        obj: the :class:`~dkpmv.objects.ObjectModel` of the frames' object type.
        config: :class:`CropConfig`.
        keypoints_3d: (N, 3) model keypoints (mm, object frame) to label; default
            ``obj.keypoints(N)``. A trained network's own keypoints (its checkpoint's
            ``keypoints_3d``) must be passed when labelling crops for it: FPS keypoints
            are recomputed from the code that runs, which need not be the code that
            trained the network.

    Items (dict of tensors; S = crop_size, N = num_keypoints, L = levels):
        image float32 (3, S, S) network input; keypoints float32 (N, 2) crop px;
        roi float32 (N,); codes float32 (N, 2, L); mask_visible, mask_full float32
        (S/4, S/4); crop float32 (4,) ``CropWindow.as_array()``; box float32 (4,) xyxy
        image px; K float32 (3, 3); T_cam_obj float32 (4, 4) (canonical when sat);
        T_cam_obj_raw float32 (4, 4); visibility float32 (); index int64 ().
    """

    def __init__(self, source, obj, config: CropConfig, keypoints_3d: np.ndarray | None = None,
                 frame_cache_mb: float = 0.0):
        self.config = config
        # decoded (image, instance-id mask) per frame: a frame serves all its instances
        self.frame_cache = FrameCache(frame_cache_mb)
        self.object_name = obj.name
        if keypoints_3d is None:
            keypoints_3d = obj.keypoints(config.num_keypoints)
        self.keypoints_3d = np.asarray(keypoints_3d, dtype=np.float64)
        if self.keypoints_3d.shape != (config.num_keypoints, 3):
            raise ValueError(f"keypoints_3d: expected shape ({config.num_keypoints}, 3) "
                             f"(config.num_keypoints), got {self.keypoints_3d.shape}")
        self.vertices = np.asarray(obj.mesh.vertices, dtype=np.float64)
        # the full-silhouette label fills triangles one by one: bound their number
        self.raster_vertices, self.raster_faces = simplify_for_raster(
            self.vertices, obj.mesh.faces, config.max_raster_faces)
        self.symmetric = bool(obj.symmetric)
        self._obj = obj
        self.frames = load_frames(source, config.sensor)
        self.items: list[tuple[int, int]] = [
            (f, k)
            for f, (_, frame) in enumerate(self.frames)
            for k, inst in enumerate(frame.instances)
            if inst.visibility >= config.min_visibility and inst.mask_id > 0
        ]
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.items)

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation draw of ``epoch`` (items stay deterministic per epoch)."""
        self.epoch = int(epoch)

    def describe(self, index: int) -> tuple[Path, str, str]:
        """(obj_dir, frame stem, instance key) of item ``index``."""
        f, k = self.items[index]
        obj_dir, frame = self.frames[f]
        return obj_dir, frame.stem, frame.instances[k].key

    def canonical(self, T_cam_obj: np.ndarray) -> np.ndarray:
        """SAT-canonical pose of (4, 4) or (B, 4, 4) poses of this object (the poses
        themselves for an object without symmetries)."""
        return self._obj.canonical_pose(T_cam_obj, self.config.n_continuous).T_canon

    def _frame_arrays(self, f: int) -> tuple[np.ndarray, np.ndarray]:
        """(image, instance-id mask) of frame ``f`` (from :attr:`frame_cache` when there)."""
        def load() -> tuple[np.ndarray, np.ndarray]:
            _, frame = self.frames[f]
            image, ids = frame.load_image(), frame.load_mask()
            if ids.shape != image.shape[:2]:
                raise RobiFormatError(f"{frame.mask_path}: mask shape {ids.shape} differs "
                                      f"from image shape {image.shape[:2]} of "
                                      f"{frame.image_path}")
            return image, ids

        return self.frame_cache.get(f, load)

    def item_rng(self, index: int) -> np.random.Generator:
        """The generator of item ``index`` in the current epoch."""
        return np.random.default_rng([self.config.seed, self.epoch, int(index)])

    def _box(self, frame: SyntheticFrame, inst: SyntheticInstance, inst_mask: np.ndarray,
             T_raw: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
        box = box_from_binary_mask(inst_mask)
        if np.all(np.isfinite(box)):
            return box
        box = boxes_from_projection(self.vertices, frame.K, T_raw[None], image_size)[0]
        if not np.all(np.isfinite(box)):
            raise RobiFormatError(f"{frame.mask_path}: instance {inst.key} (mask_id "
                                  f"{inst.mask_id}) has no mask pixels and projects outside "
                                  f"the image, yet visibility {inst.visibility}")
        return box

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        cfg = self.config
        f, k = self.items[index]
        _, frame = self.frames[f]
        inst = frame.instances[k]
        rng = self.item_rng(index)
        image, ids = self._frame_arrays(f)
        T_raw = frame.T_cam_world @ inst.T_world_obj
        T = self.canonical(T_raw) if cfg.sat else T_raw
        inst_mask = ids == inst.mask_id
        box = self._box(frame, inst, inst_mask, T_raw, (image.shape[1], image.shape[0]))
        S = cfg.crop_size
        if cfg.jitter > 0:
            window = jitter_window(box, S, cfg.enlarge, rng, cfg.jitter, cfg.jitter)
        else:
            window = crop_window_from_box(box, S, cfg.enlarge)

        crop = extract_crop(image, window)
        if cfg.augment:
            crop = augment_crop(crop, rng, cfg.augmentation)
        labels = keypoint_labels(self.keypoints_3d, frame.K, T, window, cfg.levels)
        visible = extract_crop(inst_mask.astype(np.float32), window)
        full = rasterize_silhouette(self.raster_vertices, self.raster_faces, frame.K, T_raw,
                                    window)

        def t(a, dtype=torch.float32):
            return torch.as_tensor(np.asarray(a), dtype=dtype)

        return {
            "image": torch.from_numpy(to_network_input(crop)),
            "keypoints": t(labels.uv),
            "roi": t(labels.roi),
            "codes": t(labels.codes),
            "mask_visible": t(_downsample_mask(visible, MASK_STRIDE)),
            "mask_full": t(_downsample_mask(full, MASK_STRIDE)),
            "crop": t(window.as_array()),
            "box": t(box),
            "K": t(frame.K),
            "T_cam_obj": t(T),
            "T_cam_obj_raw": t(T_raw),
            "visibility": t(inst.visibility),
            "index": t(index, torch.int64),
        }


# --------------------------------------------------------------------------- visual check

_IN_ROI = (0, 230, 0)
_OUT_ROI = (255, 40, 40)
_VISIBLE = (60, 140, 255)
_FULL = (255, 220, 0)


def draw_item(item: dict, scale: int = 2) -> np.ndarray:
    """RGB uint8 picture (S*scale, S*scale, 3) of one item: the (augmented) crop, the
    keypoint labels (green: ROI bit 1, red: 0, drawn where they fall, clipped to the
    border), the visible mask outline (blue) and the full silhouette outline (yellow)."""
    from dkpmv.data.image_ops import INPUT_MEAN, INPUT_STD

    img = item["image"].numpy().transpose(1, 2, 0) * INPUT_STD + INPUT_MEAN
    img = np.clip(np.round(img * 255), 0, 255).astype(np.uint8)
    S = img.shape[0]
    big = cv2.resize(img, (S * scale, S * scale), interpolation=cv2.INTER_NEAREST)
    for key, colour in (("mask_full", _FULL), ("mask_visible", _VISIBLE)):
        m = cv2.resize(item[key].numpy().astype(np.uint8), (S * scale, S * scale),
                       interpolation=cv2.INTER_NEAREST)
        contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(big, contours, -1, colour, 1)
    uv = np.clip((item["keypoints"].numpy() + 0.5) * scale - 0.5, 0, S * scale - 1)
    roi = item["roi"].numpy() > 0
    for (u, v), r in zip(np.round(uv).astype(int), roi):
        cv2.circle(big, (int(u), int(v)), max(1, scale), _IN_ROI if r else _OUT_ROI, -1)
    return big


def label_grid(dataset: KeypointCropDataset, indices: Sequence[int], cols: int = 4,
               scale: int = 2) -> np.ndarray:
    """RGB uint8 grid of :func:`draw_item` pictures of ``indices``, captioned with the
    index and visibility."""
    if not len(indices):
        raise ValueError("indices: expected at least one item index")
    tiles = []
    for i in indices:
        item = dataset[int(i)]
        tile = draw_item(item, scale)
        cv2.putText(tile, f"{int(i)} v={float(item['visibility']):.2f}", (3, 12),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(np.pad(tile, ((2, 2), (2, 2), (0, 0))))
    cols = max(1, min(cols, len(tiles)))
    rows = -(-len(tiles) // cols)
    tiles += [np.zeros_like(tiles[0])] * (rows * cols - len(tiles))
    return np.concatenate([np.concatenate(tiles[r * cols:(r + 1) * cols], axis=1)
                           for r in range(rows)], axis=0)
