"""A byte-bounded in-memory cache of decoded training frames (NumPy only).

Training datasets read one frame per crop or canvas, every epoch; decoding its PNGs is
most of an item's cost (the keypoint crops: 19 -> 6.7 ms per crop with the frames kept).
:class:`FrameCache` keeps the arrays a loader returns until a byte budget is filled, then
stops adding (no eviction: a training set either fits or is partly read from disk each
time, and which frames stay does not change). Cached arrays are read-only, so an item
that writes into one fails loudly instead of corrupting later items. Per process: each
DataLoader worker fills its own.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable

import numpy as np

__all__ = ["FrameCache"]


class FrameCache:
    """Arrays per key, kept while their total size stays within ``budget_mb``.

    Args:
        budget_mb: megabytes (2^20 bytes) of arrays to keep; 0 = keep nothing.
        name: what the budget is called in errors (e.g. ``data.frame_cache_mb``).
    """

    def __init__(self, budget_mb: float = 0.0, name: str = "frame_cache_mb") -> None:
        if not budget_mb >= 0:
            raise ValueError(f"{name}: expected >= 0 MB, got {budget_mb}")
        self.budget_bytes = int(budget_mb * 2**20)
        self.nbytes = 0
        self._arrays: dict[Hashable, tuple[np.ndarray, ...]] = {}

    def __len__(self) -> int:
        return len(self._arrays)

    def get(self, key: Hashable, load: Callable[[], tuple[np.ndarray, ...]]
            ) -> tuple[np.ndarray, ...]:
        """The arrays of ``key``: cached, or ``load()`` (kept when they fit the budget)."""
        cached = self._arrays.get(key)
        if cached is not None:
            return cached
        arrays = tuple(load())
        size = sum(a.nbytes for a in arrays)
        if self.nbytes + size <= self.budget_bytes:
            for a in arrays:
                a.setflags(write=False)
            self._arrays[key] = arrays
            self.nbytes += size
        return arrays
