"""Readers round-trip the synthetic engine's writers (both layouts)."""

import numpy as np
import pytest

from dkpmv.data.robi import (
    list_robi_scenes,
    list_synthetic_frames,
    read_robi_scene,
    read_synthetic_frame,
)
from dkpmv.data.sensors import get_sensor

writers = pytest.importorskip("dkpmv.data.synthetic.writers")


def test_synthetic_frame_round_trip(tmp_path, robi_fx, rng):
    spec = get_sensor("realsense")
    obj_dir = tmp_path / writers.synthetic_dir_name("Gear", spec)
    K = spec.K(0.05)
    T_world_cam = robi_fx.look_at([5.0, -3.0, 400.0], np.zeros(3))
    poses = robi_fx.random_poses(2, rng)
    mask = np.zeros((36, 64), np.uint8)
    mask[3:9, 4:20] = 4
    mask[20:30, 30:40] = 9
    image = rng.integers(0, 255, (36, 64, 3), dtype=np.uint8)
    records = [
        writers.SyntheticInstanceRecord(2, 4, 0.8, poses[0], np.full(4, np.nan), np.zeros(4)),
        writers.SyntheticInstanceRecord(3, 9, 0.3, poses[1], np.ones(4), np.ones(4)),
    ]
    writers.write_synthetic_frame(obj_dir, "000003_01", image, np.full((36, 64), 400.0), mask,
                                  K, T_world_cam, records)
    assert list_synthetic_frames(obj_dir) == ["000003_01"]
    frame = read_synthetic_frame(obj_dir, "000003_01")
    np.testing.assert_allclose(frame.K, K)
    np.testing.assert_allclose(frame.T_world_cam, T_world_cam)
    assert [(i.key, i.mask_id, i.visibility) for i in frame.instances] == [
        ("Object_2", 4, 0.8), ("Object_3", 9, 0.3)]
    for inst, T in zip(frame.instances, poses):
        np.testing.assert_allclose(inst.T_world_obj, T)
    np.testing.assert_array_equal(frame.load_mask(), mask)
    np.testing.assert_array_equal(frame.load_image(), image)  # RGB in, RGB out


@pytest.mark.parametrize("sensor", ["ensenso", "realsense"])
def test_test_scene_round_trip(tmp_path, robi_fx, rng, sensor):
    spec = get_sensor(sensor)
    W, H = spec.image_size(0.05)
    gt = {i: T for i, T in zip((1, 2, 5), robi_fx.random_poses(3, rng))}
    views = []
    for k, stem in enumerate(["view_0", "view_4", "view_7"]):
        shape = (H, W) if spec.grayscale else (H, W, 3)
        mask = np.zeros((H, W), np.uint8)
        mask[k:k + 5, 2:10] = 5
        views.append(writers.TestViewRecord(
            stem=stem, image=rng.integers(0, 255, shape, dtype=np.uint8), depth_mm=None,
            mask=mask, K=spec.K(0.05), T_world_cam=robi_fx.hemisphere_cameras(1, 400.0, rng)[0],
            visibility={1: 0.9, 2: 0.1 * k, 5: 0.5}))
    scene_dir = tmp_path / "Gear" / writers.scene_dir_name(0)
    writers.write_test_scene(scene_dir, spec, gt, views)
    assert list_robi_scenes(tmp_path, "Gear", sensor) == [scene_dir]
    scene = read_robi_scene(scene_dir, sensor)
    assert scene.view_stems == ["view_0", "view_4", "view_7"]
    assert [i.instance_id for i in scene.instances] == [1, 2, 5]
    for view, rec in zip(scene.views, views):
        np.testing.assert_allclose(view.T_world_cam, rec.T_world_cam, atol=1e-9)
        np.testing.assert_allclose(view.K, rec.K)
        assert view.visibility == rec.visibility
        np.testing.assert_array_equal(view.load_mask(), rec.mask)
        np.testing.assert_array_equal(view.load_image(), rec.image)
