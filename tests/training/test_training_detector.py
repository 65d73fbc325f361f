"""Detector training runs (dkpmv/training/detector.py over the shared loop,
dkpmv/training/detector_eval.py, scripts/train_detector.py, configs/train_detector.yaml).

The runs train a micro CenterNet (a few thousand parameters, 64-px canvases) on the
session's tiny synthetic training set (``synth_root``, tests/training/conftest.py).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from training_helpers import REPO, compose_config, run_overrides

from dkpmv.detection.centernet import load_detector_checkpoint
from dkpmv.training.detector import train_detector
from dkpmv.training.detector_config import register_configs
from dkpmv.training.detector_eval import draw_detection_panels

register_configs()

MICRO_MODEL = ["model.stem_width=8", "model.widths=[8,16,16,16]", "model.depths=[1,1,1,1]",
               "model.kernel_size=3", "model.fpn_width=16", "model.head_width=16"]


def _compose(overrides: list[str]):
    return compose_config("train_detector", overrides)


def _run_overrides(root: Path, run_dir: Path, *extra: str) -> list[str]:
    return MICRO_MODEL + run_overrides(root, run_dir) + [
        "data.train_size=[64,64]", "trainer.max_steps=8", "trainer.warmup_steps=2",
        "trainer.log_every=2", "trainer.val_every=4", "trainer.ckpt_every=4",
        "trainer.num_panels=1", *extra]


@pytest.fixture(scope="module")
def full_run(synth_root, tmp_path_factory):
    """8 uninterrupted CPU steps (the smoke run and the reference of the resume test)."""
    return train_detector(_compose(_run_overrides(synth_root,
                                                  tmp_path_factory.mktemp("det_full"))))


def test_draw_detection_panels():
    img = np.zeros((40, 60), np.uint8)
    out = draw_detection_panels(img, np.array([[2.5, 2.5, 20.5, 20.5]]), np.array([True]),
                                np.array([[30.5, 5.5, 50.5, 30.5]]), np.array([0.8]))
    assert out.shape == (40, 60, 3) and out.dtype == np.uint8
    assert out[3, 10].tolist() == [0, 220, 0] and out[20, 31].tolist() == [255, 40, 40]


# ----------------------------------------------------------------------------- runs


def test_smoke_run_writes_checkpoints_events_and_metrics(full_run):
    r = full_run
    assert r.step == 8 and r.start_step == 0 and not r.stopped_early
    assert r.last_checkpoint.is_file() and r.best_checkpoint is not None
    assert math.isfinite(r.last_loss) and r.items_per_second > 0
    m = r.final_metrics
    assert m.num_views >= 1 and m.num_valid >= 1 and 0.0 <= m.recall <= 1.0
    ckpt = torch.load(r.last_checkpoint, map_location="cpu", weights_only=True)
    for key in ("kind", "model", "model_config", "preprocess", "object", "class_id",
                "optimizer", "scheduler", "step", "rng", "data_split", "config"):
        assert key in ckpt, key
    assert ckpt["object"] == "gear" and ckpt["class_id"] == 3 and ckpt["step"] == 8
    assert ckpt["preprocess"]["train_width"] == 320 and ckpt["preprocess"]["grayscale"]
    assert not set(ckpt["data_split"]["train"]) & set(ckpt["data_split"]["val"])
    loaded = load_detector_checkpoint(r.best_checkpoint)
    assert loaded.object_name == "gear" and loaded.model.config.widths == (8, 16, 16, 16)
    metrics = json.loads((r.run_dir / "metrics.json").read_text())
    assert metrics["step"] == 8 and "ap50" in metrics["final"]
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(r.run_dir / "tb"), size_guidance={"images": 0}).Reload()
    tags = set(ea.Tags()["scalars"])
    assert {"train/total", "train/heatmap", "train/lr", "val/ap50", "val/recall"} <= tags
    assert "val/detections_gt_green_pred_red" in ea.Tags()["images"]


def test_resume_is_exact(full_run, synth_root, tmp_path):
    """Stopped at step 4 and resumed, the run ends bit-identical to the uninterrupted one."""
    overrides = _run_overrides(synth_root, tmp_path)
    first = train_detector(_compose(overrides + ["trainer.stop_at_step=4"]))
    assert first.step == 4 and first.stopped_early
    second = train_detector(_compose(overrides + ["resume=true"]))
    assert second.start_step == 4 and second.step == 8
    a = torch.load(full_run.last_checkpoint, weights_only=True)["model"]
    b = torch.load(second.last_checkpoint, weights_only=True)["model"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    with pytest.raises(FileNotFoundError, match="resume=true"):
        train_detector(_compose(_run_overrides(synth_root, tmp_path / "empty")
                                + ["resume=true"]))


def test_time_budget_stops_annealed_with_a_checkpoint(synth_root, tmp_path):
    r = train_detector(_compose(_run_overrides(synth_root, tmp_path, "trainer.max_steps=1000",
                                               "trainer.max_time_min=1e-5")))
    assert r.stopped_early and r.step < 1000 and r.last_checkpoint.is_file()
    assert r.last_lr == pytest.approx(2e-3 * 0.02)  # the schedule's end: annealed
    assert r.final_metrics is not None


@pytest.mark.slow
def test_script_runs(synth_root, tmp_path):
    cmd = [sys.executable, str(REPO / "scripts" / "train_detector.py"),
           *_run_overrides(synth_root, tmp_path, "trainer.max_steps=2")]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "last.pt").is_file()
