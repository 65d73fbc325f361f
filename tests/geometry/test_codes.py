"""NumPy binary cell codes (dkpmv.geometry.codes): round trips and coarse prefixes."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.geometry.codes import cell_indices, decode_codes, encode_locations


@settings(max_examples=40, deadline=None)
@given(levels=st.integers(1, 8), size_exp=st.integers(0, 3), seed=st.integers(0, 2**31 - 1))
def test_decode_encode_round_trip_and_prefixes(levels, size_exp, seed):
    crop = 2**levels * 2**size_exp
    uv = np.random.default_rng(seed).uniform(-0.5, crop - 0.5, size=(6, 2))
    codes = encode_locations(uv, crop, levels)
    centres = decode_codes(codes, crop)
    np.testing.assert_array_equal(encode_locations(centres, crop, levels), codes)
    for level in range(1, levels + 1):  # the first l bits give the 2^l grid's cell
        cell = crop / 2**level
        assert np.all(np.abs(decode_codes(codes[..., :level], crop) - uv) <= cell / 2 + 1e-9)
        np.testing.assert_array_equal(
            cell_indices(decode_codes(codes[..., :level], crop), crop, level),
            cell_indices(uv, crop, level))
