"""Progressive binary cell codes for keypoint locations (CheckerPose-style), in NumPy.

A crop of ``crop_size`` pixels is divided into a 2^L x 2^L grid. A keypoint's x (and y)
cell index at level L is ``floor((u + 0.5) / cell)`` with ``cell = crop_size / 2^L``,
clipped to [0, 2^L - 1]; its code is that index written with L bits, most significant
first. The first l bits alone give the index on the coarser 2^l grid, so a network can
predict bits coarse to fine. Decoding returns the *centre* of the cell (not its corner:
CheckerPose's half-cell bias, DESIGN.md §7): ``u = (index + 0.5) * cell - 0.5``.

Shapes: locations (..., 2) crop pixels (u, v); codes (..., 2, L) in {0, 1}, axis -2 is
(x, y), axis -1 the bit level, MSB first.

:func:`expected_locations` decodes bit *probabilities* instead: the expected cell centre
when each bit is 1 with its probability. A location is linear in its bits, so the
expectation is the decoding with every bit replaced by its probability. Near a cell border
of a coarse level the binary code flips every finer bit (index 15 = 01111, 16 = 10000): a
network unsure there gives probabilities near 1/2 on all of them, whose expectation lands
near the border, where thresholding each bit lands anywhere in the two cells.
"""

from __future__ import annotations

import numpy as np

__all__ = ["encode_locations", "decode_codes", "cell_indices", "bits_to_indices",
           "expected_locations"]


def _check_levels(levels: int, crop_size: int) -> None:
    if not (1 <= int(levels) <= 16):
        raise ValueError(f"levels: expected an integer in [1, 16], got {levels}")
    if crop_size <= 0:
        raise ValueError(f"crop_size: expected a positive size in pixels, got {crop_size}")


def cell_indices(uv_crop: np.ndarray, crop_size: int, levels: int) -> np.ndarray:
    """Integer cell indices (..., 2) on the 2^levels grid for crop pixels (..., 2)."""
    _check_levels(levels, crop_size)
    uv = np.asarray(uv_crop, dtype=np.float64)
    if uv.shape[-1] != 2:
        raise ValueError(f"uv_crop: expected shape (..., 2), got {uv.shape}")
    n_cells = 2**levels
    cell = crop_size / n_cells
    idx = np.floor((np.nan_to_num(uv, nan=-1.0) + 0.5) / cell)
    return np.clip(idx, 0, n_cells - 1).astype(np.int64)


def encode_locations(uv_crop: np.ndarray, crop_size: int, levels: int) -> np.ndarray:
    """Binary codes (..., 2, levels) uint8, MSB first, for crop-pixel locations (..., 2).

    Locations outside the crop are clipped to the border cell; whether a keypoint is in
    the crop is the separate ROI bit.
    """
    idx = cell_indices(uv_crop, crop_size, levels)
    shifts = np.arange(levels - 1, -1, -1)
    return ((idx[..., None] >> shifts) & 1).astype(np.uint8)


def bits_to_indices(codes: np.ndarray) -> np.ndarray:
    """Integer indices (..., 2) from hard bits (..., 2, l), MSB first."""
    codes = np.asarray(codes)
    levels = codes.shape[-1]
    weights = 2 ** np.arange(levels - 1, -1, -1)
    return (codes.astype(np.int64) * weights).sum(axis=-1)


def decode_codes(codes: np.ndarray, crop_size: int) -> np.ndarray:
    """Crop-pixel cell centres (..., 2) from hard bits (..., 2, l), any number of levels l."""
    codes = np.asarray(codes)
    if codes.ndim < 2 or codes.shape[-2] != 2:
        raise ValueError(f"codes: expected shape (..., 2, levels), got {codes.shape}")
    levels = codes.shape[-1]
    _check_levels(levels, crop_size)
    cell = crop_size / 2**levels
    return (bits_to_indices(codes) + 0.5) * cell - 0.5


def expected_locations(probabilities: np.ndarray, crop_size: int) -> np.ndarray:
    """Expected crop-pixel cell centres (..., 2) from bit probabilities (..., 2, l) in [0, 1].

    Equals :func:`decode_codes` for probabilities in {0, 1}; the bits are treated as
    independent (the expectation of a sum needs no more).
    """
    prob = np.asarray(probabilities, dtype=np.float64)
    if prob.ndim < 2 or prob.shape[-2] != 2:
        raise ValueError(f"probabilities: expected shape (..., 2, levels), got {prob.shape}")
    levels = prob.shape[-1]
    _check_levels(levels, crop_size)
    if np.any((prob < 0) | (prob > 1)):
        raise ValueError("probabilities: expected values in [0, 1]")
    cell = crop_size / 2**levels
    weights = cell * 2.0 ** np.arange(levels - 1, -1, -1)
    return prob @ weights + 0.5 * cell - 0.5
