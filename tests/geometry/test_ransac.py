import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.geometry.ransac import all_pairs, ransac_iterations, sample_pairs, sample_subsets


def test_all_pairs():
    p = all_pairs(4)
    assert p.tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
    assert len(all_pairs(8)) == 28


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(3, 300), st.integers(1, 200))
def test_subsets_are_distinct_and_in_range(seed, n, count):
    idx = sample_subsets(np.random.default_rng(seed), n, 3, count)
    assert idx.shape == (count, 3)
    assert idx.min() >= 0 and idx.max() < n
    s = np.sort(idx, axis=1)
    assert np.all(s[:, 1:] != s[:, :-1])


def test_subsets_deterministic_and_pairs_sampled():
    a = sample_subsets(np.random.default_rng(7), 100, 3, 50)
    b = sample_subsets(np.random.default_rng(7), 100, 3, 50)
    np.testing.assert_array_equal(a, b)
    p = sample_pairs(np.random.default_rng(0), 12, 10)
    assert p.shape == (10, 2) and len({tuple(x) for x in p}) == 10 and np.all(p[:, 0] < p[:, 1])
    assert len(sample_pairs(np.random.default_rng(0), 4, 100)) == 6
    with pytest.raises(ValueError, match="k"):
        sample_subsets(np.random.default_rng(0), 2, 3, 5)


def test_ransac_iterations():
    assert ransac_iterations(1.0, 3, 0.99) == 1
    assert ransac_iterations(0.5, 3, 0.99) == 35  # log(0.01) / log(1 - 0.125)
    assert ransac_iterations(0.1, 3, 0.99) > ransac_iterations(0.5, 3, 0.99)
