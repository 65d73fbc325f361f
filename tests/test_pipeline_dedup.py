"""One estimate per object: fragments of one object's track are merged (or suppressed)."""

from __future__ import annotations

import numpy as np
import pytest
from integration_helpers import OracleKeypoints, make_scene

from dkpmv.detection.base import DetectionContext
from dkpmv.detection.gt import GtDetector, GtDetectorConfig
from dkpmv.geometry.transforms import make_transform, rotation_from_axis_angle
from dkpmv.matching import MatchResult, MultiViewMatcher, Track
from dkpmv.objects import get_object
from dkpmv.pipeline import MultiViewPoseEstimator, PipelineConfig
from dkpmv.pose import make_solver


class SplittingMatcher(MultiViewMatcher):
    """The real matcher, then every track cut into two halves of its views (the failure
    mode of a matcher that misses the link between two groups of views)."""

    def match(self, *args, **kwargs) -> MatchResult:
        res = super().match(*args, **kwargs)
        tracks = []
        for t in res.tracks:
            views = t.views
            for half in (views[: len(views) // 2], views[len(views) // 2:]):
                tracks.append(Track({w: t.members[w] for w in half}, t.seed_views))
        assignment = [np.full_like(a, -1) for a in res.assignment]
        for k, t in enumerate(tracks):
            for w, i in t.members.items():
                assignment[w][i] = k
        return MatchResult(tracks, assignment, res.timings_ms)


@pytest.fixture(scope="module")
def setup():
    gear = get_object("gear")
    scene = make_scene(4, 8, np.random.default_rng(3))
    oracle = OracleKeypoints(gear.keypoints(64), gear.mesh.vertices, {1: scene}, seed=1)
    context = DetectionContext(class_id=gear.obj_id - 1, T_world_obj=scene.T_world_obj,
                               instance_ids=scene.instance_ids, visibility=scene.visibility,
                               model_vertices=np.asarray(gear.mesh.vertices), seed=3)
    return gear, scene, oracle, context


def _estimator(gear, oracle, dedup):
    return MultiViewPoseEstimator(
        detector=GtDetector(GtDetectorConfig(source="projection")), keypoints=oracle,
        matcher=SplittingMatcher(), model_points=oracle.model_points,
        solver=make_solver("dkpmv"), class_id=gear.obj_id - 1,
        config=PipelineConfig(dedup=dedup), symmetries=gear.symmetry_transforms())


@pytest.mark.parametrize("dedup", ["none", "suppress", "merge"])
def test_fragments_of_one_object_give_one_estimate(setup, dedup):
    gear, scene, oracle, context = setup
    est = _estimator(gear, oracle, dedup)
    obs = est.observe(scene.images(), scene.K, scene.T_cam_world, context)
    assert len(obs.matches.tracks) == 8  # 4 objects, each split into two 4-view tracks
    res = est.solve(obs)
    G = len(scene.T_world_obj)
    if dedup == "none":
        assert len(res.objects) == 2 * G and res.n_duplicates == 0
        return
    assert len(res.objects) == G and res.n_duplicates == G
    # One estimate near each ground-truth object.
    d = np.linalg.norm(res.poses[:, None, :3, 3] - scene.T_world_obj[None, :, :3, 3], axis=-1)
    assert sorted(d.argmin(axis=1).tolist()) == list(range(G))
    assert d.min(axis=1).max() < 1.0
    views = sorted(len(o.support) for o in res.objects)
    assert views == ([8] * G if dedup == "merge" else [4] * G)


def test_same_object_up_to_symmetry_and_not_for_neighbours(setup):
    gear, _, oracle, _ = setup
    est = _estimator(gear, oracle, "merge")
    T = make_transform(rotation_from_axis_angle(np.array([0.3, -0.2, 0.9])), [5.0, 2.0, 400.0])
    S = gear.symmetry_transforms()[5]
    near = T.copy()
    near[:3, 3] += [1.0, 0.0, 0.0]
    neighbour = T.copy()
    neighbour[:3, 3] += [0.2 * est.diameter, 0.0, 0.0]
    same = est.same_object(np.stack([T, T @ S, near, neighbour]))
    assert same[0, 1] and same[0, 2] and not same[0, 3]
    np.testing.assert_array_equal(same, same.T)


def test_dedup_config_is_checked():
    with pytest.raises(ValueError, match="dedup"):
        PipelineConfig(dedup="average")
    with pytest.raises(ValueError, match="dedup_fraction"):
        PipelineConfig(dedup_fraction=0.0)
