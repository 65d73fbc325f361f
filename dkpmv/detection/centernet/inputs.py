"""Images to CenterNet input: colour conversion, resizing, normalisation and padding."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from dkpmv.detection.centernet.config import PreprocessConfig

__all__ = ["PreparedBatch", "preprocess_images"]


@dataclass
class PreparedBatch:
    """Network input of a list of images.

    Fields:
        tensor: (B, C, H', W') float32, padded to the size divisor.
        scale: factor applied to every image (network px = (image px + 0.5) x scale - 0.5).
        sizes: per image (W, H) before padding, in network px.
    """

    tensor: torch.Tensor
    scale: float
    sizes: list[tuple[int, int]] = field(default_factory=list)


def preprocess_images(images: Sequence[np.ndarray], pre: PreprocessConfig,
                      scale: float | None = None) -> PreparedBatch:
    """Normalised, padded network input of (H, W) gray or (H, W, 3) RGB uint8 images.

    Args:
        images: the views (any sizes; padded to the largest).
        pre: the checkpoint's preprocessing.
        scale: resize factor; None = ``pre.train_width / width of the first image`` (1 when
            ``train_width`` is None).
    """
    import cv2

    if not len(images):
        raise ValueError("images: expected at least one image")
    arrs = []
    for i, im in enumerate(images):
        a = np.asarray(im)
        if a.ndim == 3 and a.shape[2] == 1:
            a = a[..., 0]
        if a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
            raise ValueError(f"images[{i}]: expected (H, W) or (H, W, 3), got {a.shape}")
        if pre.grayscale and a.ndim == 3:
            a = cv2.cvtColor(np.ascontiguousarray(a), cv2.COLOR_RGB2GRAY)
        elif not pre.grayscale and a.ndim == 2:
            a = np.repeat(a[..., None], 3, axis=2)
        arrs.append(a)
    if scale is None:
        scale = 1.0 if not pre.train_width else float(pre.train_width) / arrs[0].shape[1]
    if abs(scale - 1.0) > 1e-9:
        arrs = [cv2.resize(a, (max(1, round(a.shape[1] * scale)), max(1, round(a.shape[0] *
                                                                                 scale))),
                           interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
                for a in arrs]
    d = int(pre.size_divisor)
    Hp = max(-(-a.shape[0] // d) * d for a in arrs)
    Wp = max(-(-a.shape[1] // d) * d for a in arrs)
    C = pre.channels
    x = np.zeros((len(arrs), Hp, Wp, C), np.float32)
    for i, a in enumerate(arrs):
        x[i, :a.shape[0], :a.shape[1]] = (a.reshape(a.shape[0], a.shape[1], C)
                                          .astype(np.float32) / 255.0)
    x = (x - pre.mean) / pre.std  # the padding is intensity 0 (black)
    tensor = torch.from_numpy(np.ascontiguousarray(x.transpose(0, 3, 1, 2)))
    return PreparedBatch(tensor=tensor, scale=float(scale),
                         sizes=[(a.shape[1], a.shape[0]) for a in arrs])
