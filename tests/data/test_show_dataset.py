"""scripts/show_dataset.py (dkpmv.show_dataset): the training-label grid from a composed
configs/show_dataset.yaml."""

from __future__ import annotations

import cv2
from config_helpers import compose_config

from dkpmv.show_dataset import crop_config, register_configs, run


def test_show_dataset_writes_a_grid(rendered_gear, tmp_path):
    obj_dir, _ = rendered_gear
    out = tmp_path / "grid.png"
    cfg = compose_config("show_dataset", [
        f"obj_dir={obj_dir}", "object=gear", f"out={out}", "num=5", "cols=3",
        "model.crop_size=64", "model.num_keypoints=32", "min_visibility=0.1"],
        register=register_configs)
    assert run(cfg) == out
    img = cv2.imread(str(out))
    assert img.shape == (2 * (128 + 4), 3 * (128 + 4), 3)
    green = (img[..., 1] > 200) & (img[..., 0] < 30) & (img[..., 2] < 30)
    assert green.sum() > 50  # keypoints with ROI bit 1 are drawn


def test_crops_follow_the_model_config():
    tiny = crop_config(compose_config("show_dataset", register=register_configs))
    assert (tiny.crop_size, tiny.num_keypoints, tiny.levels) == (64, 128, 5)
    assert tiny.min_visibility == 0.3 and tiny.augment and tiny.jitter > 0
    full = crop_config(compose_config("show_dataset", ["model=full", "clean=true", "sat=false"]))
    assert (full.crop_size, full.num_keypoints, full.levels) == (256, 256, 6)
    assert not full.augment and full.jitter == 0.0 and not full.sat
