import json

import numpy as np
import pytest

from dkpmv.data.robi import (
    list_robi_scenes,
    list_synthetic_frames,
    read_robi_scene,
    read_synthetic_frame,
    select_view_indices,
)
from dkpmv.data.robi_files import RobiFormatError, read_view_file
from dkpmv.data.sensors import get_sensor
from dkpmv.geometry.camera import project_world_points
from dkpmv.geometry.transforms import invert_transform


@pytest.mark.parametrize("sensor", ["ensenso", "realsense"])
@pytest.mark.parametrize("jsonl", [True, False])
def test_reads_test_layout(tmp_path, robi_fx, sensor, jsonl):
    spec = robi_fx.write_test_scene(tmp_path, sensor=sensor, jsonl=jsonl,
                                    stems=["view_0", "view_3", "view_10", "view_4"])
    scene = read_robi_scene(spec.scene_dir, sensor)
    assert scene.object_name == "Gear"
    assert scene.sensor == get_sensor(sensor)
    assert scene.view_stems == ["view_0", "view_3", "view_10", "view_4"]  # list.txt order
    assert [i.instance_id for i in scene.instances] == sorted(spec.T_world_obj)
    for inst in scene.instances:
        np.testing.assert_allclose(inst.T_world_obj, spec.T_world_obj[inst.instance_id])
    for v, view in enumerate(scene.views):
        # cam_pose is camera -> world; the reader stores its inverse
        np.testing.assert_allclose(view.T_cam_world @ spec.T_world_cam[v], np.eye(4), atol=1e-12)
        np.testing.assert_allclose(view.T_world_cam, spec.T_world_cam[v], atol=1e-12)
        np.testing.assert_allclose(view.K, get_sensor(sensor).K())
        assert view.visibility == (spec.visibility[v] if jsonl else {})
        assert view.mask_path is None and view.load_mask() is None
        img = view.load_image()
        assert img.dtype == np.uint8
        assert img.shape == ((48, 64) if sensor == "ensenso" else (48, 64, 3))
    assert scene.K.shape == (4, 3, 3) and scene.T_cam_world.shape == (4, 4, 4)
    if jsonl:
        first = sorted(spec.T_world_obj)[0]
        np.testing.assert_allclose(scene.visibility(first),
                                   [vis[first] for vis in spec.visibility])


def test_rgb_channel_order(tmp_path, robi_fx):
    img = np.zeros((48, 64, 3), np.uint8)
    img[..., 0] = 200  # red
    spec = robi_fx.write_test_scene(tmp_path, sensor="realsense", images=[img] * 4)
    view = read_robi_scene(spec.scene_dir, "realsense").views[0]
    out = view.load_image()
    assert out[..., 0].min() == 200 and out[..., 2].max() == 0


def test_ground_truth_projects_inside_images(tmp_path, robi_fx, rng):
    """The §7 projection test: GT origins land inside the image in most views."""
    spec = robi_fx.write_test_scene(tmp_path, stems=[f"view_{i}" for i in range(0, 16, 2)],
                                    T_world_cam=robi_fx.hemisphere_cameras(8, 450.0, rng,
                                                                                   min_polar_deg=20.0))
    scene = read_robi_scene(spec.scene_dir, "ensenso")
    W, H = scene.sensor.image_size()

    def inside_fraction(T_cam_world):
        origins = scene.T_world_obj[:, :3, 3]
        uv, z = project_world_points(origins, scene.K, T_cam_world)
        ok = (z > 0) & (uv[..., 0] >= 0) & (uv[..., 0] < W) & (uv[..., 1] >= 0) & (uv[..., 1] < H)
        return ok.mean()

    assert inside_fraction(scene.T_cam_world) > 0.9
    # the test can fail: reading cam_pose as world -> camera puts the objects behind/outside
    assert inside_fraction(invert_transform(scene.T_cam_world)) < 0.5


def test_cam_K_and_masks_and_nested_pose(tmp_path, robi_fx):
    K = get_sensor("ensenso").K(0.05)
    ids = np.zeros((48, 64), np.uint8)
    ids[10:20, 5:30] = 2
    ids[30:40, 40:60] = 5
    spec = robi_fx.write_test_scene(tmp_path, cam_K=K, masks=[ids] * 4, nested_pose=True)
    scene = read_robi_scene(spec.scene_dir, "ensenso")
    for view in scene.views:
        np.testing.assert_allclose(view.K, K)
        m = view.load_mask()
        assert m.dtype == np.int32 and m.shape == ids.shape
        np.testing.assert_array_equal(m, ids)  # channel 2 of the BGR PNG


def test_both_sensors_one_scene(tmp_path, robi_fx):
    robi_fx.write_test_scene(tmp_path, sensor="ensenso", stems=["view_1", "view_7"])
    robi_fx.write_test_scene(tmp_path, sensor="realsense", stems=["view_2", "view_9", "view_3"])
    robi_fx.write_test_scene(tmp_path, scene=10, sensor="ensenso")
    robi_fx.write_test_scene(tmp_path, scene=2, sensor="realsense")
    assert [p.name for p in list_robi_scenes(tmp_path, "Gear", "ensenso")] == ["Scene_3",
                                                                              "Scene_10"]
    assert [p.name for p in list_robi_scenes(tmp_path, "Gear", "realsense")] == ["Scene_2",
                                                                                "Scene_3"]
    s3 = tmp_path / "Gear" / "Scene_3"
    assert read_robi_scene(s3, "ensenso").view_stems == ["view_1", "view_7"]
    assert read_robi_scene(s3, "realsense").view_stems == ["view_2", "view_9", "view_3"]


def test_list_scenes_by_short_name(tmp_path, robi_fx):
    try:
        from dkpmv.objects import OBJECT_NAMES
    except ImportError:
        pytest.skip("object catalogue (dkpmv.objects.OBJECT_NAMES) not available yet")

    robi_fx.write_test_scene(tmp_path, obj="DIN_connector", scene=1)
    assert OBJECT_NAMES["din_connector"] == "DIN_connector"
    assert len(list_robi_scenes(tmp_path, "din_connector", "ensenso")) == 1


def test_select_views_is_seeded_and_recorded(tmp_path, robi_fx):
    stems = [f"view_{i}" for i in (0, 1, 2, 5, 6, 7, 9, 12, 13, 20)]
    spec = robi_fx.write_test_scene(tmp_path, stems=stems)
    scene = read_robi_scene(spec.scene_dir, "ensenso")
    a = scene.select_views(4, seed=0)
    b = scene.select_views(4, seed=0)
    assert a.view_stems == b.view_stems and len(a.view_stems) == 4
    assert a.selection == (4, 0)
    assert [stems.index(s) for s in a.view_stems] == sorted(stems.index(s) for s in a.view_stems)
    idx = select_view_indices(10, 4, 0, scene_number=3)
    assert a.view_stems == [stems[i] for i in idx]
    # different seeds give different subsets over a few tries; all views when n = V
    assert len({tuple(scene.select_views(4, seed=s).view_stems) for s in range(6)}) > 1
    assert scene.select_views(10, 1).view_stems == stems
    with pytest.raises(ValueError, match="n"):
        scene.select_views(11, 0)


def _scene_paths(spec):
    image_dir = spec.scene_dir / "Ensenso" / "Stereo"
    return image_dir / "LEFT_view_2.json", image_dir / "LEFT_view_2.bmp"


def test_errors_name_the_path(tmp_path, robi_fx):
    spec = robi_fx.write_test_scene(tmp_path)
    json_path, bmp_path = _scene_paths(spec)

    bmp_path.unlink()
    with pytest.raises(RobiFormatError, match="LEFT_view_2.bmp"):
        read_robi_scene(spec.scene_dir, "ensenso")

    json_path.write_text('{"cam_pose": [1, 0, 0]}\n')
    with pytest.raises(RobiFormatError, match=r"LEFT_view_2\.json.*16 finite floats"):
        read_view_file(json_path)
    json_path.write_text('{"cam_pose": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]}\n{oops\n')
    with pytest.raises(RobiFormatError, match=r"LEFT_view_2\.json:2"):
        read_view_file(json_path)
    json_path.write_text('{"visibility": 1}')
    with pytest.raises(RobiFormatError, match="cam_pose"):
        read_view_file(json_path)
    json_path.write_text(json.dumps({"cam_pose": [2.0] * 16}))
    with pytest.raises(RobiFormatError, match="rigid"):
        read_view_file(json_path)
    json_path.unlink()
    with pytest.raises(RobiFormatError, match="LEFT_view_2.json.*not found"):
        read_robi_scene(spec.scene_dir, "ensenso")

    (spec.scene_dir / "GT_world2obj.json").write_text('{"object_1": [1]}')
    with pytest.raises(RobiFormatError, match="GT_world2obj.json.*Object_"):
        read_robi_scene(spec.scene_dir, "ensenso")
    other = robi_fx.write_test_scene(tmp_path, scene=4)
    (other.scene_dir / "Ensenso" / "list.txt").write_text("\n\n")
    with pytest.raises(RobiFormatError, match="list.txt.*empty"):
        read_robi_scene(other.scene_dir, "ensenso")
    with pytest.raises(RobiFormatError, match=r"RealSense/list\.txt.*not found"):
        read_robi_scene(other.scene_dir, "realsense")
    assert issubclass(RobiFormatError, ValueError)


def test_visibility_of_unknown_instance_fails(tmp_path, robi_fx):
    spec = robi_fx.write_test_scene(tmp_path)
    json_path, _ = _scene_paths(spec)
    json_path.write_text(json_path.read_text() + '{"object_99_visibility": 0.5}\n')
    with pytest.raises(RobiFormatError, match="99"):
        read_robi_scene(spec.scene_dir, "ensenso")


def _synthetic_frame(robi_fx, obj_dir, stem, rng, first_key=2, cam_K=None):
    ids = np.zeros((40, 50), np.uint8)
    ids[5:15, 5:15] = 3
    ids[20:30, 20:45] = 7
    poses = robi_fx.random_poses(2, rng)
    instances = [
        {"key": f"Object_{first_key}", "mask_id": 3, "visibility": 0.9, "T_world_obj": poses[0]},
        {"key": f"Object_{first_key + 1}", "mask_id": 7, "visibility": 0.4,
         "T_world_obj": poses[1]},
    ]
    T_world_cam = robi_fx.look_at([10.0, 20.0, 500.0], np.zeros(3))
    image = rng.integers(0, 255, (40, 50), dtype=np.uint8)
    robi_fx.write_synthetic_frame(obj_dir, stem, T_world_cam=T_world_cam, instances=instances,
                                  image=image, mask=ids, cam_K=cam_K)
    return T_world_cam, instances, image, ids


def test_reads_synthetic_layout(tmp_path, robi_fx, rng):
    obj_dir = tmp_path / "Gear_synthetic"
    K = get_sensor("ensenso").K(0.04)
    T_wc, instances, image, ids = _synthetic_frame(robi_fx, obj_dir, "10", rng, cam_K=K)
    _synthetic_frame(robi_fx, obj_dir, "2", rng)
    _synthetic_frame(robi_fx, obj_dir, "1", rng)
    # an incomplete frame (images written, JSON not yet) and a half-written JSON are skipped
    (obj_dir / "3_Left.png").write_bytes((obj_dir / "2_Left.png").read_bytes())
    (obj_dir / "4.json").write_text('{"T_world2cam": [1, 0,')
    assert list_synthetic_frames(obj_dir) == ["1", "2", "10"]

    frame = read_synthetic_frame(obj_dir, "10")
    np.testing.assert_allclose(frame.T_world_cam, T_wc)
    np.testing.assert_allclose(frame.T_cam_world @ T_wc, np.eye(4), atol=1e-12)
    np.testing.assert_allclose(frame.K, K)
    assert [i.key for i in frame.instances] == ["Object_2", "Object_3"]
    assert [i.instance_id for i in frame.instances] == [2, 3]
    assert [i.mask_id for i in frame.instances] == [3, 7]
    assert [i.visibility for i in frame.instances] == [0.9, 0.4]
    for got, want in zip(frame.instances, instances):
        np.testing.assert_allclose(got.T_world_obj, want["T_world_obj"])
    np.testing.assert_array_equal(frame.load_image(), image)
    np.testing.assert_array_equal(frame.load_mask(), ids)
    assert frame.T_cam_obj().shape == (2, 4, 4)
    # no cam_K: the sensor's intrinsics
    np.testing.assert_allclose(read_synthetic_frame(obj_dir, "2").K, get_sensor("ensenso").K())
    np.testing.assert_allclose(read_synthetic_frame(obj_dir, "2", sensor="realsense").K,
                               get_sensor("realsense").K())


def test_synthetic_errors_name_the_path(tmp_path, robi_fx, rng):
    obj_dir = tmp_path / "Gear_synthetic"
    _synthetic_frame(robi_fx, obj_dir, "0", rng)
    path = obj_dir / "0.json"
    data = json.loads(path.read_text())
    del data["Object_2"]["mask_id"]
    path.write_text(json.dumps(data))
    with pytest.raises(RobiFormatError, match=r"0\.json.*Object_2.*mask_id"):
        read_synthetic_frame(obj_dir, "0")
    with pytest.raises(RobiFormatError, match=r"5\.json.*not found"):
        read_synthetic_frame(obj_dir, "5")
    (obj_dir / "0_Mask.png").unlink()
    data["Object_2"]["mask_id"] = 3
    path.write_text(json.dumps(data))
    with pytest.raises(RobiFormatError, match="0_Mask.png"):
        read_synthetic_frame(obj_dir, "0").load_mask()


def test_unlabelled_scene_reads_without_gt_only_when_asked(tmp_path, robi_fx):
    spec = robi_fx.write_test_scene(tmp_path)
    (spec.scene_dir / "GT_world2obj.json").unlink()
    with pytest.raises(RobiFormatError, match="GT_world2obj.json"):
        read_robi_scene(spec.scene_dir, "ensenso")
    scene = read_robi_scene(spec.scene_dir, "ensenso", require_gt=False)
    assert scene.instances == [] and scene.T_world_obj.shape == (0, 4, 4)
    assert len(scene.views) > 0 and scene.T_cam_world.shape == (len(scene.views), 4, 4)
