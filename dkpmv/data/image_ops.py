"""Crop extraction and network input normalisation, shared by training and inference.

Training crops (``dkpmv.data.crops``) and the predictor (``dkpmv.models``) both go through
these two functions, so a crop seen at inference is made exactly as in training.
One channel order everywhere: RGB (grayscale is repeated to 3 channels).
"""

from __future__ import annotations

import cv2
import numpy as np

from dkpmv.geometry.crop import CropWindow

__all__ = ["extract_crop", "to_network_input", "INPUT_MEAN", "INPUT_STD"]

#: Per-channel normalisation of [0, 1] intensities (no ImageNet statistics: the backbone
#: is trained from scratch on renders of grey metal, so a symmetric range suits it).
INPUT_MEAN = 0.5
INPUT_STD = 0.25


def extract_crop(image: np.ndarray, window: CropWindow, interpolation: int = cv2.INTER_LINEAR
                 ) -> np.ndarray:
    """Resample the square ``window`` of ``image`` to (size, size[, C]), zero outside.

    Args:
        image: (H, W) grayscale or (H, W, 3) RGB, uint8 or float.
        window: the crop window in image pixels.
    """
    image = np.asarray(image)
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (1, 3)):
        raise ValueError(f"image: expected shape (H, W) or (H, W, 3), got {image.shape}")
    A = window.affine_image_to_crop()
    return cv2.warpAffine(
        image, A, (window.size, window.size), flags=interpolation,
        borderMode=cv2.BORDER_CONSTANT, borderValue=0,
    )


def to_network_input(crops: np.ndarray) -> np.ndarray:
    """Normalise uint8 crops for the network.

    Args:
        crops: (S, S), (S, S, 3), (B, S, S) or (B, S, S, 3) uint8 (or float in [0, 255]).

    Returns:
        float32 (3, S, S) or (B, 3, S, S): ``(x / 255 - INPUT_MEAN) / INPUT_STD``.
    """
    x = np.asarray(crops, dtype=np.float32) / 255.0
    single = False
    if x.ndim == 2 or (x.ndim == 3 and x.shape[-1] == 3):
        x = x[None]
        single = True
    if x.ndim == 3:  # (B, S, S) grayscale
        x = np.repeat(x[..., None], 3, axis=-1)
    if x.ndim != 4 or x.shape[-1] != 3:
        raise ValueError(f"crops: expected (B, S, S) or (B, S, S, 3), got {np.shape(crops)}")
    x = (x - INPUT_MEAN) / INPUT_STD
    x = np.ascontiguousarray(np.transpose(x, (0, 3, 1, 2)))
    return x[0] if single else x
