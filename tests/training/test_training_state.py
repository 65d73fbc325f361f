"""RNG state, resume and checkpoint files (dkpmv/training/state.py)."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from dkpmv.training.state import (
    resume_path,
    rng_state,
    rng_states_of,
    save_checkpoint,
    set_rng_state,
)


def test_rng_state_round_trip_survives_weights_only_load(tmp_path):
    state = rng_state()
    expect = (random.random(), np.random.random(), torch.rand(3))  # noqa: NPY002
    path = save_checkpoint({"rng": [state]}, tmp_path / "last.pt")
    loaded = torch.load(path, weights_only=True)
    set_rng_state(rng_states_of(loaded)[0])
    assert random.random() == expect[0] and np.random.random() == expect[1]  # noqa: NPY002
    assert torch.equal(torch.rand(3), expect[2])
    assert not list(tmp_path.glob(".*tmp"))


def test_rng_states_of_reads_the_single_process_form():
    state = {"torch": torch.get_rng_state()}
    assert rng_states_of({"rng": state}) == [state]
    assert rng_states_of({"rng": [state, state]}) == [state, state]
    assert rng_states_of({}) == []


def test_resume_path(tmp_path):
    assert resume_path(False, tmp_path) is None and resume_path("no", tmp_path) is None
    with pytest.raises(FileNotFoundError, match="resume=true"):
        resume_path(True, tmp_path)
    (tmp_path / "last.pt").write_bytes(b"x")
    assert resume_path("true", tmp_path) == tmp_path / "last.pt"
    with pytest.raises(FileNotFoundError, match="not found"):
        resume_path(str(tmp_path / "other.pt"), tmp_path)
