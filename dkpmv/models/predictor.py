"""Batched inference: image + boxes (or crops) -> keypoints in image pixels.

Crops are made exactly as in training (``crop_window_from_box``, ``extract_crop``,
``to_network_input``); predicted crop pixels are mapped back through the same
``CropWindow`` map.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dkpmv.data.image_ops import extract_crop, to_network_input
from dkpmv.geometry.crop import CropWindow, crop_window_from_box, crops_to_image, images_to_crops
from dkpmv.models.calibration import ConfidenceCalibration
from dkpmv.models.checkpoint import build_model_from_checkpoint, load_checkpoint, unwrap_model
from dkpmv.models.keypoint_net import KeypointNetSAT

__all__ = ["KeypointPrediction", "KeypointPredictor", "TestTimeAugmentation", "default_device"]


def default_device() -> torch.device:
    """``cuda`` when available, else ``cpu``."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


@dataclass(frozen=True)
class TestTimeAugmentation:
    """Several crops per detection at inference, fused per keypoint in image pixels.

    Each detection is cropped with its own window and with copies of it shifted by
    ``shift`` window sides along x and y (``pattern="cross"``: 4 copies, ``"grid"``: the 8
    of a 3 x 3 grid) and, for every entry of ``scales`` other than 1, with the window's
    side scaled by it; the network runs on all of them in one batch. A keypoint's location
    is the coordinate-wise median of its image-pixel predictions over the crops in which
    it is predicted visible (over all crops when it is visible in none), its ROI
    probability and confidence are the means. The crops see the part at other positions
    and scales, so an error of the codes' coarse bits, which depends on where the
    keypoint falls in the crop's grid, is out-voted.

    Attributes:
        pattern: ``"none"``, ``"cross"`` or ``"grid"``.
        shift: the shift, in window sides (> 0, < 0.5).
        scales: window side factors (> 0); 1 is the unscaled window.
    """

    pattern: str = "none"
    shift: float = 0.1
    scales: tuple[float, ...] = (1.0,)

    def __post_init__(self):
        if self.pattern not in ("none", "cross", "grid"):
            raise ValueError(f"tta.pattern: expected 'none', 'cross' or 'grid', got "
                             f"{self.pattern!r}")
        if not 0 < float(self.shift) < 0.5:
            raise ValueError(f"tta.shift: expected a fraction of the window in (0, 0.5), got "
                             f"{self.shift}")
        scales = tuple(float(x) for x in self.scales)
        if not scales or any(not x > 0 for x in scales):
            raise ValueError(f"tta.scales: expected a non-empty list of factors > 0, got "
                             f"{self.scales!r}")
        object.__setattr__(self, "scales", scales)

    def offsets(self) -> np.ndarray:
        """(K, 3) window changes (dx, dy in window sides, side factor); row 0 = identity."""
        d = float(self.shift)
        shifts = [(0.0, 0.0)]
        if self.pattern == "cross":
            shifts += [(d, 0.0), (-d, 0.0), (0.0, d), (0.0, -d)]
        elif self.pattern == "grid":
            shifts += [(x, y) for y in (-d, 0.0, d) for x in (-d, 0.0, d) if (x, y) != (0, 0)]
        rows = [(x, y, 1.0) for x, y in shifts]
        rows += [(0.0, 0.0, s) for s in self.scales if s != 1.0]
        return np.asarray(rows, dtype=np.float64)

    @property
    def copies(self) -> int:
        """K, the crops per detection."""
        return len(self.offsets())


@dataclass
class KeypointPrediction:
    """Predictions for M crops and N keypoints (NumPy).

    Attributes:
        keypoints: (M, N, 2) float64 image pixels (crop pixels when no windows were given).
        visible: (M, N) bool, ROI probability > 0.5.
        roi_prob: (M, N) float32 ROI-bit probability.
        confidence: (M, N) float32 in [0, 1] (ROI prob x bit certainty).
        keypoints_crop: (M, N, 2) float32 crop pixels.
        windows: (M, 4) float64 crop windows (cx, cy, side, size), or None.
        weights: (M, N) float64 solver weights in (0, 1]: the inverse-variance weights of
            the checkpoint's confidence calibration (:mod:`dkpmv.models.calibration`), or
            None when the checkpoint has none (the pipeline then weighs by confidence).
    """

    keypoints: np.ndarray
    visible: np.ndarray
    roi_prob: np.ndarray
    confidence: np.ndarray
    keypoints_crop: np.ndarray
    windows: np.ndarray | None = None
    weights: np.ndarray | None = None

    def __len__(self) -> int:
        return self.keypoints.shape[0]


class KeypointPredictor:
    """Runs a KeypointNetSAT on crops around boxes, in inference mode, batched.

    Args:
        model: the network (any wrapper is unwrapped); moved to ``device`` and set to eval.
        crop_size: the crop side the model was trained on (must equal its config's).
        enlarge: box enlargement used to make crops (the training CropConfig.enlarge).
        device: torch device; default ``cuda`` when available, else ``cpu``.
        batch_size: crops per forward pass.
        decoding: ``"expectation"`` or ``"hard"`` overrides the model config's
            ``decoding`` (how bits become locations); None keeps it.
        tta: test-time augmentation of :meth:`predict` (None: one crop per detection).
    """

    def __init__(self, model: torch.nn.Module, crop_size: int, enlarge: float = 1.5,
                 device: str | torch.device | None = None, batch_size: int = 64,
                 decoding: str | None = None, tta: TestTimeAugmentation | None = None):
        net = unwrap_model(model)
        if int(crop_size) != net.config.crop_size:
            raise ValueError(
                f"crop_size: the model expects {net.config.crop_size} px crops, got {crop_size}"
            )
        if batch_size < 1:
            raise ValueError(f"batch_size: expected >= 1, got {batch_size}")
        if decoding is not None:  # validated by the config
            net.config = dataclasses.replace(net.config, decoding=str(decoding))
        self.device = torch.device(device) if device is not None else default_device()
        self.model: KeypointNetSAT = net.to(self.device).eval()
        self.crop_size = int(crop_size)
        self.enlarge = float(enlarge)
        self.batch_size = int(batch_size)
        self.object_name: str | None = None
        self.calibration: ConfidenceCalibration | None = None
        if tta is not None and not isinstance(tta, TestTimeAugmentation):
            raise ValueError(f"tta: expected a TestTimeAugmentation or None, got "
                             f"{type(tta).__name__}")
        self.tta = tta if tta is not None and tta.copies > 1 else None

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device | None = None,
                        batch_size: int = 64, decoding: str | None = None,
                        tta: TestTimeAugmentation | None = None) -> KeypointPredictor:
        """Predictor for a training checkpoint (contract 5 keys); ``decoding`` and ``tta``
        as in the constructor."""
        ckpt = load_checkpoint(path, map_location="cpu")
        model = build_model_from_checkpoint(ckpt)
        enlarge = float(dict(ckpt["crop_config"]).get("enlarge", 1.5))
        pred = cls(model, model.config.crop_size, enlarge=enlarge, device=device,
                   batch_size=batch_size, decoding=decoding, tta=tta)
        pred.object_name = ckpt["object"]
        if ckpt.get("confidence_calibration") is not None:
            pred.calibration = ConfidenceCalibration.from_dict(ckpt["confidence_calibration"])
        return pred

    @classmethod
    def from_pretrained(cls, object_name: str, device: str | torch.device | None = None,
                        batch_size: int = 64, decoding: str | None = None,
                        tta: TestTimeAugmentation | None = None) -> KeypointPredictor:
        """Predictor for the shipped weights of ``object_name`` (``weights/<object>.pt``,
        checked against ``weights/manifest.json``; see :mod:`dkpmv.models.zoo`)."""
        from dkpmv.models.zoo import pretrained_checkpoint

        return cls.from_checkpoint(pretrained_checkpoint(object_name), device=device,
                                   batch_size=batch_size, decoding=decoding, tta=tta)

    @property
    def keypoints_3d(self) -> np.ndarray:
        """(N, 3) float64 model keypoints in mm, in the order of the predictions."""
        return self.model.keypoints_3d.detach().cpu().double().numpy()

    def windows_for_boxes(self, boxes: np.ndarray) -> list[CropWindow]:
        """Crop windows for boxes (M, 4) xyxy image pixels."""
        boxes = np.asarray(boxes, dtype=np.float64)
        if boxes.ndim != 2 or boxes.shape[1] != 4:
            raise ValueError(f"boxes: expected shape (M, 4) xyxy, got {boxes.shape}")
        return [crop_window_from_box(b, self.crop_size, self.enlarge) for b in boxes]

    @torch.inference_mode()
    def _run(self, inputs: np.ndarray) -> tuple[np.ndarray, ...]:
        n = self.model.num_keypoints
        m = inputs.shape[0]
        kp = np.empty((m, n, 2), np.float32)
        roi = np.empty((m, n), np.float32)
        conf = np.empty((m, n), np.float32)
        for i in range(0, m, self.batch_size):
            x = torch.from_numpy(inputs[i:i + self.batch_size]).to(self.device)
            out = self.model(x)
            kp[i:i + len(x)] = out.keypoints_crop.float().cpu().numpy()
            roi[i:i + len(x)] = out.roi_prob.float().cpu().numpy()
            conf[i:i + len(x)] = out.confidence.float().cpu().numpy()
        return kp, roi, conf

    def predict_crops(self, crops: np.ndarray,
                      windows: Sequence[CropWindow] | np.ndarray | None = None
                      ) -> KeypointPrediction:
        """Predict on ready crops.

        Args:
            crops: (M, S, S) or (M, S, S, 3) uint8 crops, or (M, 3, S, S) float32 already
                normalised by ``to_network_input``.
            windows: M CropWindows or an (M, 4) array (cx, cy, side, size) to map keypoints
                to image pixels; None keeps crop pixels.
        """
        crops = np.asarray(crops)
        s = self.crop_size
        if crops.ndim == 4 and crops.shape[1:] == (3, s, s) and crops.dtype != np.uint8:
            inputs = np.ascontiguousarray(crops, dtype=np.float32)
        elif crops.ndim in (3, 4) and crops.shape[1:3] == (s, s):
            inputs = to_network_input(crops) if crops.shape[0] else np.zeros((0, 3, s, s),
                                                                             np.float32)
        else:
            raise ValueError(
                f"crops: expected (M, {s}, {s}[, 3]) uint8 or (M, 3, {s}, {s}) float32, "
                f"got {crops.shape} {crops.dtype}"
            )
        m = inputs.shape[0]
        win = None
        if windows is not None:
            win = np.asarray(
                [w.as_array() for w in windows] if not isinstance(windows, np.ndarray)
                else windows, dtype=np.float64,
            ).reshape(-1, 4)
            if win.shape[0] != m:
                raise ValueError(f"windows: expected {m} windows (one per crop), got {len(win)}")
        kp, roi, conf = self._run(inputs)
        keypoints = crops_to_image(kp, win) if win is not None else kp.astype(np.float64)
        return KeypointPrediction(
            keypoints=keypoints, visible=roi > 0.5, roi_prob=roi, confidence=conf,
            keypoints_crop=kp, windows=win,
            weights=None if self.calibration is None else self.calibration.weights(conf),
        )

    def predict(self, image: np.ndarray, boxes: np.ndarray) -> KeypointPrediction:
        """Keypoints of the M instances in ``boxes`` (M, 4) xyxy of ``image`` (H, W[, 3]) uint8."""
        image = np.asarray(image)
        if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
            raise ValueError(f"image: expected shape (H, W) or (H, W, 3), got {image.shape}")
        windows = self.windows_for_boxes(boxes)
        if self.tta is not None and windows:
            return self._predict_augmented(image, windows)
        shape = (0, self.crop_size, self.crop_size) + image.shape[2:]
        crops = (np.stack([extract_crop(image, w) for w in windows]) if windows
                 else np.zeros(shape, np.uint8))
        return self.predict_crops(crops, windows)

    def _predict_augmented(self, image: np.ndarray, windows: list[CropWindow]
                           ) -> KeypointPrediction:
        """:meth:`predict` with ``self.tta``: K crops per window, fused (see
        :class:`TestTimeAugmentation`); ``keypoints_crop`` and ``windows`` are those of the
        unaugmented crops (the fused keypoints mapped into them)."""
        base = np.stack([w.as_array() for w in windows])  # (M, 4)
        off = self.tta.offsets()  # (K, 3)
        K, M = len(off), len(base)
        win = np.repeat(base[None], K, axis=0)  # (K, M, 4)
        win[..., 0] += off[:, None, 0] * base[None, :, 2]
        win[..., 1] += off[:, None, 1] * base[None, :, 2]
        win[..., 2] *= off[:, None, 2]
        win = win.reshape(K * M, 4)
        crops = np.stack([extract_crop(image, CropWindow.from_array(w)) for w in win])
        p = self.predict_crops(crops, win)
        kp = p.keypoints.reshape(K, M, -1, 2)
        roi = p.roi_prob.reshape(K, M, -1)
        vis = roi > 0.5
        masked = np.where(vis[..., None], kp, np.nan)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices: handled below
            fused = np.nanmedian(masked, axis=0)
        fused = np.where(vis.any(axis=0)[..., None], fused, np.median(kp, axis=0))
        roi_mean = roi.mean(axis=0)
        conf = p.confidence.reshape(K, M, -1).mean(axis=0)
        kp_crop = images_to_crops(fused, base).astype(np.float32)
        weights = None if self.calibration is None else self.calibration.weights(conf)
        return KeypointPrediction(
            keypoints=fused, visible=roi_mean > 0.5, roi_prob=roi_mean.astype(np.float32),
            confidence=conf.astype(np.float32), keypoints_crop=kp_crop, windows=base,
            weights=weights,
        )
