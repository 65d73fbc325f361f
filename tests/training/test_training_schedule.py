"""Data order and LR schedule (dkpmv/training/schedule.py)."""

from __future__ import annotations

import numpy as np
import pytest

from dkpmv.training.schedule import ResumableBatchSampler, budget_step, warmup_cosine_factor


def test_sampler_resumes_and_shards():
    n, bs = 23, 3
    full = ResumableBatchSampler(n, bs, seed=5)
    it = iter(full)
    batches = [next(it) for _ in range(20)]
    # 23 // 3 = 7 batches per epoch, each epoch a fresh permutation without repeats
    first_epoch = np.concatenate(batches[:7])
    assert len(set(first_epoch.tolist())) == 21
    assert batches[7] != batches[0]
    it_resumed = iter(ResumableBatchSampler(n, bs, seed=5, start_batch=9))
    assert [next(it_resumed) for _ in range(11)] == batches[9:]
    # two ranks of batch 3 share exactly the global batch a single rank of 6 would draw
    single = iter(ResumableBatchSampler(n, 6, seed=5))
    ranks = [iter(ResumableBatchSampler(n, 3, seed=5, rank=r, world_size=2)) for r in (0, 1)]
    for _ in range(8):
        a, b = next(ranks[0]), next(ranks[1])
        assert not set(a) & set(b)
        assert a + b == next(single)
    epoch_items = next(iter(ResumableBatchSampler(n, bs, seed=5, start_batch=7,
                                                  with_epoch=True)))
    assert [e for e, _ in epoch_items] == [1, 1, 1]
    assert [i for _, i in epoch_items] == batches[7]


def test_sampler_rejects_bad_arguments():
    with pytest.raises(ValueError, match="num_samples"):
        ResumableBatchSampler(0, 3, seed=0)
    with pytest.raises(ValueError, match="rank"):
        ResumableBatchSampler(5, 3, seed=0, rank=2, world_size=2)


def test_warmup_cosine_schedule():
    f = [warmup_cosine_factor(s, 100, 10, 0.1) for s in range(101)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)
    assert f[10] == pytest.approx(1.0) and f[100] == pytest.approx(0.1)
    assert all(a >= b for a, b in zip(f[10:], f[11:]))  # monotone decay after warm-up
    assert f[55] == pytest.approx(0.1 + 0.9 * 0.5)        # half way: cosine at pi/2


def test_budget_step_follows_the_larger_of_steps_and_time():
    assert budget_step(10, 1e9, 100, None) == 10  # no budget: by step
    assert budget_step(10, 30.0, 100, 1.0) == 50  # half the minute: half the schedule
    assert budget_step(80, 30.0, 100, 1.0) == 80  # steps ahead of time
    assert budget_step(3, 120.0, 100, 1.0) == 100  # time spent: the schedule's end
    f_end = warmup_cosine_factor(budget_step(3, 120.0, 100, 1.0), 100, 10, 0.01)
    assert f_end == pytest.approx(0.01)
