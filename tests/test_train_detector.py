"""Detector training (dkpmv/train_detector.py, scripts/train_detector.py,
configs/train_detector.yaml).

The end-to-end tests train a micro CenterNet (a few thousand parameters, 64-px canvases) on
a real synthetic training set rendered once per module by the project's engine, through
the trainer's own "no training set yet" path.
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
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException

from dkpmv.data.crops import load_frames
from dkpmv.detection.centernet import CenterNetConfig, PreprocessConfig, load_detector_checkpoint
from dkpmv.objects import OBJECT_NAMES, get_object
from dkpmv.train import DataConfig, ensure_training_set
from dkpmv.train_detector import (
    DetectionFrameDataset,
    DetectorAugmentConfig,
    DetectorDataConfig,
    DetectorTrainerConfig,
    draw_detection_panels,
    photometric_augment,
    register_configs,
    train_detector,
)

REPO = Path(__file__).resolve().parents[1]
CONFIGS = str(REPO / "configs")

register_configs()

MICRO_MODEL = ["model.stem_width=8", "model.widths=[8,16,16,16]", "model.depths=[1,1,1,1]",
               "model.kernel_size=3", "model.fpn_width=16", "model.head_width=16"]
RENDER = dict(render_scenes=4, render_views=2, render_scale=0.25, render_workers=1,
              render_engine={"scene": {"decomposition": "hull", "min_instances": 3,
                                       "max_instances": 5}})


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        return compose("train_detector", overrides=overrides)


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    """A tiny rendered Gear training set (4 scenes x 2 views, 320x256)."""
    root = tmp_path_factory.mktemp("synthetic_det")
    obj_dir = ensure_training_set(DataConfig(root=str(root), **RENDER), get_object("gear"),
                                  "ensenso")
    assert obj_dir == root / "Gear_synthetic"
    return root


def _run_overrides(root: Path, run_dir: Path, *extra: str) -> list[str]:
    return MICRO_MODEL + [
        "object=gear", f"run_dir={run_dir}", f"data.root={root}", "data.val_fraction=0.25",
        "data.train_size=[64,64]", "trainer.max_steps=8", "trainer.batch_size=4",
        "trainer.num_workers=0", "trainer.num_threads=1", "trainer.warmup_steps=2",
        "trainer.log_every=2", "trainer.val_every=4", "trainer.ckpt_every=4",
        "trainer.num_panels=1", *extra,
    ]


@pytest.fixture(scope="module")
def full_run(synth_root, tmp_path_factory):
    """8 uninterrupted CPU steps (the smoke run and the reference of the resume test)."""
    return train_detector(_compose(_run_overrides(synth_root,
                                                  tmp_path_factory.mktemp("det_full"))))


# ----------------------------------------------------------------------------- pieces


def test_configs_validate_and_name_the_field():
    with pytest.raises(ValueError, match="trainer.batch_size"):
        DetectorTrainerConfig(batch_size=0)
    with pytest.raises(ValueError, match="data.train_size"):
        DetectorDataConfig(train_size=(100, 64))
    with pytest.raises(ValueError, match="data.augment.gamma"):
        DetectorAugmentConfig(gamma=(2.0, 1.0))
    with pytest.raises(ValueError, match="data.augment"):
        DetectorDataConfig(augment={"gamma_probb": 0.5})
    assert DetectorDataConfig(augment={"gamma_prob": 0.1}).augment.gamma_prob == 0.1


def test_config_composes_and_rejects_typos():
    cfg = _compose(["object=zigzag", "trainer.max_time_min=20", "model.widths=[8,8,8,8]"])
    assert cfg.object.name == "zigzag" and cfg.trainer.max_time_min == 20
    assert list(cfg.model.widths) == [8, 8, 8, 8] and cfg.data.train_size == [256, 256]
    for name in OBJECT_NAMES:
        assert _compose([f"object={name}"]).object.name == name
    with pytest.raises(ConfigCompositionException):
        _compose(["trainer.max_stepz=3"])
    with pytest.raises(ConfigCompositionException):
        _compose(["model.widthz=[8,8,8,8]"])


def test_photometric_augment_is_seeded_and_uint8():
    img = np.full((64, 80), 120, np.uint8)
    cfg = DetectorAugmentConfig(highlight_prob=1.0, cutout_prob=1.0, noise_prob=1.0)
    a = photometric_augment(img, np.random.default_rng(3), cfg)
    b = photometric_augment(img, np.random.default_rng(3), cfg)
    assert a.dtype == np.uint8 and a.shape == img.shape
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, img)


def test_dataset_items_are_deterministic_and_boxes_lie_on_the_canvas(synth_root):
    frames = load_frames(synth_root / "Gear_synthetic")
    data = DetectorDataConfig(train_size=(64, 96), min_visibility=0.3)
    model = CenterNetConfig()
    ds = DetectionFrameDataset(frames, data, model, PreprocessConfig(), seed=1)
    item = ds[0]
    assert item["image"].shape == (1, 96, 64)
    assert item["heatmap"].shape == item["weight"].shape == (1, 24, 16)
    assert item["size"].shape == item["offset"].shape == (2, 24, 16)
    assert item["reg_mask"].shape == (24, 16) and item["boxes"].shape == (32, 4)
    torch.testing.assert_close(ds[0]["image"], item["image"])
    ds.set_epoch(1)
    assert not torch.equal(ds[0]["image"], item["image"])
    n_pos = 0
    for i in range(len(ds)):
        smp = ds.sample(i)
        for b in np.concatenate([smp.boxes, smp.ignore_boxes]):
            assert -0.5 <= b[0] < b[2] <= 63.5 and -0.5 <= b[1] < b[3] <= 95.5
        n_pos += len(smp.boxes)
    assert n_pos > 0


def test_canvas_boxes_follow_the_warp(synth_root):
    """Without rotation, flips or photometric changes and at scale 1, the positives are the
    visible-enough instances' mask boxes moved by the canvas translation (+-1 px: the mask
    is resampled with nearest neighbours)."""
    from dkpmv.train_detector import frame_ground_truth

    frames = load_frames(synth_root / "Gear_synthetic")[:1]
    plain = DetectorDataConfig(
        train_size=(640, 512), augment_on=False,  # holds the 320x256 view wherever it goes
        augment=DetectorAugmentConfig(scale=(1.0, 1.0), rotation_prob=0, hflip_prob=0,
                                      vflip_prob=0, focus_prob=1.0))
    smp = DetectionFrameDataset(frames, plain, CenterNetConfig(), PreprocessConfig()).sample(0)
    np.testing.assert_allclose(smp.affine[:, :2], np.eye(2))
    gt, vis, _, counts = frame_ground_truth(frames[0][1].load_mask(), frames[0][1].instances)
    keep = (vis >= plain.min_visibility) & (counts >= plain.min_mask_pixels)
    expect = gt[keep] + np.tile(smp.affine[:, 2], 2)
    assert len(smp.boxes) == keep.sum() and len(smp.ignore_boxes) == (~keep).sum()
    d = np.abs(np.sort(smp.boxes, axis=0) - np.sort(expect, axis=0))
    assert d.max() <= 1.0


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
    assert math.isfinite(r.last_loss) and r.images_per_second > 0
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
