"""MultiViewPoseEstimator on simulated multi-instance scenes (oracle keypoints + GT boxes),
and end to end on a rendered scene with a random-init tiny network (wiring, not accuracy)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from integration_helpers import OracleKeypoints, SatOracle, make_scene, pose_error_transform

from dkpmv.detection.base import DetectionContext
from dkpmv.detection.gt import GtDetector, GtDetectorConfig
from dkpmv.eval.matching_metrics import matching_precision_recall
from dkpmv.geometry.transforms import rotation_angle_deg
from dkpmv.matching import MultiViewMatcher
from dkpmv.objects import get_object
from dkpmv.pipeline import MultiViewPoseEstimator, PipelineConfig, SceneEstimate, ViewKeypoints
from dkpmv.pose import make_solver

N_KP = 32


@pytest.fixture(scope="module")
def gear():
    return get_object("gear")


def _context(scene, obj) -> DetectionContext:
    return DetectionContext(
        class_id=obj.obj_id - 1, T_world_obj=scene.T_world_obj, instance_ids=scene.instance_ids,
        visibility=scene.visibility, model_vertices=np.asarray(obj.mesh.vertices), seed=3)


def _estimator(obj, oracle, detector_config=None, solver="dkpmv", **pipeline):
    return MultiViewPoseEstimator(
        detector=GtDetector(detector_config or GtDetectorConfig(source="projection")),
        keypoints=oracle, matcher=MultiViewMatcher(), model_points=oracle.model_points,
        solver=make_solver(solver), class_id=obj.obj_id - 1, config=PipelineConfig(**pipeline))


def _nearest_gt_errors(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                        np.ndarray]:
    """Per estimate: index of the nearest GT (by translation), its rotation (deg) and
    translation (mm) errors (plain, no symmetry: the oracle gives the exact GT keypoints)."""
    d = np.linalg.norm(T_est[:, None, :3, 3] - T_gt[None, :, :3, 3], axis=-1)
    g = d.argmin(axis=1)
    rot = rotation_angle_deg(T_est[:, :3, :3], T_gt[g, :3, :3])
    return g, rot, d[np.arange(len(g)), g]


def test_recovers_every_instance_with_correct_tracks(gear):
    scene = make_scene(5, 4, np.random.default_rng(0))
    oracle = OracleKeypoints(gear.keypoints(N_KP), gear.mesh.vertices, {1: scene}, seed=1)
    est = _estimator(gear, oracle)
    obs = est.observe(scene.images(), scene.K, scene.T_cam_world, _context(scene, gear))

    assert obs.num_views == 4
    assert [len(d) for d in obs.detections] == [5, 5, 5, 5]
    for vk, dets in zip(obs.keypoints, obs.detections):
        assert vk.keypoints.shape == (len(dets), N_KP, 2)
        assert vk.visible.shape == vk.confidence.shape == (len(dets), N_KP)
        assert vk.visible.dtype == bool
    assert set(obs.timings_ms) == {"detection", "keypoints", "matching", "completion"}
    assert all(t >= 0 for t in obs.timings_ms.values())

    # tracks: one per object, every member the same GT instance
    gt_ids = [np.array([d.gt_instance_id for d in dets]) for dets in obs.detections]
    scores = matching_precision_recall(obs.matches, gt_ids)
    assert scores.precision == 1.0 and scores.recall == 1.0
    assert len(obs.matches.tracks) == 5
    for track in obs.matches.tracks:
        assert len({int(gt_ids[v][i]) for v, i in track.members.items()}) == 1
        assert len(track.members) == 4

    res = est.solve(obs)
    assert isinstance(res, SceneEstimate)
    assert res.poses.shape == (5, 4, 4) and res.scores.shape == (5,)
    assert np.all((res.scores > 0.5) & (res.scores <= 1.0))
    assert set(res.timings_ms) == {"detection", "keypoints", "matching", "completion",
                                   "solver"}
    assert res.failures == []
    g, rot, trans = _nearest_gt_errors(res.poses, scene.T_world_obj)
    assert sorted(g.tolist()) == list(range(5))  # every instance exactly once
    assert np.all(rot < 1.0) and np.all(trans < 1.0)
    for obj_pose in res.objects:
        gid = {int(gt_ids[v][i]) for v, i in obj_pose.support.items()}
        assert len(gid) == 1
        assert obj_pose.estimate.success
        assert obj_pose.estimate.inliers.shape == (4, N_KP)


def test_solvers_share_the_observations(gear):
    scene = make_scene(3, 4, np.random.default_rng(1))
    oracle = OracleKeypoints(gear.keypoints(N_KP), gear.mesh.vertices, {1: scene}, seed=2)
    est = _estimator(gear, oracle)
    obs = est.observe(scene.images(), scene.K, scene.T_cam_world, _context(scene, gear))
    calls = oracle.calls
    for name, overrides in (("dkpmv", {"refine": False}), ("pnp_fusion", {})):
        res = est.solve(obs, make_solver(name, **overrides))
        _, rot, trans = _nearest_gt_errors(res.poses, scene.T_world_obj)
        assert len(res.objects) == 3
        assert np.all(rot < 2.0) and np.all(trans < 2.0), name
    assert oracle.calls == calls  # solving does not re-run the keypoint source


def test_wrong_keypoints_give_wrong_poses(gear):
    """A consistently wrong keypoint source yields poses off by exactly that error."""
    scene = make_scene(3, 4, np.random.default_rng(2))
    err = pose_error_transform(25.0, 20.0)
    oracle = OracleKeypoints(gear.keypoints(N_KP), gear.mesh.vertices, {1: scene}, seed=3,
                             noise_px=0.0, pose_error=err)
    res = _estimator(gear, oracle).estimate(scene.images(), scene.K, scene.T_cam_world,
                                            _context(scene, gear))
    g, rot, _ = _nearest_gt_errors(res.poses, scene.T_world_obj @ err)
    assert len(res.objects) == 3 and np.all(rot < 0.5)
    np.testing.assert_allclose(res.poses, (scene.T_world_obj @ err)[g], atol=0.05)


def test_missed_detections_and_false_positives(gear):
    """Objects missed in some views still form tracks; false boxes stay unmatched."""
    scene = make_scene(4, 5, np.random.default_rng(3))
    oracle = OracleKeypoints(gear.keypoints(N_KP), gear.mesh.vertices, {1: scene}, seed=4)
    det = GtDetectorConfig(source="projection", miss_rate=0.2, false_positive_rate=1.0, seed=5)
    est = _estimator(gear, oracle, det, complete_views=False)  # the matcher's tracks alone
    obs = est.observe(scene.images(), scene.K, scene.T_cam_world, _context(scene, gear))
    n_false = sum(d.gt_instance_id is None for dets in obs.detections for d in dets)
    n_missed = 4 * 5 - sum(d.gt_instance_id is not None for dets in obs.detections for d in dets)
    assert n_false > 0 and n_missed > 0  # the seed exercises both
    gt_ids = [np.array([-1 if d.gt_instance_id is None else d.gt_instance_id for d in dets])
              for dets in obs.detections]
    scores = matching_precision_recall(obs.matches, gt_ids)
    assert scores.precision == 1.0 and scores.false_unmatched == 1.0
    res = est.solve(obs)
    _, rot, trans = _nearest_gt_errors(res.poses, scene.T_world_obj)
    assert len(res.objects) == 4
    assert np.all(rot < 1.5) and np.all(trans < 1.5)


def _missing_members(obs, n_views):
    return sum(n_views - len(t.members) for t in obs.matches.tracks)


def test_complete_views_recovers_missed_detections(gear):
    """complete_views: a track's object is found in the views the detector missed it in;
    the added boxes are marked, carry the right keypoints and the poses stay exact."""
    scene = make_scene(5, 4, np.random.default_rng(3))
    det = GtDetectorConfig(source="projection", miss_rate=0.3, seed=5)
    oracle = OracleKeypoints(gear.keypoints(N_KP), gear.mesh.vertices, {1: scene}, seed=4)
    plain = _estimator(gear, oracle, det, complete_views=False).observe(
        scene.images(), scene.K, scene.T_cam_world, _context(scene, gear))
    missing = _missing_members(plain, 4)
    assert missing > 0  # the seed misses some views of tracked objects
    est = _estimator(gear, oracle, det, complete_views=True)
    obs = est.observe(scene.images(), scene.K, scene.T_cam_world, _context(scene, gear))
    assert _missing_members(obs, 4) == 0
    added = [(v, i) for v, dets in enumerate(obs.detections) for i, d in enumerate(dets)
             if d.origin == "completion"]
    assert len(added) == missing
    for v, dets in enumerate(obs.detections):
        assert obs.keypoints[v].keypoints.shape == (len(dets), N_KP, 2)
        assert len(obs.matches.assignment[v]) == len(dets)
    # every completed member is its track's object: the box the oracle assigns to it (IoU
    # >= 0.5 with its projection) is the object the detector's members see
    images = scene.images()
    for track in obs.matches.tracks:
        ids = {obs.detections[v][i].gt_instance_id for v, i in track.members.items()
               if obs.detections[v][i].origin == "detector"}
        assert len(ids) == 1
        for v, i in track.members.items():
            if obs.detections[v][i].origin == "completion":
                g = oracle.predict(images[v], obs.detections[v][i].box_xyxy[None]).gt_index[0]
                assert g >= 0 and int(scene.instance_ids[g]) in ids
    res = est.solve(obs)
    _, rot, trans = _nearest_gt_errors(res.poses, scene.T_world_obj)
    # a view whose detection already covers the projection gets no box: with every box
    # there, nothing is completed
    full = _estimator(gear, oracle, complete_views=True).observe(
        scene.images(), scene.K, scene.T_cam_world, _context(scene, gear))
    assert not any(d.origin == "completion" for dets in full.detections for d in dets)
    # (an object detected in fewer than two views has no track to complete)
    assert len(res.objects) == len(obs.matches.tracks) >= 4
    assert np.all(rot < 1.0) and np.all(trans < 1.0)
    assert all(len(o.support) == 4 for o in res.objects)


def test_complete_views_rejects_keypoints_the_track_does_not_explain(gear):
    """A box whose keypoints belong to no part of the track (here: random keypoints, as on
    a part hidden in that view) does not join it."""
    scene = make_scene(5, 4, np.random.default_rng(3))
    det = GtDetectorConfig(source="projection", miss_rate=0.3, seed=5)
    # IoU 0.99: only the detector's own (projected-mesh) boxes get the true keypoints
    oracle = OracleKeypoints(gear.keypoints(N_KP), gear.mesh.vertices, {1: scene}, seed=4,
                             min_iou=0.99)
    est = _estimator(gear, oracle, det, complete_views=True)
    obs = est.observe(scene.images(), scene.K, scene.T_cam_world, _context(scene, gear))
    assert not any(d.origin == "completion" for dets in obs.detections for d in dets)
    assert _missing_members(obs, 4) > 0


class _SeenOnce:
    """The ground-truth detector, but instance ``instance_id`` is found in ``view`` only
    (with ``score``): no pair of views holds it, so the matcher cannot track it."""

    def __init__(self, instance_id: int, view: int, score: float = 1.0) -> None:
        self.inner = GtDetector(GtDetectorConfig(source="projection"))
        self.instance_id, self.view, self.score = instance_id, view, score

    def detect(self, images, context):
        out = []
        for v, dets in enumerate(self.inner.detect(images, context)):
            mine = [d for d in dets if d.gt_instance_id != self.instance_id]
            if v == self.view:
                mine += [dataclasses.replace(d, score=self.score) for d in dets
                         if d.gt_instance_id == self.instance_id]
            out.append(mine)
        return out


def _seen_once_estimator(gear, scene, oracle, score=1.0, symmetries=None, **pipeline):
    est = MultiViewPoseEstimator(
        detector=_SeenOnce(int(scene.instance_ids[2]), view=1, score=score), keypoints=oracle,
        matcher=MultiViewMatcher(), model_points=oracle.model_points,
        solver=make_solver("dkpmv"), class_id=gear.obj_id - 1,
        config=PipelineConfig(**pipeline), symmetries=symmetries)
    return est


@pytest.mark.parametrize("sat", [False, True])
def test_seed_single_views_tracks_an_object_detected_in_one_view(gear, sat):
    """seed_single_views: the object the detector found in one view only gets a track in
    every view (its single-view pose places the boxes), each member is that object, and
    its pose is exact; without it the object is lost. With SAT labels (each view its own
    symmetry element) the pair is relabelled and the orientation cue applies."""
    scene = make_scene(5, 4, np.random.default_rng(3))
    if sat:
        oracle = SatOracle(gear, gear.keypoints(64), gear.mesh.vertices, {1: scene},
                           noise_px=0.5, seed=4)
        group = gear.symmetry_transforms()
    else:
        oracle = OracleKeypoints(gear.keypoints(N_KP), gear.mesh.vertices, {1: scene}, seed=4)
        group = None
    target = int(scene.instance_ids[2])
    ctx = _context(scene, gear)
    images = scene.images()
    plain = _seen_once_estimator(gear, scene, oracle, symmetries=group).observe(
        images, scene.K, scene.T_cam_world, ctx)
    assert len(plain.matches.tracks) == 4 and plain.matches.unmatched == [(1, 4)]

    est = _seen_once_estimator(gear, scene, oracle, symmetries=group, seed_single_views=True)
    obs = est.observe(images, scene.K, scene.T_cam_world, ctx)
    assert len(obs.matches.tracks) == 5 and obs.matches.unmatched == []
    seeded = obs.matches.tracks[-1]
    assert sorted(seeded.members) == [0, 1, 2, 3] and seeded.seed_views[0] == 1
    assert obs.detections[1][seeded.members[1]].gt_instance_id == target
    for v, i in seeded.members.items():
        if v != 1:
            assert obs.detections[v][i].origin == "completion"
            g = oracle.predict(images[v], obs.detections[v][i].box_xyxy[None]).gt_index[0]
            assert int(scene.instance_ids[g]) == target
        assert len(obs.matches.assignment[v]) == len(obs.detections[v])
    res = est.solve(obs)
    g, rot, trans = _nearest_gt_errors(res.poses, scene.T_world_obj)
    assert sorted(g) == [0, 1, 2, 3, 4] and np.all(trans < 1.0)
    if not sat:  # (the Gear's symmetries turn it about its axis through the origin)
        assert np.all(rot < 1.0)


def test_seed_single_views_needs_a_confident_seed_and_a_verified_pair(gear):
    """A detection below seed_min_score seeds nothing; nor does one whose proposed boxes
    find keypoints the seed's epipolar geometry does not explain (random keypoints)."""
    scene = make_scene(5, 4, np.random.default_rng(3))
    oracle = OracleKeypoints(gear.keypoints(N_KP), gear.mesh.vertices, {1: scene}, seed=4)
    ctx = _context(scene, gear)
    low = _seen_once_estimator(gear, scene, oracle, score=0.3, seed_single_views=True)
    obs = low.observe(scene.images(), scene.K, scene.T_cam_world, ctx)
    assert len(obs.matches.tracks) == 4 and obs.matches.unmatched == [(1, 4)]
    strict = OracleKeypoints(gear.keypoints(N_KP), gear.mesh.vertices, {1: scene}, seed=4,
                             min_iou=0.99)  # proposed boxes get random keypoints
    est = _seen_once_estimator(gear, scene, strict, seed_single_views=True)
    obs = est.observe(scene.images(), scene.K, scene.T_cam_world, ctx)
    assert len(obs.matches.tracks) == 4 and obs.matches.unmatched == [(1, 4)]
    assert not any(d.origin == "completion" for dets in obs.detections for d in dets)
    with pytest.raises(ValueError, match="seed_min_score"):
        PipelineConfig(seed_min_score=1.5)


def test_confidence_gates_keypoints(gear):
    """min_confidence hides keypoints; with every keypoint hidden no track forms."""
    scene = make_scene(2, 3, np.random.default_rng(4))

    class Low(OracleKeypoints):
        def predict(self, image, boxes):
            p = super().predict(image, boxes)
            p.confidence = np.full_like(p.confidence, 0.2)
            return p

    oracle = Low(gear.keypoints(N_KP), gear.mesh.vertices, {1: scene})
    est = _estimator(gear, oracle, min_confidence=0.5)
    res = est.estimate(scene.images(), scene.K, scene.T_cam_world, _context(scene, gear))
    assert res.objects == [] and res.poses.shape == (0, 4, 4) and res.scores.shape == (0,)
    est = _estimator(gear, oracle, min_confidence=0.1)
    res = est.estimate(scene.images(), scene.K, scene.T_cam_world, _context(scene, gear))
    assert len(res.objects) == 2


def test_empty_views(gear):
    scene = make_scene(2, 3, np.random.default_rng(5))
    oracle = OracleKeypoints(gear.keypoints(N_KP), gear.mesh.vertices, {1: scene})
    ctx = _context(scene, gear)
    ctx.visibility = np.zeros_like(scene.visibility)  # GtDetector drops invisible instances
    res = _estimator(gear, oracle).estimate(scene.images(), scene.K, scene.T_cam_world, ctx)
    assert res.objects == [] and oracle.calls == 0
    assert "solver" in res.timings_ms


def test_bad_inputs_raise_naming_the_argument(gear):
    scene = make_scene(2, 3, np.random.default_rng(6))
    oracle = OracleKeypoints(gear.keypoints(N_KP), gear.mesh.vertices, {1: scene})
    with pytest.raises(ValueError, match="model_points"):
        MultiViewPoseEstimator(GtDetector(), oracle, MultiViewMatcher(), np.zeros((5, 2)),
                               make_solver("dkpmv"))
    with pytest.raises(ValueError, match="model_points"):
        MultiViewPoseEstimator(GtDetector(), oracle, MultiViewMatcher(),
                               np.full((5, 3), np.nan), make_solver("dkpmv"))
    with pytest.raises(ValueError, match="min_track_views"):
        PipelineConfig(min_track_views=1)
    with pytest.raises(ValueError, match="min_confidence"):
        PipelineConfig(min_confidence=1.5)
    with pytest.raises(ValueError, match="score"):
        PipelineConfig(score="best")
    est = _estimator(gear, oracle)
    ctx = _context(scene, gear)
    images = scene.images()
    with pytest.raises(ValueError, match="K"):
        est.observe(images, scene.K[:2], scene.T_cam_world, ctx)
    with pytest.raises(ValueError, match="T_cam_world"):
        est.observe(images, scene.K, scene.T_cam_world[:, :3], ctx)
    with pytest.raises(ValueError, match="K, T_cam_world"):
        est.observe(images[:2], scene.K, scene.T_cam_world, ctx)
    # a keypoint source whose N differs from model_points'
    wrong = _estimator(gear, OracleKeypoints(gear.keypoints(N_KP // 2), gear.mesh.vertices,
                                             {1: scene}))
    wrong.model_points = gear.keypoints(N_KP)
    with pytest.raises(ValueError, match="keypoint source"):
        wrong.observe(images, scene.K, scene.T_cam_world, ctx)


def _sat_run(gear, seeds, symmetries=None):
    from dkpmv.eval.protocol import DEFAULT_CRITERIA, EvalObject, criterion_errors

    crit = next(c for c in DEFAULT_CRITERIA if c.name == "rt_5_10")
    eval_obj = EvalObject.from_object_model(gear)
    n_ok = n_gt = n_disagree = 0
    for seed in seeds:
        scene = make_scene(5, 4, np.random.default_rng(seed))
        oracle = SatOracle(gear, gear.keypoints(64), gear.mesh.vertices, {1: scene},
                           noise_px=0.5, seed=seed)
        for T_wo in scene.T_world_obj:
            T = scene.T_cam_world @ T_wo
            S = np.linalg.inv(T) @ oracle.canonical(T)  # (V, 4, 4) chosen symmetry per view
            n_disagree += not np.allclose(S, S[0], atol=1e-6)
        est = _estimator(gear, oracle)
        est.symmetries = symmetries
        obs = est.observe(scene.images(), scene.K, scene.T_cam_world, _context(scene, gear))
        gt_ids = [np.array([d.gt_instance_id for d in dets]) for dets in obs.detections]
        m = matching_precision_recall(obs.matches, gt_ids)
        assert m.precision == 1.0 and m.recall == 1.0
        res = est.solve(obs)
        err = criterion_errors(res.poses[:, None], scene.T_world_obj[None], eval_obj, crit)
        n_ok += int((err.min(axis=0) < 1).sum())
        n_gt += len(scene.T_world_obj)
    return n_ok / n_gt, n_disagree


def test_sat_canonical_keypoints_across_views(gear):
    """SAT labels are canonical per *view*: for most instances the views choose different
    symmetry elements S*, so keypoint i is not the same physical point in every view. The
    matching is unaffected and most poses are still found (the view-pair RANSAC picks views
    that agree), but not all: with perfect SAT keypoints the (5 mm, 10°) recall of a 4-view
    Gear is ~85 % here, vs 100 % with raw-pose keypoints (test above). The evaluation gives
    the solvers the symmetry group for SAT checkpoints (symmetric_fusion=null: auto)."""
    recall, n_disagree = _sat_run(gear, seeds=(0, 1))
    assert n_disagree >= 5  # of 10 instances: the effect is real, not a corner case
    assert recall >= 0.7


@pytest.mark.xfail(strict=True, reason="without the symmetry group the solvers assume one "
                   "labelling for all views, which SAT keypoints break (see the test above)")
def test_sat_canonical_keypoints_full_recall_needs_the_group(gear):
    recall, _ = _sat_run(gear, seeds=(0, 1))
    assert recall == 1.0


def test_sat_canonical_keypoints_with_the_symmetry_group(gear):
    """Given the group (``symmetries=``, what eval_robi passes for SAT checkpoints), the
    solvers resolve each view's element: every pose is found."""
    recall, _ = _sat_run(gear, seeds=(0, 1), symmetries=gear.symmetry_transforms())
    assert recall == 1.0


def test_training_labels_and_predictor_share_crop_geometry(tmp_path):
    """A network that reproduced its training labels exactly would give the projected
    keypoints in image pixels through the predictor: same crop window for the same box,
    same crop -> image map (train/inference conventions agree)."""
    import torch
    from integration_helpers import tiny_model_config

    from dkpmv.data.crops import CropConfig, KeypointCropDataset, load_frames
    from dkpmv.data.synthetic.config import EngineConfig
    from dkpmv.data.synthetic.engine import DatasetConfig, render_dataset
    from dkpmv.geometry.camera import project_points
    from dkpmv.geometry.crop import crops_to_image
    from dkpmv.models import KeypointNetSAT, KeypointPredictor

    gear = get_object("gear")
    engine = EngineConfig(sensor="ensenso", views=1)
    engine.render.scale = 0.25
    engine.scene.min_instances, engine.scene.max_instances = 3, 4
    engine.scene.decomposition = "hull"
    render_dataset(DatasetConfig(object="gear", split="train", num_scenes=1, workers=1,
                                 output_root=str(tmp_path), engine=engine), progress=False)
    ds = KeypointCropDataset(load_frames(tmp_path / "Gear_synthetic", "ensenso"), gear,
                             CropConfig(crop_size=64, num_keypoints=16, levels=4, jitter=0.0,
                                        augment=False, sat=False))
    assert len(ds) >= 2
    torch.manual_seed(0)
    predictor = KeypointPredictor(KeypointNetSAT(tiny_model_config(16), gear.keypoints(16)),
                                  crop_size=64, enlarge=ds.config.enlarge, device="cpu")
    P = predictor.keypoints_3d
    for k in range(len(ds)):
        item = {key: v.numpy().astype(np.float64) for key, v in ds[k].items()}
        window = predictor.windows_for_boxes(item["box"][None])[0]
        np.testing.assert_allclose(window.as_array(), item["crop"], atol=1e-3)
        T, K = item["T_cam_obj_raw"], item["K"]
        uv, _ = project_points(K, P @ T[:3, :3].T + T[:3, 3])
        img = crops_to_image(item["keypoints"][None], window.as_array()[None])[0]
        np.testing.assert_allclose(img, uv, atol=1e-3)


@pytest.mark.slow
def test_end_to_end_rendered_scene_tiny_model(tmp_path):
    """Render a small 4-view Gear pile with the synthetic engine, run a random-init tiny
    network through the whole pipeline: checks wiring and shapes, not accuracy."""
    from integration_helpers import write_tiny_checkpoint

    from dkpmv.data.robi import list_robi_scenes, read_robi_scene
    from dkpmv.data.synthetic.config import EngineConfig
    from dkpmv.data.synthetic.engine import DatasetConfig, render_dataset
    from dkpmv.detection.base import DetectionContext
    from dkpmv.models import KeypointPredictor

    engine = EngineConfig(sensor="ensenso", views=4)
    engine.render.scale = 0.25
    engine.scene.min_instances, engine.scene.max_instances = 3, 4
    engine.scene.decomposition = "hull"
    render_dataset(DatasetConfig(object="gear", split="test", num_scenes=1, base_seed=7,
                                 output_root=str(tmp_path / "data"), workers=1, engine=engine),
                   progress=False)
    scene = read_robi_scene(list_robi_scenes(tmp_path / "data", "gear", "ensenso")[0], "ensenso")
    obj = get_object("gear")
    predictor = KeypointPredictor.from_checkpoint(
        write_tiny_checkpoint(tmp_path / "ckpt" / "best.pt", "gear", 16), device="cpu")
    est = MultiViewPoseEstimator(
        GtDetector(), predictor, MultiViewMatcher(), predictor.keypoints_3d,
        make_solver("dkpmv"), class_id=obj.obj_id - 1)
    images = [v.load_image() for v in scene.views]
    context = DetectionContext.from_scene(scene, obj, 0)
    obs = est.observe(images, scene.K, scene.T_cam_world, context)
    n_det = [len(d) for d in obs.detections]
    assert sum(n_det) > 0  # mask boxes of the rendered instances
    for vk, n in zip(obs.keypoints, n_det):
        assert vk.keypoints.shape == (n, 16, 2) and np.all(np.isfinite(vk.keypoints))
        assert np.all((vk.confidence >= 0) & (vk.confidence <= 1))
    assert len(obs.matches.assignment) == 4
    res = est.solve(obs)
    assert res.poses.shape == (len(res.objects), 4, 4)
    assert set(res.timings_ms) == {"detection", "keypoints", "matching", "completion",
                                   "solver"}


def test_calibrated_weights_reach_the_solver(gear):
    """A source's ``weights`` (calibrated) are the solver weights; without them (or with
    calibrated_weights off), the confidence; with use_confidence_weights off, none."""
    scene = make_scene(2, 3, np.random.default_rng(6))

    class Calibrated(OracleKeypoints):
        def predict(self, image, boxes):
            p = super().predict(image, boxes)
            p.weights = np.full(p.confidence.shape, 0.25)
            return p

    for source, expected in ((Calibrated, 0.25), (OracleKeypoints, None)):
        oracle = source(gear.keypoints(N_KP), gear.mesh.vertices, {1: scene})
        est = _estimator(gear, oracle)
        obs = est.observe(scene.images(), scene.K, scene.T_cam_world, _context(scene, gear))
        track = obs.matches.tracks[0]
        w = est.track_keypoints(obs, track.members).weights
        v, i = next(iter(track.members.items()))
        want = obs.keypoints[v].confidence[i] if expected is None else expected
        np.testing.assert_allclose(w[v], np.clip(want, 0, 1))
    oracle = Calibrated(gear.keypoints(N_KP), gear.mesh.vertices, {1: scene})
    est = _estimator(gear, oracle, calibrated_weights=False)  # the raw confidence
    obs = est.observe(scene.images(), scene.K, scene.T_cam_world, _context(scene, gear))
    track = obs.matches.tracks[0]
    v, i = next(iter(track.members.items()))
    np.testing.assert_allclose(est.track_keypoints(obs, track.members).weights[v],
                               np.clip(obs.keypoints[v].confidence[i], 0, 1))
    est = _estimator(gear, oracle, use_confidence_weights=False)
    obs = est.observe(scene.images(), scene.K, scene.T_cam_world, _context(scene, gear))
    assert est.track_keypoints(obs, obs.matches.tracks[0].members).weights is None


class _ShiftedSolver:
    """dkpmv's pose moved 15 mm (tens of px in every view); ``lenient``: it also calls
    every usable observation an inlier, as a solver with wide own gates would."""

    def __init__(self, lenient: bool = False):
        self.inner, self.lenient = make_solver("dkpmv"), lenient

    def estimate(self, obs, model_points, symmetries=None):
        from dataclasses import replace

        from dkpmv.pose.solver import finalize_estimate

        est = self.inner.estimate(obs, model_points, symmetries)
        shift = np.eye(4)
        shift[:3, 3] = [15.0, 0.0, 0.0]
        bad = finalize_estimate(obs, model_points, shift @ est.T_world_obj, 8.0, None, {})
        return replace(bad, inliers=obs.usable().copy()) if self.lenient else bad


def test_scores_use_one_gate_for_every_estimate(gear):
    """A solver whose own (e.g. noise-adaptive) gates call every observation an inlier
    cannot make a poor pose score well: the pipeline scores at score_gate_px."""
    scene = make_scene(2, 4, np.random.default_rng(7))
    oracle = OracleKeypoints(gear.keypoints(N_KP), gear.mesh.vertices, {1: scene}, seed=2)
    for gate, low in ((8.0, True), (None, False)):
        est = _estimator(gear, oracle, score_gate_px=gate, dedup="none", min_score=0.0)
        obs = est.observe(scene.images(), scene.K, scene.T_cam_world, _context(scene, gear))
        good = est.solve(obs).scores
        poor = est.solve(obs, _ShiftedSolver(lenient=True)).scores
        assert np.all(good > 0.5)
        assert np.all(poor < 0.2) if low else np.all(poor > 0.9)
    with pytest.raises(ValueError, match="score_gate_px"):
        PipelineConfig(score_gate_px=0.0)


def test_min_score_drops_poorly_supported_estimates(gear):
    """Estimates below min_score (a pose 15 mm off: few observations within the scoring
    gate) are dropped and reported; min_score=0 keeps them; good ones stay."""
    scene = make_scene(3, 4, np.random.default_rng(8))
    oracle = OracleKeypoints(gear.keypoints(N_KP), gear.mesh.vertices, {1: scene}, seed=2)
    est = _estimator(gear, oracle)
    obs = est.observe(scene.images(), scene.K, scene.T_cam_world, _context(scene, gear))
    kept = est.solve(obs)
    assert len(kept.objects) == 3 and np.all(kept.scores >= 0.1)
    dropped = est.solve(obs, _ShiftedSolver())
    assert dropped.objects == []
    assert sum("below min_score" in f for f in dropped.failures) == 3
    assert len(_estimator(gear, oracle, min_score=0.0).solve(obs, _ShiftedSolver()).objects) == 3
    with pytest.raises(ValueError, match="min_score"):
        PipelineConfig(min_score=1.5)


class _RecordingMatcher(MultiViewMatcher):
    """The pipeline's matcher, recording the extra arguments it is called with."""

    def match(self, keypoints, visible, K, T_cam_world, **kwargs):
        self.kwargs = kwargs
        return super().match(keypoints, visible, K, T_cam_world, **kwargs)


@pytest.mark.parametrize("with_group", [True, False])
def test_orientation_cue_only_for_a_symmetry_group(gear, with_group):
    """The pipeline computes each detection's single-view orientation for the matcher's
    orientation cue only when it has a symmetry group (SAT keypoints of a symmetric part):
    without one the cue would only veto joins."""
    scene = make_scene(4, 3, np.random.default_rng(7))
    oracle = SatOracle(gear, gear.keypoints(64), gear.mesh.vertices, {1: scene},
                       noise_px=0.5, seed=7)
    matcher = _RecordingMatcher()
    est = MultiViewPoseEstimator(
        GtDetector(GtDetectorConfig(source="projection")), oracle, matcher,
        oracle.model_points, make_solver("dkpmv"), class_id=gear.obj_id - 1,
        symmetries=gear.symmetry_transforms() if with_group else None)
    obs = est.observe(scene.images(), scene.K, scene.T_cam_world, _context(scene, gear))
    if not with_group:
        assert "orientations" not in matcher.kwargs
        return
    R = matcher.kwargs["orientations"]
    assert [r.shape for r in R] == [(len(d), 3, 3) for d in obs.detections]
    assert matcher.kwargs["element_rotations"].shape == (len(gear.symmetry_transforms()), 3, 3)
    gt_ids = [np.array([d.gt_instance_id for d in dets]) for dets in obs.detections]
    m = matching_precision_recall(obs.matches, gt_ids)
    assert m.precision == 1.0 and m.recall == 1.0
    assert est.solve(obs).poses.shape == (4, 4, 4)


def test_view_keypoints_appended_keeps_weights_where_both_have_them():
    N = 3
    a = ViewKeypoints(np.zeros((1, N, 2)), np.ones((1, N), bool), np.ones((1, N)),
                      np.full((1, N), 0.5))
    b = ViewKeypoints(np.ones((2, N, 2)), np.zeros((2, N), bool), np.zeros((2, N)),
                      np.full((2, N), 0.25))
    ab = a.appended(b, np.array([1]))
    assert ab.keypoints.shape == (2, N, 2) and ab.visible.tolist() == [[True] * N, [False] * N]
    np.testing.assert_array_equal(ab.weights, [[0.5] * N, [0.25] * N])
    empty = ViewKeypoints(np.zeros((0, N, 2)), np.zeros((0, N), bool), np.zeros((0, N)))
    np.testing.assert_array_equal(empty.appended(b, np.array([0])).weights, [[0.25] * N])
    unweighted = ViewKeypoints(a.keypoints, a.visible, a.confidence)
    assert unweighted.appended(b, np.array([0])).weights is None
