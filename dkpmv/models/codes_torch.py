"""Torch decoding of the binary codes of :mod:`dkpmv.geometry.codes` (same
conventions, on tensors; encoding happens once, in NumPy, when labels are made).

Cell index at level l = floor((u + 0.5) / cell), cell = S / 2^l; codes (..., 2, l) MSB
first; decoding returns the cell centre u = (index + 0.5) * cell - 0.5.
"""

from __future__ import annotations

import torch

__all__ = ["bits_to_indices", "cell_centres", "decode_codes", "expected_locations"]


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


def expected_locations(bit_logits: torch.Tensor, crop_size: int) -> torch.Tensor:
    """Expected crop-pixel cell centres (..., 2) float32 from bit logits (..., 2, l): each
    bit is 1 with probability sigmoid(logit) (:func:`dkpmv.geometry.codes.expected_locations`)."""
    if bit_logits.ndim < 2 or bit_logits.shape[-2] != 2:
        raise ValueError(f"bit_logits: expected shape (..., 2, levels), got "
                         f"{tuple(bit_logits.shape)}")
    levels = bit_logits.shape[-1]
    cell = crop_size / 2**levels
    weights = cell * 2.0 ** torch.arange(levels - 1, -1, -1, device=bit_logits.device,
                                         dtype=torch.float32)
    return torch.sigmoid(bit_logits.float()) @ weights + (0.5 * cell - 0.5)
