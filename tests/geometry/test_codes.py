"""NumPy binary cell codes (dkpmv.geometry.codes): round trips, coarse prefixes and the
expected location under bit probabilities."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.geometry.codes import (
    cell_indices,
    decode_codes,
    encode_locations,
    expected_locations,
)


@settings(max_examples=40, deadline=None)
@given(levels=st.integers(1, 8), size_exp=st.integers(0, 3), seed=st.integers(0, 2**31 - 1))
def test_decode_encode_round_trip_and_prefixes(levels, size_exp, seed):
    crop = 2**levels * 2**size_exp
    uv = np.random.default_rng(seed).uniform(-0.5, crop - 0.5, size=(6, 2))
    codes = encode_locations(uv, crop, levels)
    centres = decode_codes(codes, crop)
    np.testing.assert_array_equal(encode_locations(centres, crop, levels), codes)
    # certain bits: the expectation is the decoded centre
    np.testing.assert_allclose(expected_locations(codes.astype(float), crop), centres,
                               atol=1e-9)
    for level in range(1, levels + 1):  # the first l bits give the 2^l grid's cell
        cell = crop / 2**level
        assert np.all(np.abs(decode_codes(codes[..., :level], crop) - uv) <= cell / 2 + 1e-9)
        np.testing.assert_array_equal(
            cell_indices(decode_codes(codes[..., :level], crop), crop, level),
            cell_indices(uv, crop, level))


@settings(max_examples=40, deadline=None)
@given(levels=st.integers(1, 8), seed=st.integers(0, 2**31 - 1))
def test_expected_location_is_the_mean_over_every_cell(levels, seed):
    """The expectation under independent bits = the probability-weighted mean of all 2^L
    cell centres, and it stays inside the extent of the cells."""
    crop = 2**levels * 4
    p = np.random.default_rng(seed).uniform(0, 1, size=(2, levels))
    cells = (np.arange(2**levels)[:, None] >> np.arange(levels - 1, -1, -1)) & 1  # (C, L)
    prob = np.prod(np.where(cells[None], p[:, None], 1 - p[:, None]), axis=-1)  # (2, C)
    centres = decode_codes(np.broadcast_to(cells[:, None, :], (len(cells), 2, levels)), crop)
    np.testing.assert_allclose(expected_locations(p, crop),
                               (prob.T * centres).sum(axis=0), atol=1e-9)
    cell = crop / 2**levels
    assert np.all(expected_locations(p, crop) >= cell / 2 - 0.5 - 1e-9)
    assert np.all(expected_locations(p, crop) <= crop - cell / 2 - 0.5 + 1e-9)


def test_expected_location_at_a_coarse_border_stays_near_it():
    """Index 15 (01111) vs 16 (10000) on a 2^5 grid of a 64 px crop: a network unsure of
    every bit there (p = 1/2) is placed between them, where thresholding either way
    costs up to half the crop."""
    p = np.full((2, 5), 0.5)
    np.testing.assert_allclose(expected_locations(p, 64), [31.5, 31.5])
    border = np.array([[0.45, 0.55, 0.55, 0.55, 0.55]] * 2)  # leaning to 01111
    assert np.all(np.abs(expected_locations(border, 64) - 31.5) < 3.3)


def test_expected_locations_reject_bad_input():
    with pytest.raises(ValueError, match="probabilities: expected shape"):
        expected_locations(np.zeros((4, 3, 2)), 64)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        expected_locations(np.full((2, 5), 1.5), 64)
