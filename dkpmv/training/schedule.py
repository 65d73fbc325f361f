"""Data order and learning-rate schedule shared by both training loops.

- :func:`warmup_cosine_factor`: linear warm-up, then a half cosine to ``min_lr_ratio``.
- :func:`budget_step`: the schedule position of a run with a wall-clock budget
  (``trainer.max_time_min``): the larger of the step and the elapsed budget fraction, so a
  run stopped by time ends at the annealed learning rate.
- :class:`ResumableBatchSampler`: endless seeded batches, sharded over DDP ranks, where
  global batch ``b`` is a pure function of ``(seed, b)`` (exact resume at any step).
- :class:`EpochItems`: a dataset addressed by ``(epoch, index)``, so per-epoch
  augmentation is the same in DataLoader workers, in the main process and after a resume.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch

__all__ = ["EpochItems", "ResumableBatchSampler", "budget_step", "warmup_cosine_factor"]


def warmup_cosine_factor(step: int, max_steps: int, warmup_steps: int,
                         min_lr_ratio: float) -> float:
    """LR multiplier at ``step`` (0-based count of optimiser steps already taken).

    Linear warm-up ``(step + 1) / warmup_steps`` for the first ``warmup_steps`` steps, then
    a half cosine from 1 to ``min_lr_ratio`` at ``max_steps``.
    """
    if warmup_steps > 0 and step < warmup_steps:
        return (step + 1) / warmup_steps
    span = max(max_steps - warmup_steps, 1)
    t = min(max(step - warmup_steps, 0) / span, 1.0)
    return min_lr_ratio + (1.0 - min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * t))


def budget_step(step: int, elapsed_s: float, max_steps: int, max_time_min: float | None
                ) -> int:
    """The schedule position of a time-budgeted run: the larger of the optimiser step and
    the elapsed fraction of the budget (``elapsed_s`` seconds of ``max_time_min``
    minutes) times ``max_steps``, so that the warm-up + cosine schedule reaches its end
    (min LR) when either the steps or the time run out."""
    if max_time_min is None or max_time_min <= 0:
        return step
    frac = min(max(elapsed_s / (60.0 * max_time_min), 0.0), 1.0)
    return max(step, int(round(frac * max_steps)))


class ResumableBatchSampler(torch.utils.data.Sampler):
    """Endless seeded batches, sharded over ranks, that can start at any global step.

    Epoch ``e`` is the permutation ``default_rng([seed, e]).permutation(num_samples)``;
    it is cut into ``num_samples // (batch_size * world_size)`` global batches (the
    remainder is dropped; a dataset smaller than one global batch is tiled). Global batch
    ``b`` (counted over epochs from 0) is therefore a pure function of ``(seed, b)`` and
    its union over the ranks does not depend on how many ranks share it; rank ``r``
    receives its ``r``-th slice of ``batch_size`` indices. Iteration starts at global
    batch ``start_batch`` (the resumed step) and never ends. With ``with_epoch`` each
    index is yielded as ``(epoch, index)`` (for :class:`EpochItems`).
    """

    def __init__(self, num_samples: int, batch_size: int, seed: int, rank: int = 0,
                 world_size: int = 1, start_batch: int = 0, with_epoch: bool = False) -> None:
        if num_samples < 1:
            raise ValueError(f"num_samples: expected >= 1, got {num_samples}")
        if batch_size < 1 or world_size < 1 or not 0 <= rank < world_size:
            raise ValueError(
                f"expected batch_size >= 1, world_size >= 1, 0 <= rank < world_size; got "
                f"batch_size={batch_size}, world_size={world_size}, rank={rank}")
        if start_batch < 0:
            raise ValueError(f"start_batch: expected >= 0, got {start_batch}")
        self.num_samples = int(num_samples)
        self.batch_size = int(batch_size)
        self.seed = int(seed)
        self.rank = int(rank)
        self.world_size = int(world_size)
        self.start_batch = int(start_batch)
        self.with_epoch = bool(with_epoch)
        global_batch = self.batch_size * self.world_size
        self.batches_per_epoch = max(self.num_samples // global_batch, 1)

    def epoch_order(self, epoch: int) -> np.ndarray:
        """(batches_per_epoch, world_size, batch_size) dataset indices of one epoch."""
        perm = np.random.default_rng([self.seed, int(epoch)]).permutation(self.num_samples)
        need = self.batches_per_epoch * self.batch_size * self.world_size
        if perm.size < need:
            perm = np.resize(perm, need)
        return perm[:need].reshape(self.batches_per_epoch, self.world_size, self.batch_size)

    def __iter__(self) -> Iterator[list[Any]]:
        b = self.start_batch
        while True:
            epoch, offset = divmod(b, self.batches_per_epoch)
            order = self.epoch_order(epoch)
            for j in range(offset, self.batches_per_epoch):
                if self.with_epoch:
                    yield [(epoch, i) for i in order[j, self.rank].tolist()]
                else:
                    yield order[j, self.rank].tolist()
            b = (epoch + 1) * self.batches_per_epoch


class EpochItems(torch.utils.data.Dataset):
    """A dataset with ``set_epoch`` addressed by ``(epoch, index)``: sets the dataset's
    augmentation epoch per item, so workers (each with its own copy) draw the same item as
    the main process would, and a resumed run sees the same augmentations."""

    def __init__(self, dataset: Any) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: tuple[int, int]) -> dict[str, torch.Tensor]:
        epoch, index = key
        self.dataset.set_epoch(epoch)
        return self.dataset[index]
