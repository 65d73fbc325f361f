"""Batched inference: image + boxes (or crops) -> keypoints in image pixels.

Crops are made exactly as in training (``crop_window_from_box``, ``extract_crop``,
``to_network_input``); predicted crop pixels are mapped back through the same
``CropWindow`` map.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dkpmv.data.image_ops import extract_crop, to_network_input
from dkpmv.geometry.crop import CropWindow, crop_window_from_box, crops_to_image
from dkpmv.models.calibration import ConfidenceCalibration
from dkpmv.models.checkpoint import build_model_from_checkpoint, load_checkpoint, unwrap_model
from dkpmv.models.keypoint_net import KeypointNetSAT

__all__ = ["KeypointPrediction", "KeypointPredictor", "default_device"]


def default_device() -> torch.device:
    """``cuda`` when available, else ``cpu``."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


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
    """

    def __init__(self, model: torch.nn.Module, crop_size: int, enlarge: float = 1.5,
                 device: str | torch.device | None = None, batch_size: int = 64,
                 decoding: str | None = None):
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

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device | None = None,
                        batch_size: int = 64, decoding: str | None = None
                        ) -> KeypointPredictor:
        """Predictor for a training checkpoint (contract 5 keys); ``decoding`` as in
        the constructor."""
        ckpt = load_checkpoint(path, map_location="cpu")
        model = build_model_from_checkpoint(ckpt)
        enlarge = float(dict(ckpt["crop_config"]).get("enlarge", 1.5))
        pred = cls(model, model.config.crop_size, enlarge=enlarge, device=device,
                   batch_size=batch_size, decoding=decoding)
        pred.object_name = ckpt["object"]
        if ckpt.get("confidence_calibration") is not None:
            pred.calibration = ConfidenceCalibration.from_dict(ckpt["confidence_calibration"])
        return pred

    @classmethod
    def from_pretrained(cls, object_name: str, device: str | torch.device | None = None,
                        batch_size: int = 64, decoding: str | None = None
                        ) -> KeypointPredictor:
        """Predictor for the shipped weights of ``object_name`` (``weights/<object>.pt``,
        checked against ``weights/manifest.json``; see :mod:`dkpmv.models.zoo`)."""
        from dkpmv.models.zoo import pretrained_checkpoint

        return cls.from_checkpoint(pretrained_checkpoint(object_name), device=device,
                                   batch_size=batch_size, decoding=decoding)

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
        shape = (0, self.crop_size, self.crop_size) + image.shape[2:]
        crops = (np.stack([extract_crop(image, w) for w in windows]) if windows
                 else np.zeros(shape, np.uint8))
        return self.predict_crops(crops, windows)
