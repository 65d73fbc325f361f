"""The writers produce the exact ROBI layouts, and the readers read back what they wrote."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from dkpmv.data.robi import list_synthetic_frames, read_robi_scene, read_synthetic_frame
from dkpmv.data.sensors import get_sensor
from dkpmv.data.synthetic import writers
from dkpmv.data.synthetic.writers import (
    DEPTH_UNIT_MM,
    SyntheticInstanceRecord,
    TestViewRecord,
    scene_dir_name,
    synthetic_dir_name,
    write_synthetic_frame,
    write_test_scene,
)
from dkpmv.geometry.transforms import make_transform, random_rotation


def _poses(rng, n):
    return np.stack([make_transform(R, rng.uniform(-100, 100, 3))
                     for R in random_rotation(rng, n)])


def _no_temporaries(root):
    return [p for p in root.rglob("*") if p.name.startswith(".") or p.name.endswith(".tmp")]


def test_synthetic_frame_layout_and_roundtrip(tmp_path):
    rng = np.random.default_rng(0)
    spec = get_sensor("ensenso")
    K = spec.K(0.05)
    H, W = 51, 64
    image = rng.integers(0, 256, (H, W), dtype=np.uint8)
    depth = rng.uniform(300, 700, (H, W)).astype(np.float32)
    depth[0, 0] = 0.0
    mask = np.zeros((H, W), np.uint16)
    mask[5:10, 5:20] = 1
    mask[20:30, 30:40] = 2
    T_obj = _poses(rng, 2)
    T_world_cam = _poses(rng, 1)[0]
    recs = [SyntheticInstanceRecord(i + 1, i + 1, v, T_obj[i], np.array([4.5, 4.5, 19.5, 9.5]),
                                    np.array([4.5, 4.5, 25.5, 12.5]))
            for i, v in enumerate([0.8, 1.0])]
    obj_dir = tmp_path / synthetic_dir_name("Gear", spec)
    assert obj_dir.name == "Gear_synthetic"
    assert synthetic_dir_name("Gear", get_sensor("realsense")) == "Gear_synthetic_realsense"
    write_synthetic_frame(obj_dir, "000000_0", image, depth, mask, K, T_world_cam, recs)

    assert sorted(p.name for p in obj_dir.iterdir()) == [
        "000000_0.json", "000000_0_Depth.png", "000000_0_Left.png", "000000_0_Mask.png"]
    data = json.loads((obj_dir / "000000_0.json").read_text())
    assert set(data) == {"T_world2cam", "cam_K", "Object_1", "Object_2"}
    assert set(data["Object_1"]) >= {"visibility", "mask_id", "T_world2obj"}
    np.testing.assert_allclose(np.reshape(data["T_world2cam"], (4, 4)), T_world_cam)
    np.testing.assert_allclose(np.reshape(data["cam_K"], (3, 3)), K)
    bgr = cv2.imread(str(obj_dir / "000000_0_Mask.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(bgr[..., 2], mask)
    assert not bgr[..., :2].any()
    d16 = cv2.imread(str(obj_dir / "000000_0_Depth.png"), cv2.IMREAD_UNCHANGED)
    assert d16.dtype == np.uint16
    np.testing.assert_allclose(d16 * DEPTH_UNIT_MM, depth, atol=DEPTH_UNIT_MM / 2 + 1e-6)
    assert _no_temporaries(tmp_path) == []

    assert list_synthetic_frames(obj_dir) == ["000000_0"]
    frame = read_synthetic_frame(obj_dir, "000000_0")
    np.testing.assert_allclose(frame.T_world_cam, T_world_cam)
    np.testing.assert_allclose(frame.K, K)
    assert [(i.instance_id, i.mask_id, i.visibility) for i in frame.instances] == [
        (1, 1, 0.8), (2, 2, 1.0)]
    np.testing.assert_allclose(np.stack([i.T_world_obj for i in frame.instances]), T_obj)
    np.testing.assert_array_equal(frame.load_image(), image)
    np.testing.assert_array_equal(frame.load_mask(), mask)


@pytest.mark.parametrize("sensor", ["ensenso", "realsense"])
def test_test_scene_layout_and_roundtrip(tmp_path, sensor):
    rng = np.random.default_rng(1)
    spec = get_sensor(sensor)
    K = spec.K(0.05)
    W, H = spec.image_size(0.05)
    T_obj = _poses(rng, 3)
    gt = {i + 1: T for i, T in enumerate(T_obj)}
    views = []
    for v in range(2):
        shape = (H, W) if spec.grayscale else (H, W, 3)
        mask = np.zeros((H, W), np.uint16)
        mask[2:6, 3 + v:9] = 2
        views.append(TestViewRecord(
            stem=f"view_{v}", image=rng.integers(0, 256, shape, dtype=np.uint8),
            depth_mm=np.full((H, W), 500.0), mask=mask, K=K, T_world_cam=_poses(rng, 1)[0],
            visibility={1: 0.0, 2: 0.5 + 0.25 * v, 3: 1.0}))
    scene = tmp_path / "Gear" / scene_dir_name(0)
    assert scene.name == "Scene_1"
    write_test_scene(scene, spec, gt, views)
    assert writers.test_scene_complete(scene, spec)
    sdir = scene / spec.folder
    img = spec.image_dir
    p = spec.image_prefix
    expect = {"list.txt", f"{img}/{p}view_0{spec.image_ext}", f"{img}/{p}view_0.json",
              f"{img}/{p}view_1{spec.image_ext}", f"{img}/{p}view_1.json",
              "Mask/MASK_view_0.png", "Mask/MASK_view_1.png",
              "Depth/DEPTH_view_0.png", "Depth/DEPTH_view_1.png"}
    assert {str(q.relative_to(sdir)) for q in sdir.rglob("*") if q.is_file()} == expect
    assert (sdir / "list.txt").read_text() == "view_0\nview_1\n"
    gt_json = json.loads((scene / "GT_world2obj.json").read_text())
    assert list(gt_json) == ["Object_1", "Object_2", "Object_3"]
    lines = (sdir / img / f"{p}view_1.json").read_text().splitlines()
    first = json.loads(lines[0])
    assert set(first) == {"cam_pose", "cam_K"}
    assert [json.loads(x) for x in lines[1:]] == [
        {"object_1_visibility": 0.0}, {"object_2_visibility": 0.75}, {"object_3_visibility": 1.0}]
    assert _no_temporaries(tmp_path) == []

    rs = read_robi_scene(scene, sensor)
    assert rs.object_name == "Gear"
    assert [iv.instance_id for iv in rs.instances] == [1, 2, 3]
    np.testing.assert_allclose(np.stack([iv.T_world_obj for iv in rs.instances]), T_obj)
    for view, rec in zip(rs.views, views):
        assert view.stem == rec.stem
        np.testing.assert_allclose(view.K, K)
        np.testing.assert_allclose(view.T_cam_world, np.linalg.inv(rec.T_world_cam), atol=1e-9)
        assert view.visibility == rec.visibility
        np.testing.assert_array_equal(view.load_image(), rec.image)
        np.testing.assert_array_equal(view.load_mask(), rec.mask)


def test_second_sensor_joins_scene_and_gt_must_match(tmp_path):
    rng = np.random.default_rng(2)
    T_obj = _poses(rng, 2)
    gt = {1: T_obj[0], 2: T_obj[1]}
    scene = tmp_path / "Gear" / "Scene_1"
    for name in ("ensenso", "realsense"):
        spec = get_sensor(name)
        W, H = spec.image_size(0.05)
        shape = (H, W) if spec.grayscale else (H, W, 3)
        view = TestViewRecord("view_0", np.zeros(shape, np.uint8), None, None, spec.K(0.05),
                              np.eye(4), {1: 1.0, 2: 1.0})
        write_test_scene(scene, spec, gt, [view])
    assert writers.test_scene_complete(scene, get_sensor("ensenso"))
    assert writers.test_scene_complete(scene, get_sensor("realsense"))
    assert sorted(p.name for p in scene.iterdir()) == ["Ensenso", "GT_world2obj.json",
                                                      "RealSense"]
    other = {1: T_obj[1], 2: T_obj[0]}
    with pytest.raises(ValueError, match="different pile"):
        write_test_scene(scene, get_sensor("ensenso"), other, [view])
    assert _no_temporaries(tmp_path) == []


def test_mask_ids_above_255_rejected(tmp_path):
    mask = np.full((4, 4), 300, np.uint16)
    with pytest.raises(ValueError, match="255"):
        write_synthetic_frame(tmp_path, "x", np.zeros((4, 4), np.uint8), np.zeros((4, 4)), mask,
                              np.eye(3), np.eye(4), [])
