"""RANSAC helpers: sample generation and adaptive iteration counts, all vectorised."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["all_pairs", "sample_pairs", "sample_subsets", "ransac_iterations"]


def all_pairs(n: int) -> np.ndarray:
    """All unordered index pairs (i < j) of n items, (n (n - 1) / 2, 2) int, in lexical order."""
    i, j = np.triu_indices(n, k=1)
    return np.stack([i, j], axis=1)


def sample_pairs(rng: np.random.Generator, n: int, count: int) -> np.ndarray:
    """``count`` distinct unordered pairs of n items (all of them if count exceeds that)."""
    pairs = all_pairs(n)
    if count >= len(pairs):
        return pairs
    return pairs[np.sort(rng.choice(len(pairs), size=count, replace=False))]


def sample_subsets(rng: np.random.Generator, n: int, k: int, count: int) -> np.ndarray:
    """``count`` random k-subsets of range(n), indices distinct within a row, (count, k) int.

    For n well above k rows are drawn with replacement in one batch and rows with a
    repeated index are rejected (cheap); otherwise each row is the k smallest of n
    uniform keys.
    """
    if not 0 < k <= n:
        raise ValueError(f"k: expected 0 < k <= n = {n}, got {k}")
    if count <= 0:
        return np.zeros((0, k), dtype=np.int64)
    if n < 3 * k:
        return np.argsort(rng.random((count, n)), axis=1)[:, :k]
    rows = []
    have = 0
    while have < count:
        draw = rng.integers(0, n, size=(int(1.25 * (count - have)) + 8, k))
        s = np.sort(draw, axis=1)
        ok = np.all(s[:, 1:] != s[:, :-1], axis=1)
        rows.append(draw[ok])
        have += int(ok.sum())
    return np.concatenate(rows)[:count]


def ransac_iterations(inlier_ratio: float, sample_size: int, confidence: float) -> int:
    """Iterations needed to draw one all-inlier sample with the given confidence."""
    inlier_ratio = min(max(inlier_ratio, 1e-9), 1.0)
    p_good = inlier_ratio**sample_size
    if p_good >= 1.0:
        return 1
    confidence = min(max(confidence, 0.0), 1.0 - 1e-12)
    return max(1, math.ceil(math.log(1.0 - confidence) / math.log1p(-p_good)))
