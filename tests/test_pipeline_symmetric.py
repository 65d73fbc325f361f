"""SAT keypoints of a symmetric part through the whole pipeline: one track per object and
the track relabelled into one labelling before solving."""

from __future__ import annotations

import numpy as np
import pytest
from integration_helpers import SatOracle, make_scene

from dkpmv.detection.base import DetectionContext
from dkpmv.detection.gt import GtDetector, GtDetectorConfig
from dkpmv.eval.matching_metrics import matching_precision_recall
from dkpmv.eval.protocol import DEFAULT_CRITERIA, EvalObject, criterion_errors
from dkpmv.matching import MultiViewMatcher
from dkpmv.objects import get_object
from dkpmv.pipeline import MultiViewPoseEstimator, PipelineConfig
from dkpmv.pose import make_solver


@pytest.fixture(scope="module")
def gear():
    return get_object("gear")


@pytest.mark.parametrize("relabel", [True, False])
def test_sat_views_one_track_and_pose_per_object(gear, relabel):
    crit = next(c for c in DEFAULT_CRITERIA if c.name == "rt_2_3")
    eval_obj = EvalObject.from_object_model(gear)
    n_ok = n_gt = 0
    for seed in (0, 1):
        scene = make_scene(6, 4, np.random.default_rng(seed), spacing=45.0)
        oracle = SatOracle(gear, gear.keypoints(64), gear.mesh.vertices, {1: scene},
                           noise_px=0.5, seed=seed)
        est = MultiViewPoseEstimator(
            detector=GtDetector(GtDetectorConfig(source="projection")), keypoints=oracle,
            matcher=MultiViewMatcher(), model_points=oracle.model_points,
            solver=make_solver("dkpmv"), class_id=gear.obj_id - 1,
            config=PipelineConfig(relabel_tracks=relabel),
            symmetries=gear.symmetry_transforms())
        ctx = DetectionContext(class_id=gear.obj_id - 1, T_world_obj=scene.T_world_obj,
                               instance_ids=scene.instance_ids, visibility=scene.visibility,
                               model_vertices=np.asarray(gear.mesh.vertices), seed=3)
        obs = est.observe(scene.images(), scene.K, scene.T_cam_world, ctx)
        gt_ids = [np.array([d.gt_instance_id for d in dets]) for dets in obs.detections]
        m = matching_precision_recall(obs.matches, gt_ids)
        assert m.precision == 1.0 and m.recall == 1.0
        assert all(len(t) == 4 for t in obs.matches.tracks)
        res = est.solve(obs)
        assert len(res.objects) == 6
        if relabel:  # solved on one labelling: the solver resolved no per-view elements
            assert all(o.estimate.view_symmetries is None for o in res.objects)
        err = criterion_errors(res.poses[:, None], scene.T_world_obj[None], eval_obj, crit)
        n_ok += int((err.min(axis=0) < 1).sum())
        n_gt += len(scene.T_world_obj)
    assert n_ok == n_gt


def _sat_track(gear, scene, P, noise_px=0.5, seed=0):
    """One Gear's SAT keypoints (model points P) in ``scene`` through observe():
    (estimator, observations, its one track, the oracle)."""
    oracle = SatOracle(gear, P, gear.mesh.vertices, {1: scene}, noise_px=noise_px, seed=seed)
    est = MultiViewPoseEstimator(
        detector=GtDetector(GtDetectorConfig(source="projection")), keypoints=oracle,
        matcher=MultiViewMatcher(), model_points=P, solver=make_solver("dkpmv"),
        class_id=gear.obj_id - 1, symmetries=gear.symmetry_transforms())
    ctx = DetectionContext(class_id=gear.obj_id - 1, T_world_obj=scene.T_world_obj,
                           instance_ids=scene.instance_ids, visibility=scene.visibility,
                           model_vertices=np.asarray(gear.mesh.vertices))
    obs = est.observe(scene.images(), scene.K, scene.T_cam_world, ctx)
    (track,) = obs.matches.tracks
    return est, obs, track, oracle


def test_relabelled_track_keypoints_are_one_labelling(gear):
    """Relabelling by the matcher's elements turns per-view SAT labels into the labels of
    one pose: re-projecting the first view's pose explains every view."""
    P = gear.keypoints(64)
    for seed in range(20):  # a pose whose views choose different SAT elements
        scene = make_scene(1, 4, np.random.default_rng(seed))
        T = scene.T_cam_world @ scene.T_world_obj[0]
        S = np.linalg.inv(T) @ SatOracle(gear, P, gear.mesh.vertices, {}).canonical(T)
        if not np.allclose(S, S[0], atol=1e-6):
            break
    est, obs, track, oracle = _sat_track(gear, scene, P, noise_px=0.0)
    raw = est.track_keypoints(obs, track.members)
    rel = est.track_keypoints(obs, track.members, track.relabeling)
    from dkpmv.pose.symmetry import model_point_errors

    u = track.seed_views[0]
    T_u = np.linalg.inv(scene.T_cam_world[u]) @ oracle.canonical(
        scene.T_cam_world[u] @ scene.T_world_obj[0])  # the seed view's labelling pose
    e_rel = model_point_errors(rel, P, T_u)
    e_raw = model_point_errors(raw, P, T_u)
    assert np.nanmax(np.where(np.isfinite(e_rel), e_rel, np.nan)) < 1e-6
    assert np.nanmax(np.where(np.isfinite(e_raw), e_raw, np.nan)) > 1.0


def test_relabeling_at_pose_recovers_the_matchers_elements(gear):
    """At the track's pose (or the ground truth) every view's relabelling is the one
    the matcher chose with exact keypoints; a member given a wrong element is put back."""
    scene = make_scene(1, 4, np.random.default_rng(0))
    est, obs, track, _ = _sat_track(gear, scene, gear.keypoints(64))
    res = est.solve(obs)
    (obj,) = res.objects
    assert est.relabeling_at_pose(obs, track.members, obj.T_world_obj, track.relabeling) == {
        v: track.relabeling.get(v, 0) for v in track.members}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_wrongly_relabelled_member_is_fixed_at_the_pose(gear, seed):
    """The two non-seed members relabelled a tooth and two teeth off (three labellings in
    four views; one wrong member alone the robust solver rejects): without the re-choice
    at the pose a solver with one common noise scale lands between elements, (2mm,3°)
    missed; with it, exact, with the default per-view noise weights too (which recover two
    of these three poses on their own: a relabelled view does not fit a 2D similarity of
    the pose's projections, so it weighs less)."""
    crit = next(c for c in DEFAULT_CRITERIA if c.name == "rt_2_3")
    eval_obj = EvalObject.from_object_model(gear)
    scene = make_scene(1, 4, np.random.default_rng(seed))
    est, obs, track, _ = _sat_track(gear, scene, gear.keypoints(64), seed=seed)
    others = [w for w in track.members if w not in track.seed_views]
    for w, teeth in zip(others, (1, 2)):
        track.relabeling[w] = (track.relabeling.get(w, 0) + teeth) % 14
    errs = {}
    for rounds, per_view in ((0, False), (1, False), (1, True)):
        est.config = PipelineConfig(relabel_at_pose=rounds, relabel_min_score=0.0)
        est.solver = make_solver("dkpmv", per_view_noise=per_view)
        (obj,) = est.solve(obs).objects
        errs[rounds, per_view] = float(criterion_errors(
            obj.T_world_obj[None, None], scene.T_world_obj[None], eval_obj, crit).min())
    assert errs[0, False] > 1.0 and errs[1, False] < 1.0 and errs[1, True] < 1.0, errs
