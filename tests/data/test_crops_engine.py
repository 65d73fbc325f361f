"""Crops on the synthetic engine's own output (slow: physics + rendering)."""

import dataclasses

import cv2
import numpy as np
import pytest

from dkpmv.data.crops import CropConfig, KeypointCropDataset
from dkpmv.data.robi import read_synthetic_frame
from dkpmv.geometry.crop import CropWindow
from dkpmv.objects import get_object

engine = pytest.importorskip("dkpmv.data.synthetic.engine")
config_mod = pytest.importorskip("dkpmv.data.synthetic.config")


@pytest.mark.slow
def test_engine_frames_give_keypoints_inside_masks(tmp_path):
    eng = config_mod.EngineConfig(views=2)
    eng = dataclasses.replace(eng, render=dataclasses.replace(eng.render, scale=0.5))
    cfg = engine.DatasetConfig(object="gear", split="train", num_scenes=1,
                               output_root=str(tmp_path), workers=1, engine=eng)
    out = engine.render_dataset(cfg, progress=False).output_dir
    obj = get_object("gear")
    N = 128
    ds = KeypointCropDataset(out, obj, CropConfig(crop_size=128, num_keypoints=N, levels=5,
                                                  augment=False, min_visibility=0.3))
    assert len(ds) > 0
    kp = obj.keypoints(N)
    hits = total = 0
    for i in range(len(ds)):
        item = ds[i]
        obj_dir, stem, key = ds.describe(i)
        frame = read_synthetic_frame(obj_dir, stem)
        depth = cv2.imread(str(frame.depth_path), cv2.IMREAD_UNCHANGED) * 0.03125
        ids = frame.load_mask()
        mask_id = next(x.mask_id for x in frame.instances if x.key == key)
        T = item["T_cam_obj"].numpy().astype(np.float64)
        z = (kp @ T[:3, :3].T + T[:3, 3])[:, 2]
        uv = CropWindow.from_array(item["crop"].numpy()).crop_to_image(
            item["keypoints"].numpy().astype(np.float64))
        H, W = ids.shape
        px = np.round(uv).astype(int)
        inside = (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H)
        px = np.clip(px, 0, [W - 1, H - 1])
        visible = inside & (np.abs(depth[px[:, 1], px[:, 0]] - z) < 1.5)
        hits += int((visible & (ids[px[:, 1], px[:, 0]] == mask_id)).sum())
        total += int(visible.sum())
    assert total > 0.25 * N * len(ds)
    assert hits / total > 0.95
