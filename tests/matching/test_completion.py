"""Track completion (dkpmv.matching.completion): a rough pose from the triangulated points,
boxes proposed in the views a track (or a single-view seed) misses, the join-rule
verification and the seed rule for a single view's pair."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.geometry.camera import make_intrinsics, project_world_points
from dkpmv.geometry.epipolar import fundamental_from_cameras
from dkpmv.geometry.transforms import (
    make_transform,
    random_rotation,
    rotation_angle_deg,
    transform_points,
)
from dkpmv.matching.completion import (
    propose_boxes,
    propose_completions,
    rough_track_pose,
    seed_pair_costs,
    verify_completions,
)
from dkpmv.matching.config import Track

K = make_intrinsics(1083.1, 1083.1, 640.0, 512.0)
SIZE = (1280, 1024)


def look_at(eye):
    """T_cam_world of an OpenCV camera at ``eye`` looking at the world origin."""
    z = -eye / np.linalg.norm(eye)
    x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])  # rows: camera axes in world
    return make_transform(R, -R @ eye)


def rig(V=3, distance=450.0):
    az = 2 * np.pi * np.arange(V) / V
    eyes = np.stack([120 * np.cos(az), 120 * np.sin(az), np.full(V, distance)], axis=1)
    return np.stack([K] * V), np.stack([look_at(e) for e in eyes])


def model(rng, N=40):
    return rng.uniform(-20, 20, (N, 3)) * [1.0, 0.7, 0.4]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), outliers=st.sampled_from([0.0, 0.2]))
def test_rough_pose_recovers_the_transform_despite_outliers(seed, outliers):
    rng = np.random.default_rng(seed)
    P = model(rng)
    T = make_transform(random_rotation(rng), rng.uniform(-50, 50, 3))
    X = transform_points(T, P)
    bad = rng.random(len(P)) < outliers
    X[bad] += rng.normal(scale=30.0, size=(bad.sum(), 3))
    X[rng.random(len(P)) < 0.2] = np.nan  # seen in fewer than two views
    T_est = rough_track_pose(X, P)
    assert rotation_angle_deg(T_est[:3, :3], T[:3, :3]) < 1.0
    assert np.linalg.norm(T_est[:3, 3] - T[:3, 3]) < 1.0


def test_rough_pose_needs_points_and_matching_shapes():
    P = model(np.random.default_rng(0))
    X = np.full_like(P, np.nan)
    X[:3] = P[:3]
    assert rough_track_pose(X, P) is None
    with pytest.raises(ValueError, match="points_3d, model_points"):
        rough_track_pose(P[:5], P)


def test_rough_pose_is_invariant_to_a_change_of_world_frame():
    rng = np.random.default_rng(1)
    P = model(rng)
    T = make_transform(random_rotation(rng), rng.uniform(-50, 50, 3))
    W = make_transform(random_rotation(rng), rng.uniform(-500, 500, 3))  # new world <- old
    X = transform_points(T, P)
    np.testing.assert_allclose(rough_track_pose(transform_points(W, X), P),
                               W @ rough_track_pose(X, P), atol=1e-8)


def _track(P, T_world_obj, members=(0, 1)):
    return Track(members={v: 0 for v in members}, seed_views=tuple(members[:2]),
                 points_3d=transform_points(T_world_obj, P))


def test_proposes_the_projection_in_the_views_a_track_misses():
    rng = np.random.default_rng(2)
    P = model(rng)
    Ks, T_cw = rig(3)
    T_wo = make_transform(random_rotation(rng), [5.0, -3.0, 10.0])
    sizes = np.array([SIZE] * 3)
    props = propose_completions([_track(P, T_wo)], P, Ks, T_cw, sizes)
    assert [(p.track, p.view) for p in props] == [(0, 2)]
    uv, _ = project_world_points(transform_points(T_wo, P), Ks[2:], T_cw[2:])
    np.testing.assert_allclose(props[0].box_xyxy, np.r_[uv[0].min(0), uv[0].max(0)],
                               atol=1e-6)
    # a one-view track fixes no 3D position
    assert propose_completions([_track(P, T_wo, members=(0,))], P, Ks, T_cw, sizes) == []


def test_no_proposal_outside_the_image_or_behind_the_camera():
    rng = np.random.default_rng(3)
    P = model(rng)
    Ks, T_cw = rig(3)
    sizes = np.array([SIZE] * 3)
    far = make_transform(np.eye(3), [900.0, 0.0, 0.0])      # projects off every image
    behind = make_transform(np.eye(3), [0.0, 0.0, 800.0])   # above the cameras
    assert propose_completions([_track(P, far), _track(P, behind)], P, Ks, T_cw, sizes) == []
    with pytest.raises(ValueError, match="image_sizes, K"):
        propose_completions([_track(P, far)], P, Ks, T_cw, sizes[:2])


def test_verification_accepts_the_object_and_rejects_another():
    rng = np.random.default_rng(4)
    P = model(rng)
    Ks, T_cw = rig(3)
    T_wo = make_transform(random_rotation(rng), [0.0, 0.0, 5.0])
    other = make_transform(random_rotation(rng), [45.0, 10.0, 5.0])  # the neighbour
    X = transform_points(T_wo, P)
    uv = [project_world_points(transform_points(T, P), Ks[2:], T_cw[2:])[0][0]
          for T in (T_wo, other)]
    kp = np.stack(uv) + rng.normal(scale=0.5, size=(2, len(P), 2))
    cost, row = verify_completions(np.stack([X, X]), kp, np.ones((2, len(P)), bool), Ks[2],
                                   T_cw[2], None)
    assert cost[0] < 2.0 and cost[1] > 30.0
    np.testing.assert_array_equal(row, [0, 0])


def test_verification_picks_the_symmetry_relabelling():
    """A candidate labelled under another element matches through its relabelling row."""
    rng = np.random.default_rng(5)
    P = model(rng, N=12)
    Ks, T_cw = rig(3)
    T_wo = make_transform(random_rotation(rng), [0.0, 0.0, 5.0])
    perm = rng.permutation(len(P))
    relabelings = np.stack([np.arange(len(P)), np.argsort(perm)])
    relabelings[1, 0] = -1  # a keypoint without an exact partner
    uv = project_world_points(transform_points(T_wo, P), Ks[2:], T_cw[2:])[0][0]
    kp = uv[perm][None]  # the candidate's keypoint n is the track's keypoint perm[n]
    cost, row = verify_completions(transform_points(T_wo, P)[None], kp,
                                   np.ones((1, len(P)), bool), Ks[2], T_cw[2], relabelings)
    assert row[0] == 1 and cost[0] < 1e-6
    with pytest.raises(ValueError, match="points_3d, keypoints, visible"):
        verify_completions(transform_points(T_wo, P)[None], kp[:, :5],
                           np.ones((1, len(P)), bool), Ks[2], T_cw[2], None)


def test_propose_boxes_skips_the_seed_views_and_unknown_poses():
    rng = np.random.default_rng(6)
    P = model(rng)
    Ks, T_cw = rig(3)
    sizes = np.array([SIZE] * 3)
    T = np.stack([make_transform(random_rotation(rng), [5.0, -3.0, 10.0]),
                  np.full((4, 4), np.nan)])                       # second pose unknown
    props = propose_boxes(T, [{1}, set()], P, Ks, T_cw, sizes)
    assert [(p.track, p.view) for p in props] == [(0, 0), (0, 2)]
    uv, _ = project_world_points(transform_points(T[0], P), Ks, T_cw)
    for p in props:
        np.testing.assert_allclose(p.box_xyxy, np.r_[uv[p.view].min(0), uv[p.view].max(0)],
                                   atol=1e-6)
    with pytest.raises(ValueError, match="skip"):
        propose_boxes(T, [{1}], P, Ks, T_cw, sizes)


def _pair(rng, P, T_wo, Ks, T_cw, noise=0.0):
    """The part's keypoints in views 0 (seed) and 1 (candidate), px, and F_10."""
    uv, _ = project_world_points(transform_points(T_wo, P), Ks[:2], T_cw[:2])
    uv = uv + rng.normal(scale=noise, size=uv.shape)
    return uv[0], uv[1], fundamental_from_cameras(Ks[0], T_cw[0], Ks[1], T_cw[1])


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_seed_cost_accepts_the_object_and_rejects_a_neighbour(seed):
    """The same part's keypoints in two views lie on each other's epipolar lines (cost
    ~ the noise); a neighbour's in the second view do not."""
    rng = np.random.default_rng(seed)
    P = model(rng)
    Ks, T_cw = rig(3)
    T_wo = make_transform(random_rotation(rng), rng.uniform(-10, 10, 3))
    other = make_transform(random_rotation(rng), T_wo[:3, 3] + [45.0, 10.0, 0.0])
    kp_s, kp_c, F = _pair(rng, P, T_wo, Ks, T_cw, noise=0.5)
    _, kp_o, _ = _pair(rng, P, other, Ks, T_cw, noise=0.5)
    vis = np.ones((2, len(P)), bool)
    cost, row = seed_pair_costs(np.stack([kp_s, kp_s]), vis, np.stack([kp_c, kp_o]), vis, F,
                                None)
    assert cost[0] < 1.5 and cost[1] > 5.0
    np.testing.assert_array_equal(row, [0, 0])


def test_seed_cost_is_invariant_to_a_change_of_world_frame():
    rng = np.random.default_rng(7)
    P = model(rng)
    Ks, T_cw = rig(3)
    T_wo = make_transform(random_rotation(rng), [3.0, 1.0, 2.0])
    kp_s, kp_c, F = _pair(rng, P, T_wo, Ks, T_cw, noise=1.0)
    _, kp_o, _ = _pair(rng, P, make_transform(random_rotation(rng), [40.0, 0, 0]), Ks, T_cw)
    W = make_transform(random_rotation(rng), rng.uniform(-500, 500, 3))  # new world <- old
    T_cw2 = T_cw @ np.linalg.inv(W)
    F2 = fundamental_from_cameras(Ks[0], T_cw2[0], Ks[1], T_cw2[1])
    vis = np.ones((2, len(P)), bool)
    args = (np.stack([kp_s, kp_s]), vis, np.stack([kp_c, kp_o]), vis)
    np.testing.assert_allclose(seed_pair_costs(*args, F2, None)[0],
                               seed_pair_costs(*args, F, None)[0], rtol=1e-6)


def test_seed_cost_picks_the_relabelling_and_obeys_the_allowed_mask():
    rng = np.random.default_rng(8)
    P = model(rng, N=12)
    Ks, T_cw = rig(3)
    T_wo = make_transform(random_rotation(rng), [0.0, 0.0, 5.0])
    kp_s, kp_c, F = _pair(rng, P, T_wo, Ks, T_cw)
    perm = rng.permutation(len(P))
    relabelings = np.stack([np.arange(len(P)), np.argsort(perm)])
    relabelings[1, 0] = -1
    vis = np.ones((1, len(P)), bool)
    cand = kp_c[perm][None]  # the candidate's keypoint n is the seed's keypoint perm[n]
    # per-pair fundamental matrices, (F, 3, 3), as the pipeline passes them
    cost, row = seed_pair_costs(kp_s[None], vis, cand, vis, F[None], relabelings)
    assert row[0] == 1 and cost[0] < 1e-6
    cost, row = seed_pair_costs(kp_s[None], vis, cand, vis, F, relabelings,
                                allowed=np.array([[True, False]]))
    assert row[0] == 0 and cost[0] > 1.0  # the orientation cue ruled the element out
    cost, _ = seed_pair_costs(kp_s[None], vis, cand, vis, F, relabelings,
                              allowed=np.zeros((1, 2), bool))
    assert np.isinf(cost[0])
    with pytest.raises(ValueError, match="allowed"):
        seed_pair_costs(kp_s[None], vis, cand, vis, F, relabelings, allowed=np.ones((1, 3)))
    with pytest.raises(ValueError, match="F_cand_seed"):
        seed_pair_costs(kp_s[None], vis, cand, vis, np.stack([F, F]), relabelings)
    with pytest.raises(ValueError, match="kp_seed, vis_seed"):
        seed_pair_costs(kp_s[None, :5], vis, cand, vis, F, relabelings)
