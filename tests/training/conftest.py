"""Fixtures of the training tests: one tiny synthetic training set per session, rendered
by the project's engine through the trainers' own "no training set yet" path."""

from __future__ import annotations

from pathlib import Path

import pytest

from dkpmv.objects import get_object
from dkpmv.training.config import TrainingSetConfig
from dkpmv.training.data import ensure_training_set

#: 4 scenes x 2 views at a quarter of the Ensenso resolution (320 x 256), 3-5 parts each
RENDER = dict(render_scenes=4, render_views=2, render_scale=0.25, render_workers=1,
              render_engine={"scene": {"decomposition": "hull", "min_instances": 3,
                                       "max_instances": 5}})


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory) -> Path:
    """A tiny rendered Gear training set shared by the keypoint and detector runs."""
    root = tmp_path_factory.mktemp("synthetic")
    obj_dir = ensure_training_set(TrainingSetConfig(root=str(root), **RENDER),
                                  get_object("gear"), "ensenso")
    assert obj_dir == root / "Gear_synthetic"
    return root
