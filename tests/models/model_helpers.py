"""Small KeypointNet-SAT configurations for fast model tests."""

from __future__ import annotations

import numpy as np

from dkpmv.models import KeypointNetConfig


def small_config(**overrides) -> KeypointNetConfig:
    """A 64 px, 2^4-grid, 16-keypoint network (~78 k parameters)."""
    kw = dict(
        crop_size=64, levels=4, initial_bits=2, num_keypoints=16, stem_width=8,
        widths=[8, 16, 16, 32], blocks=[1, 1, 1, 1], decoder_widths=[16, 16, 16],
        node_dim=32, knn=8, num_heads=4, initial_gnn_layers=1, refine_gnn_layers=1,
        mask_head=False,
    )
    kw.update(overrides)
    return KeypointNetConfig(**kw)


def random_keypoints(n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) mm keypoints, Gaussian blob of 50 mm std."""
    return np.random.default_rng(seed).normal(size=(n, 3)) * 50.0
