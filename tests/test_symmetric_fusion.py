"""dkpmv.symmetric_fusion: per-view SAT symmetry labels in the multi-view refinement."""

from __future__ import annotations

import numpy as np
import pytest
from integration_helpers import OracleKeypoints, SatOracle, make_scene

from dkpmv.detection.base import DetectionContext
from dkpmv.detection.gt import GtDetector, GtDetectorConfig
from dkpmv.eval.protocol import DEFAULT_CRITERIA, EvalObject, criterion_errors
from dkpmv.geometry.transforms import rotation_angle_deg
from dkpmv.matching.multiview import MultiViewMatcher
from dkpmv.objects import get_object
from dkpmv.pipeline import MultiViewPoseEstimator
from dkpmv.pose import MultiViewKeypoints, make_solver
from dkpmv.symmetric_fusion import (
    SymmetricFusionConfig,
    SymmetricFusionSolver,
    expand_per_view,
    fusion_enabled,
    fusion_group,
    view_symmetries,
)


@pytest.fixture(scope="module")
def gear():
    return get_object("gear")


def _run(obj, oracle_cls, solver, seeds, views=4):
    crit = {c.name: c for c in DEFAULT_CRITERIA}
    eval_obj = EvalObject.from_object_model(obj)
    ok = {k: 0 for k in crit}
    n = 0
    for seed in seeds:
        scene = make_scene(5, views, np.random.default_rng(seed))
        oracle = oracle_cls(obj, obj.keypoints(64), obj.mesh.vertices, {1: scene},
                            noise_px=0.5, seed=seed)
        est = MultiViewPoseEstimator(GtDetector(GtDetectorConfig(source="projection")), oracle,
                                     MultiViewMatcher(), oracle.model_points, solver,
                                     class_id=obj.obj_id - 1)
        ctx = DetectionContext(class_id=obj.obj_id - 1, T_world_obj=scene.T_world_obj,
                               instance_ids=scene.instance_ids, visibility=scene.visibility,
                               model_vertices=np.asarray(obj.mesh.vertices))
        res = est.estimate(scene.images(), scene.K, scene.T_cam_world, ctx)
        n += len(scene.T_world_obj)
        for k, c in crit.items():
            if len(res.objects):
                err = criterion_errors(res.poses[:, None], scene.T_world_obj[None], eval_obj, c)
                ok[k] += int((err.min(axis=0) < 1).sum())
    return {k: v / n for k, v in ok.items()}


def _raw(obj, *args, **kwargs):
    return OracleKeypoints(*args, **kwargs)


def test_view_labels_do_not_depend_on_the_equivalent_pose(gear):
    """The canonical representative of an orbit is unique: from T or from T @ S, every view
    ends at the same labelled pose T @ S_v."""
    G, cont = fusion_group(gear)
    scene = make_scene(3, 4, np.random.default_rng(0))
    for T in scene.T_world_obj:
        S_a = view_symmetries(T, scene.T_cam_world, G, cont)
        for S in G[[1, 5, len(G) - 1]]:
            S_b = view_symmetries(T @ S, scene.T_cam_world, G, cont)
            np.testing.assert_allclose(T @ S_a, (T @ S) @ S_b, atol=1e-9)
        assert S_a.shape == (4, 4, 4)


def test_expand_per_view_blocks():
    rng = np.random.default_rng(1)
    V, N = 3, 5
    kp = rng.uniform(0, 100, (V, N, 2))
    vis = rng.random((V, N)) > 0.3
    K = np.repeat(np.array([[100.0, 0, 50], [0, 100, 50], [0, 0, 1]])[None], V, 0)
    T = np.repeat(np.eye(4)[None], V, 0)
    obs = MultiViewKeypoints(kp, vis, K, T, weights=rng.random((V, N)))
    S = np.repeat(np.eye(4)[None], V, 0)
    S[1, :3, 3] = [1.0, 2.0, 3.0]
    P = rng.normal(size=(N, 3))
    obs_x, P_x = expand_per_view(obs, P, S)
    assert obs_x.keypoints.shape == (V, V * N, 2) and P_x.shape == (V * N, 3)
    np.testing.assert_allclose(P_x[N:2 * N], P + [1.0, 2.0, 3.0])
    for v in range(V):
        block = slice(v * N, (v + 1) * N)
        np.testing.assert_array_equal(obs_x.visible[v, block], vis[v])
        np.testing.assert_allclose(obs_x.keypoints[v, block], kp[v])
        np.testing.assert_allclose(obs_x.weights[v, block], obs.weights[v])
        assert not obs_x.visible[v, :v * N].any() and not obs_x.visible[v, (v + 1) * N:].any()


def test_fusion_recovers_sat_keypoints(gear):
    """With perfect SAT keypoints the plain solvers lose poses (views disagree on S*); the
    fusion recovers them: all of them from per-view PnP, most from the DKPMV solver."""
    G, cont = fusion_group(gear)
    seeds = (0, 1)
    plain = _run(gear, SatOracle, make_solver("pnp_fusion"), seeds)
    fused = _run(gear, SatOracle, SymmetricFusionSolver(make_solver("pnp_fusion"), G, cont),
                 seeds)
    assert fused["rt_5_10"] == 1.0 and fused["rt_2_3"] == 1.0
    assert fused["rt_2_3"] > plain["rt_2_3"]
    plain = _run(gear, SatOracle, make_solver("dkpmv"), seeds)
    fused = _run(gear, SatOracle, SymmetricFusionSolver(make_solver("dkpmv"), G, cont), seeds)
    assert fused["rt_2_3"] >= plain["rt_2_3"] + 0.2 and fused["rt_5_10"] >= plain["rt_5_10"]


def test_fusion_keeps_raw_labels_correct(gear):
    """Keypoints labelled with the raw pose (sat=false networks) are left as good as they are:
    the fused pose is only taken when it explains more observations."""
    G, cont = fusion_group(gear)
    res = _run(gear, _raw, SymmetricFusionSolver(make_solver("dkpmv"), G, cont), (0,))
    assert res == {"add": 1.0, "rt_5_10": 1.0, "rt_2_3": 1.0}


def test_fused_estimate_fields(gear):
    G, cont = fusion_group(gear)
    scene = make_scene(1, 4, np.random.default_rng(3))
    oracle = SatOracle(gear, gear.keypoints(32), gear.mesh.vertices, {1: scene}, noise_px=0.0)
    solver = SymmetricFusionSolver(make_solver("pnp_fusion"), G, cont,
                                   SymmetricFusionConfig(rounds=1))
    ctx = DetectionContext(T_world_obj=scene.T_world_obj, instance_ids=scene.instance_ids,
                           model_vertices=np.asarray(gear.mesh.vertices))
    est = MultiViewPoseEstimator(GtDetector(GtDetectorConfig(source="projection")), oracle,
                                 MultiViewMatcher(), oracle.model_points, solver)
    res = est.estimate(scene.images(), scene.K, scene.T_cam_world, ctx)
    (o,) = res.objects
    assert "symmetric_fusion" in o.estimate.timings_ms
    assert o.estimate.inliers.shape == (4, 32) and o.estimate.inliers.all()
    assert o.estimate.reprojection_rmse_px < 1e-3
    T_canon = oracle.canonical(scene.T_cam_world[0] @ scene.T_world_obj[0])
    S = view_symmetries(o.T_world_obj, scene.T_cam_world, G, cont)
    np.testing.assert_allclose(scene.T_cam_world[0] @ o.T_world_obj @ S[0], T_canon, atol=1e-5)
    assert rotation_angle_deg((o.T_world_obj @ S[0])[:3, :3],
                              (np.linalg.inv(scene.T_cam_world[0]) @ T_canon)[:3, :3]) < 1e-3


def test_modes_and_arguments():
    assert fusion_enabled("auto", True, True) and not fusion_enabled("auto", True, False)
    assert fusion_enabled("true", True, False) and not fusion_enabled("true", False, True)
    assert not fusion_enabled("false", True, True) and fusion_enabled(True, True, False)
    with pytest.raises(ValueError, match="symmetric_fusion"):
        fusion_enabled("maybe", True, True)
    with pytest.raises(ValueError, match="symmetries"):
        SymmetricFusionSolver(make_solver("dkpmv"), np.eye(4))
    with pytest.raises(ValueError, match="rounds"):
        SymmetricFusionConfig(rounds=0)
