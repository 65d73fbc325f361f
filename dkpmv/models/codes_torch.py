"""Torch decoding of the binary codes of :mod:`dkpmv.geometry.codes` (same
conventions, on tensors; encoding happens once, in NumPy, when labels are made).

Cell index at level l = floor((u + 0.5) / cell), cell = S / 2^l; codes (..., 2, l) MSB
first; decoding returns the cell centre u = (index + 0.5) * cell - 0.5.
"""

from __future__ import annotations

import torch

__all__ = ["bits_to_indices", "cell_centres", "decode_codes"]


def bits_to_indices(bits: torch.Tensor) -> torch.Tensor:
    """Integer indices (..., 2) int64 from hard bits (..., 2, l) (any numeric dtype)."""
    levels = bits.shape[-1]
    weights = 2 ** torch.arange(levels - 1, -1, -1, device=bits.device, dtype=torch.int64)
    return (bits.to(torch.int64) * weights).sum(dim=-1)


def cell_centres(indices: torch.Tensor, levels: int, crop_size: int) -> torch.Tensor:
    """Crop-pixel centres (float32) of integer cell indices on the 2^levels grid."""
    cell = crop_size / 2**levels
    return (indices.to(torch.float32) + 0.5) * cell - 0.5


def decode_codes(bits: torch.Tensor, crop_size: int) -> torch.Tensor:
    """Crop-pixel cell centres (..., 2) from hard bits (..., 2, l)."""
    if bits.ndim < 2 or bits.shape[-2] != 2:
        raise ValueError(f"bits: expected shape (..., 2, levels), got {tuple(bits.shape)}")
    return cell_centres(bits_to_indices(bits), bits.shape[-1], crop_size)

