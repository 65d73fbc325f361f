"""dkpmv.data.frame_cache: arrays kept within the byte budget, read-only, loaded once."""

import numpy as np
import pytest

from dkpmv.data.frame_cache import FrameCache


def test_frames_are_kept_until_the_budget_is_full_and_loaded_once():
    calls = []

    def loader(k):
        def load():
            calls.append(k)
            return np.zeros((512, 512), np.uint8), np.zeros((512, 256), np.uint16)  # 0.5 MB
        return load

    cache = FrameCache(budget_mb=1.2)
    for _ in range(3):
        for k in range(4):
            image, ids = cache.get(k, loader(k))
            assert image.shape == (512, 512) and ids.dtype == np.uint16
    assert len(cache) == 2 and cache.nbytes == 2**20  # frames 0 and 1; 2 and 3 do not fit
    assert calls.count(0) == calls.count(1) == 1 and calls.count(2) == calls.count(3) == 3
    kept, _ = cache.get(0, loader(0))
    with pytest.raises(ValueError, match="read-only"):
        kept[0, 0] = 1
    fresh, _ = cache.get(3, loader(3))
    fresh[0, 0] = 1  # not cached: the caller's own array


def test_zero_budget_keeps_nothing_and_negative_is_an_error():
    cache = FrameCache(0.0)
    cache.get("a", lambda: (np.ones(3),))
    assert len(cache) == 0 and cache.nbytes == 0
    with pytest.raises(ValueError, match="data.frame_cache_mb"):
        FrameCache(-1.0, name="data.frame_cache_mb")
