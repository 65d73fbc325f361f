"""dkpmv.oracle: ground-truth keypoints labelled like a SAT-trained network, with seeded
degradations (noise, outliers, dropout, per-view pose error) and false detections."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from integration_helpers import make_scene

from dkpmv.detection.base import Detection, DetectionContext
from dkpmv.detection.gt import GtDetector, GtDetectorConfig
from dkpmv.geometry.camera import project_points
from dkpmv.geometry.crop import CropWindow, crop_window_from_box
from dkpmv.geometry.transforms import rotation_angle_deg
from dkpmv.objects import get_object
from dkpmv.oracle import OracleConfig, OracleKeypointsNode, OracleKeypointSource

N_KP = 64


@pytest.fixture(scope="module")
def gear():
    return get_object("gear")


@pytest.fixture(scope="module")
def sim(gear):
    """4 gears seen by 6 cameras (no masks: roi visibility), with ground-truth boxes."""
    scene = make_scene(4, 6, np.random.default_rng(3), scene_number=2)
    ctx = DetectionContext(class_id=gear.obj_id - 1, K=scene.K, T_cam_world=scene.T_cam_world,
                           T_world_obj=scene.T_world_obj, instance_ids=scene.instance_ids,
                           model_vertices=np.asarray(gear.mesh.vertices), seed=2)
    images = scene.images()
    dets = GtDetector(GtDetectorConfig(source="projection")).detect(images, ctx)
    assert all(len(d) == 4 for d in dets)
    return scene, ctx, images, dets


def run(obj, sim, **cfg):
    scene, ctx, images, dets = sim
    src = OracleKeypointSource(obj, OracleConfig(num_keypoints=N_KP, **cfg))
    return src, [src.predict_view(images[v], dets[v], v, ctx) for v in range(len(images))]


def raw_pose(sim, v: int, det: Detection) -> np.ndarray:
    scene = sim[0]
    g = list(scene.instance_ids).index(det.gt_instance_id)
    return scene.T_cam_world[v] @ scene.T_world_obj[g]


def projection(src, K, T):
    x = src.keypoints_3d @ T[:3, :3].T + T[:3, 3]
    return project_points(K, x)


def test_clean_oracle_reproduces_the_exact_projections(gear, sim):
    for sat in (False, True):
        src, preds = run(gear, sim, sat=sat, sigma_px=0.0, visibility="roi")
        assert src.object_name == "gear" and src.keypoints_3d.shape == (N_KP, 3)
        for v, (pred, dets) in enumerate(zip(preds, sim[3])):
            assert pred.keypoints.shape == (4, N_KP, 2) and pred.visible.shape == (4, N_KP)
            assert np.all(pred.confidence == 1.0)
            for m, det in enumerate(dets):
                T = raw_pose(sim, v, det)
                if sat:
                    T = gear.canonical_pose(T).T_canon
                np.testing.assert_allclose(pred.T_cam_obj[m], T, atol=1e-12)
                uv, z = projection(src, sim[0].K[v], T)
                np.testing.assert_allclose(pred.keypoints[m], uv, atol=1e-9)
                w = crop_window_from_box(det.box_xyxy, 256, 1.5)
                roi = w.contains_crop(w.image_to_crop(uv)) & (z > 0)
                np.testing.assert_array_equal(pred.visible[m], roi)
                np.testing.assert_allclose(pred.keypoints_crop[m], w.image_to_crop(uv),
                                           atol=1e-3)
        assert np.mean([p.visible.mean() for p in preds]) > 0.95  # boxes hold the objects


def test_sat_labels_differ_per_view_for_a_symmetric_object(gear, sim):
    """Each view's pose is T_cam_obj @ S_v for a group element S_v; the views of one
    instance label different elements with SAT, all the identity without."""
    G = gear.symmetry_transforms()
    for sat in (True, False):
        _, preds = run(gear, sim, sat=sat, sigma_px=0.0)
        elements: dict[int, set[int]] = {}
        for v, (pred, dets) in enumerate(zip(preds, sim[3])):
            for m, det in enumerate(dets):
                T = raw_pose(sim, v, det)
                err = np.abs(T[None] @ G - pred.T_cam_obj[m][None]).max(axis=(1, 2))
                assert err.min() < 1e-9
                elements.setdefault(det.gt_instance_id, set()).add(int(err.argmin()))
        if sat:
            assert all(len(e) > 1 for e in elements.values()), elements
        else:
            assert all(e == {0} for e in elements.values())


def test_sat_labels_equal_the_crop_datasets(gear, tmp_path):
    """For one rendered-layout instance, the oracle's keypoints and ROI bits are the
    training labels of KeypointCropDataset (same box, same SAT canonicalisation)."""
    from dkpmv.data.boxes import boxes_from_projection
    from dkpmv.data.crops import CropConfig, KeypointCropDataset
    from dkpmv.data.synthetic.writers import SyntheticInstanceRecord, write_synthetic_frame
    from dkpmv.geometry.transforms import invert_transform

    scene = make_scene(2, 3, np.random.default_rng(5), scene_number=1)
    W, H = scene.image_size
    verts = np.asarray(gear.mesh.vertices)
    for v in range(scene.num_views):
        T_cam_obj = scene.T_cam_world[v] @ scene.T_world_obj
        boxes = boxes_from_projection(verts, scene.K[v], T_cam_obj, (W, H))
        mask = np.zeros((H, W), np.uint8)
        for i, b in enumerate(boxes):  # a box-shaped "silhouette" per instance
            x1, y1, x2, y2 = np.round(b + [0.5, 0.5, -0.5, -0.5]).astype(int)
            mask[y1:y2 + 1, x1:x2 + 1] = 7 + i
        records = [SyntheticInstanceRecord(i + 1, 7 + i, 1.0, scene.T_world_obj[i], boxes[i],
                                           boxes[i]) for i in range(2)]
        write_synthetic_frame(tmp_path / "Gear_synthetic", f"000000_{v}",
                              np.full((H, W), 100, np.uint8), np.zeros((H, W)), mask,
                              scene.K[v], invert_transform(scene.T_cam_world[v]), records)
    data = KeypointCropDataset(tmp_path / "Gear_synthetic", gear, CropConfig(
        crop_size=64, num_keypoints=N_KP, jitter=0.0, augment=False, sat=True,
        min_visibility=0.0))
    src = OracleKeypointSource(gear, OracleConfig(num_keypoints=N_KP, sigma_px=0.0,
                                                  visibility="roi"))
    assert len(data) == 2 * scene.num_views
    for index in range(len(data)):
        item = data[index]
        _, stem, key = data.describe(index)
        v, inst = int(stem.split("_")[1]), int(key.split("_")[1])
        ctx = DetectionContext(K=scene.K, T_cam_world=scene.T_cam_world,
                               T_world_obj=scene.T_world_obj, instance_ids=scene.instance_ids)
        det = Detection(item["box"].numpy().astype(np.float64), 3, 1.0, inst)
        pred = src.predict_view(np.zeros((H, W), np.uint8), [det], v, ctx)
        window = CropWindow.from_array(item["crop"].numpy())
        np.testing.assert_allclose(pred.T_cam_obj[0], item["T_cam_obj"].numpy(), atol=1e-4)
        roi = item["roi"].numpy() > 0
        np.testing.assert_array_equal(pred.roi_prob[0] > 0, roi)
        np.testing.assert_allclose(pred.keypoints[0][roi],
                                   window.crop_to_image(item["keypoints"].numpy())[roi],
                                   atol=1e-3)


def test_degradations_have_the_configured_rates(gear, sim):
    _, clean = run(gear, sim, sigma_px=0.0, visibility="roi")
    vis = np.concatenate([p.visible for p in clean])
    kp = np.concatenate([p.keypoints for p in clean])

    _, noisy = run(gear, sim, sigma_px=3.0, visibility="roi")
    d = (np.concatenate([p.keypoints for p in noisy]) - kp)[vis]
    assert abs(d.std() - 3.0) < 0.1 and abs(d.mean()) < 0.1

    _, out = run(gear, sim, sigma_px=0.0, outlier_fraction=0.2, visibility="roi")
    moved = np.linalg.norm(np.concatenate([p.keypoints for p in out]) - kp, axis=-1) > 1e-9
    assert abs(moved.mean() - 0.2) < 0.02
    out_vis = np.concatenate([p.visible for p in out])
    np.testing.assert_array_equal(out_vis, vis)

    _, drop = run(gear, sim, sigma_px=0.0, dropout=0.1, visibility="roi")
    dvis = np.concatenate([p.visible for p in drop])
    assert not np.any(dvis & ~vis)
    assert abs(1.0 - dvis.sum() / vis.sum() - 0.1) < 0.02

    src, pose = run(gear, sim, sigma_px=0.0, rot_deg=2.0, trans_mm=2.0, visibility="roi")
    for p, c, v in zip(pose, clean, range(len(pose))):
        angle = rotation_angle_deg(p.T_cam_obj[:, :3, :3], c.T_cam_obj[:, :3, :3])
        np.testing.assert_allclose(angle, 2.0, atol=1e-6)
        shift = np.linalg.norm(p.T_cam_obj[:, :3, 3] - c.T_cam_obj[:, :3, 3], axis=-1)
        np.testing.assert_allclose(shift, 2.0, atol=1e-9)
        for m in range(len(p)):  # the error is a rotation about the object origin + a shift
            uv, _ = projection(src, sim[0].K[v], p.T_cam_obj[m])
            np.testing.assert_allclose(p.keypoints[m], uv, atol=1e-9)
        np.testing.assert_array_equal(p.visible, c.visible)  # visibility of the true pose
    # errors differ per view and instance
    R = np.concatenate([p.T_cam_obj[:, :3, 3] - c.T_cam_obj[:, :3, 3]
                        for p, c in zip(pose, clean)])
    assert len(np.unique(np.round(R, 6), axis=0)) == len(R)


def test_outliers_lie_in_the_crop_window(gear, sim):
    _, clean = run(gear, sim, sigma_px=0.0, visibility="roi")
    _, out = run(gear, sim, sigma_px=0.0, outlier_fraction=0.5, visibility="roi")
    for p, c in zip(out, clean):
        moved = np.linalg.norm(p.keypoints - c.keypoints, axis=-1) > 1e-9
        crop = p.keypoints_crop[moved]
        assert len(crop) and np.all((crop >= -0.5) & (crop < 256 - 0.5 + 1e-3))
        assert np.all(p.visible[moved] == c.visible[moved])


def test_seeding_is_deterministic_and_streams_are_independent(gear, sim):
    cfg = dict(sigma_px=2.0, outlier_fraction=0.1, dropout=0.1, rot_deg=1.0, trans_mm=1.0)
    _, a = run(gear, sim, **cfg)
    _, b = run(gear, sim, **cfg)
    for p, q in zip(a, b):
        np.testing.assert_array_equal(p.keypoints, q.keypoints)
        np.testing.assert_array_equal(p.visible, q.visible)
    _, c = run(gear, sim, seed=1, **cfg)
    assert not np.allclose(a[0].keypoints, c[0].keypoints)
    scene, ctx, images, dets = sim
    src = OracleKeypointSource(gear, OracleConfig(num_keypoints=N_KP, **cfg))
    other = src.predict_view(images[0], dets[0], 0, replace(ctx, seed=3))
    assert not np.allclose(a[0].keypoints, other.keypoints)
    # a detection's draws depend on its instance id, not on its position in the list
    rev = src.predict_view(images[0], dets[0][::-1], 0, ctx)
    np.testing.assert_array_equal(rev.keypoints[::-1], a[0].keypoints)
    # turning dropout on does not change the noise / outlier / pose draws
    _, nodrop = run(gear, sim, **{**cfg, "dropout": 0.0})
    np.testing.assert_array_equal(nodrop[0].keypoints, a[0].keypoints)
    assert np.all(nodrop[0].visible >= a[0].visible)


def test_false_detections_get_uniform_keypoints_in_the_crop(gear, sim):
    scene, ctx, images, dets = sim
    src = OracleKeypointSource(gear, OracleConfig(num_keypoints=N_KP))
    false = [Detection(np.array([10.0, 20.0, 60.0, 50.0]), 3, 0.5, None), dets[1][0]]
    pred = src.predict_view(images[1], false, 1, ctx)
    assert pred.gt_instance_ids.tolist() == [-1, dets[1][0].gt_instance_id]
    assert np.all(pred.visible[0]) and np.all(np.isnan(pred.T_cam_obj[0]))
    w = crop_window_from_box(false[0].box_xyxy, 256, 1.5)
    assert np.all(w.contains_crop(w.image_to_crop(pred.keypoints[0])))
    assert pred.keypoints[0].std(axis=0).min() > w.side / 4  # spread over the window
    again = src.predict_view(images[1], false, 1, ctx)
    np.testing.assert_array_equal(pred.keypoints, again.keypoints)
    with pytest.raises(ValueError, match="gt_instance_id"):
        src.predict_view(images[1], [Detection(np.array([0.0, 0, 9, 9]), 3, 1.0, 99)], 1, ctx)
    with pytest.raises(TypeError, match="predict_view"):
        src.predict(images[1], np.zeros((1, 4)))


def test_occlusion_visibility_reads_mask_and_depth(gear, sim):
    """Keypoints are visible where the instance's mask id is (within the pixel tolerance)
    and nothing is in front of them in the depth image; no mask -> roi."""
    scene, ctx, images, dets = sim
    H, W = images[0].shape
    det = dets[0][0]
    g = list(scene.instance_ids).index(det.gt_instance_id)
    mask_ids = np.asarray(scene.instance_ids) + 10
    src0 = OracleKeypointSource(gear, OracleConfig(num_keypoints=N_KP, sigma_px=0.0,
                                                   mask_tolerance_px=0))
    clean = src0.predict_view(images[0], [det], 0, ctx)
    roi, uv = clean.visible[0], clean.keypoints[0]
    _, z = projection(src0, scene.K[0], clean.T_cam_obj[0])  # the labelled points' depths

    def vis(mask, depth=None, src=src0):
        c = replace(ctx, masks=[mask] * 6, mask_ids=mask_ids,
                    extra={} if depth is None else {"depths": [depth] * 6})
        return src.predict_view(images[0], [det], 0, c).visible[0]

    full = np.full((H, W), mask_ids[g])
    np.testing.assert_array_equal(vis(full), roi)
    assert not vis(np.zeros((H, W), int)).any()
    assert not vis(np.full((H, W), mask_ids[(g + 1) % 4])).any()  # another instance
    # a vertical split: visible left of column c only (u/v not swapped)
    c = int(np.median(uv[roi, 0]))
    left = np.where(np.arange(W)[None, :] < c, mask_ids[g], 0).repeat(H, 0)
    np.testing.assert_array_equal(vis(left), roi & (np.rint(uv[:, 0]) < c))
    tol1 = OracleKeypointSource(gear, OracleConfig(num_keypoints=N_KP, sigma_px=0.0,
                                                   mask_tolerance_px=1))
    np.testing.assert_array_equal(vis(left, src=tol1), roi & (np.rint(uv[:, 0]) < c + 1))
    # depth: far background keeps all, a surface in front hides all, per-point in between
    np.testing.assert_array_equal(vis(full, np.full((H, W), 1e4)), roi)
    assert not vis(full, np.full((H, W), 1.0)).any()
    zmed = float(np.median(z[roi]))
    plane = np.full((H, W), zmed)
    np.testing.assert_array_equal(vis(full, plane), roi & (z <= zmed + 2.0))


@pytest.mark.parametrize("field, value", [
    ("sigma_px", -1.0), ("outlier_fraction", 1.5), ("dropout", -0.1), ("rot_deg", float("nan")),
    ("trans_mm", -2.0), ("visibility", "mask"), ("num_keypoints", 0), ("enlarge", 0.0),
    ("mask_tolerance_px", -1), ("seed", -3), ("sat", "yes"), ("num_keypoints", 2.5),
])
def test_a_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=f"OracleConfig.{field}"):
        OracleConfig(**{field: value})


def test_config_from_a_node_and_its_label():
    from dataclasses import fields

    assert [f.name for f in fields(OracleConfig)] == [
        f.name for f in fields(OracleKeypointsNode) if f.name != "name"]
    cfg = OracleConfig.from_node({"name": "oracle", "sigma_px": 3.0, "outlier_fraction": 0.2,
                                  "dropout": 0.1, "rot_deg": 2.0, "trans_mm": 2.0})
    assert cfg.label == "oracle σ3px 20%out 10%drop 2°/2mm"
    assert OracleConfig().label == "oracle σ1px"
    assert OracleConfig(sat=False).label == "oracle σ1px no-SAT"
    with pytest.raises(ValueError, match="unknown oracle option.*'sigma'"):
        OracleConfig.from_node({"name": "oracle", "sigma": 3.0})
