"""Torch decoding of binary codes agrees with the NumPy reference (dkpmv.geometry.codes)."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.geometry import codes as bc
from dkpmv.models import codes_torch as ct


@settings(max_examples=40, deadline=None)
@given(
    levels=st.integers(1, 8),
    size_exp=st.integers(0, 3),
    seed=st.integers(0, 2**31 - 1),
)
def test_encode_decode_match_numpy(levels, size_exp, seed):
    crop = 2**levels * 2**size_exp
    rng = np.random.default_rng(seed)
    uv = rng.uniform(-3.0, crop + 3.0, size=(5, 7, 2))
    uv[0, 0] = [-0.5, crop - 0.5 - 1e-9]  # the two extent borders
    codes_np = bc.encode_locations(uv, crop, levels)
    codes_t = torch.from_numpy(codes_np).float()  # labels reach the network as floats
    dec_np = bc.decode_codes(codes_np, crop)
    dec_t = ct.decode_codes(codes_t, crop)
    np.testing.assert_allclose(dec_t.numpy(), dec_np, atol=1e-5)
    # Round trip: a cell centre re-encodes to the same code, and any in-crop point is
    # within half a cell of its decoded centre.
    np.testing.assert_array_equal(bc.encode_locations(dec_t.double().numpy(), crop, levels),
                                  codes_np)
    inside = np.all((uv >= -0.5) & (uv < crop - 0.5), axis=-1)
    cell = crop / 2**levels
    assert np.all(np.abs(dec_np - uv)[inside] <= cell / 2 + 1e-9)


def test_prefix_decodes_to_coarse_cell_centre():
    uv = torch.tensor([[10.3, 200.0]])
    codes = torch.from_numpy(bc.encode_locations(uv.double().numpy(), 256, 6))
    for level in range(1, 7):
        coarse = ct.decode_codes(codes[..., :level], 256)
        cell = 256 / 2**level
        assert torch.all((coarse - uv).abs() <= cell / 2)
    np.testing.assert_allclose(ct.cell_centres(torch.tensor([0, 63]), 6, 256), [1.5, 253.5])


def test_decode_rejects_bad_shape():
    with pytest.raises(ValueError, match="bits"):
        ct.decode_codes(torch.zeros(4, 3, 2), 64)


def test_expected_locations_match_numpy():
    logits = torch.randn(3, 7, 2, 5, generator=torch.Generator().manual_seed(0)) * 3
    np.testing.assert_allclose(ct.expected_locations(logits, 64).numpy(),
                               bc.expected_locations(torch.sigmoid(logits).double().numpy(), 64),
                               atol=1e-4)
    with pytest.raises(ValueError, match="bit_logits"):
        ct.expected_locations(torch.zeros(4, 3, 2), 64)
