"""Torch counterparts of :mod:`dkpmv.models.binary_codes` (same conventions, on tensors).

Cell index at level l = floor((u + 0.5) / cell), cell = S / 2^l; codes (..., 2, l) MSB
first; decoding returns the cell centre u = (index + 0.5) * cell - 0.5.
"""

from __future__ import annotations

import torch

__all__ = ["bits_to_indices", "cell_centres", "decode_codes", "encode_locations"]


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


def encode_locations(uv_crop: torch.Tensor, crop_size: int, levels: int) -> torch.Tensor:
    """Codes (..., 2, levels) float32 in {0, 1} for crop pixels (..., 2), border-clipped."""
    n_cells = 2**levels
    cell = crop_size / n_cells
    uv = torch.nan_to_num(uv_crop.to(torch.float64), nan=-1.0)
    idx = torch.floor((uv + 0.5) / cell)
    idx = idx.clamp(0, n_cells - 1).to(torch.int64)
    shifts = torch.arange(levels - 1, -1, -1, device=uv_crop.device)
    return ((idx[..., None] >> shifts) & 1).to(torch.float32)
