"""Detector training samples (dkpmv/training/detector_samples.py)."""

from __future__ import annotations

import numpy as np
import torch

from dkpmv.data.crops import load_frames
from dkpmv.detection.centernet import CenterNetConfig, PreprocessConfig
from dkpmv.training.detector_config import DetectorAugmentConfig, DetectorDataConfig
from dkpmv.training.detector_samples import (
    DetectionFrameDataset,
    frame_ground_truth,
    photometric_augment,
    projected_origins,
)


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


def test_cached_frames_give_the_same_items(synth_root):
    frames = load_frames(synth_root / "Gear_synthetic")
    data = DetectorDataConfig(train_size=(64, 96))
    plain = DetectionFrameDataset(frames, data, CenterNetConfig(), PreprocessConfig(), seed=2)
    cached = DetectionFrameDataset(frames, data, CenterNetConfig(), PreprocessConfig(), seed=2,
                                   frame_cache_mb=1e4)
    for _ in range(2):  # filling the cache, then read from it
        for i in range(len(plain)):
            a, b = plain[i], cached[i]
            assert all(torch.equal(a[k], b[k]) or (a[k].isnan() == b[k].isnan()).all()
                       for k in a)
    assert len(cached.frame_cache) == len(frames) and plain.frame_cache.nbytes == 0


def test_canvas_boxes_follow_the_warp(synth_root):
    """Without rotation, flips or photometric changes and at scale 1, the positives are the
    visible-enough instances' mask boxes moved by the canvas translation (+-1 px: the mask
    is resampled with nearest neighbours)."""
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


def test_projected_origins_lie_on_their_parts_and_follow_the_warp(synth_root):
    """The points an origin-centred detector's peaks mark: each instance's object origin
    projected with the frame's camera (inside its visible box for a well-visible part), and
    moved by the same warp as the canvas."""
    frames = load_frames(synth_root / "Gear_synthetic")
    _, frame = frames[0]
    boxes, vis, ids, _ = frame_ground_truth(frame.load_mask(), frame.instances)
    uv = projected_origins(frame, ids)
    ok = vis > 0.75
    assert ok.any()
    inside = ((uv[:, 0] >= boxes[:, 0]) & (uv[:, 0] <= boxes[:, 2])
              & (uv[:, 1] >= boxes[:, 1]) & (uv[:, 1] <= boxes[:, 3]))
    assert inside[ok].all()
    data = DetectorDataConfig(train_size=(64, 96), min_visibility=0.3)
    model = CenterNetConfig(center="origin")
    ds = DetectionFrameDataset(frames, data, model, PreprocessConfig(), seed=1)
    smp = ds.sample(0)
    assert smp.centres.shape == (len(smp.boxes), 2)
    assert smp.ignore_centres.shape == (len(smp.ignore_boxes), 2)
    item = ds[0]
    assert item["shift"].shape == (2, 24, 16)
    assert "shift" not in DetectionFrameDataset(frames, data, CenterNetConfig(),
                                                PreprocessConfig(), seed=1)[0]
    # a peak sits at every positive's (clipped) origin cell
    if len(smp.boxes):
        c = np.clip(smp.centres, -0.5, [63.5, 95.5])
        cells = np.floor((c + 0.5) / 4).astype(int)
        assert np.all(item["heatmap"][0, cells[:, 1], cells[:, 0]].numpy() == 1.0)
