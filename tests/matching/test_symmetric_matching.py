"""Matching SAT-labelled keypoints of symmetric objects (issue: each view labels its own
symmetry element, so keypoint n is a different physical point in different views)."""

from __future__ import annotations

import numpy as np
import pytest
from integration_helpers import make_scene, sat_views

from dkpmv.eval.matching_metrics import matching_precision_recall
from dkpmv.matching import (
    MatchingConfig,
    keypoint_relabelings,
    match_instances,
)
from dkpmv.objects import get_object


@pytest.fixture(scope="module")
def gear():
    return get_object("gear")


def test_relabelings_are_exact_permutations_on_orbit_keypoints(gear):
    G = gear.symmetry_transforms()
    P = gear.keypoints(128)
    perm = keypoint_relabelings(P, G)
    assert perm.shape == (len(G), 128)
    np.testing.assert_array_equal(perm[0], np.arange(128))
    valid = perm >= 0
    # Orbit sampling: all but the 128 mod 28 = 16 plain picks have exact partners.
    assert valid.all(axis=0).sum() >= 128 - 128 % len(G)
    for m in range(len(G)):
        p = perm[m][valid[m]]
        assert len(np.unique(p)) == len(p)  # a permutation where defined
        moved = P[valid[m]] @ G[m, :3, :3].T + G[m, :3, 3]
        np.testing.assert_allclose(P[p], moved, atol=1e-3)
    assert keypoint_relabelings(P, None) is None
    assert keypoint_relabelings(P, np.eye(4)[None]) is None


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sat_labelled_views_form_one_track_per_object(gear, seed):
    """Regression: a pile of Gears seen in 4 views with per-view SAT labels must give one
    track per object spanning every view; with one labelling assumed it does not."""
    rng = np.random.default_rng(seed)
    scene = make_scene(6, 4, rng, spacing=45.0)
    P = gear.keypoints(128)
    kps, vis, ids, differ = sat_views(gear, scene, P, 0.5, rng)
    assert differ >= 3  # most instances: the views chose different elements
    perm = keypoint_relabelings(P, gear.symmetry_transforms())
    res = match_instances(kps, vis, scene.K, scene.T_cam_world, MatchingConfig(), perm)
    m = matching_precision_recall(res, ids)
    assert m.precision == 1.0 and m.recall == 1.0
    assert len(res.tracks) == 6 and all(len(t) == 4 for t in res.tracks)
    # The recorded relabelling maps each member onto the first seed view's labelling:
    # the tracks' triangulated points are the model keypoints at one symmetric pose.
    for t in res.tracks:
        assert np.isfinite(t.points_3d).mean() > 0.8


def test_relabelled_distances_are_at_the_noise_level(gear):
    """With per-view SAT labels the true pairs' distances sit far above the keypoint noise
    unless the second view is relabelled (on rendered piles that costs most matches)."""
    rng = np.random.default_rng(0)
    scene = make_scene(6, 4, rng, spacing=45.0)
    P = gear.keypoints(128)
    kps, vis, ids, _ = sat_views(gear, scene, P, 0.3, rng)
    perm = keypoint_relabelings(P, gear.symmetry_transforms())
    cfg = MatchingConfig(adaptive_thresholds=False, sampson_threshold_px=20.0,
                         reprojection_threshold_px=40.0)
    plain = match_instances(kps, vis, scene.K, scene.T_cam_world, cfg)
    relabelled = match_instances(kps, vis, scene.K, scene.T_cam_world, cfg, perm)
    cost = lambda r: np.median([c for t in r.tracks for c in t.costs_px.values()])  # noqa: E731
    assert cost(relabelled) < 0.6 < 1.2 < cost(plain)


def test_asymmetric_objects_unchanged():
    """Without a group (or M = 1) the matcher is the plain one."""
    zz = get_object("zigzag")
    rng = np.random.default_rng(4)
    scene = make_scene(5, 4, rng)
    P = zz.keypoints(64)
    kps, vis, ids, _ = sat_views(zz, scene, P, 0.5, rng, sat=False)
    a = match_instances(kps, vis, scene.K, scene.T_cam_world)
    b = match_instances(kps, vis, scene.K, scene.T_cam_world,
                        relabelings=np.arange(64)[None])
    assert [t.members for t in a.tracks] == [t.members for t in b.tracks]
    assert matching_precision_recall(a, ids).recall == 1.0


def test_adaptive_thresholds_widen_with_noise(gear):
    """Noisier keypoints widen the gates (recall kept) instead of losing matches."""
    rng = np.random.default_rng(5)
    scene = make_scene(6, 4, rng, spacing=60.0)
    P = gear.keypoints(128)
    perm = keypoint_relabelings(P, gear.symmetry_transforms())
    kps, vis, ids, _ = sat_views(gear, scene, P, 4.0, rng)
    fixed = match_instances(kps, vis, scene.K, scene.T_cam_world,
                            MatchingConfig(adaptive_thresholds=False), perm)
    adaptive = match_instances(kps, vis, scene.K, scene.T_cam_world, MatchingConfig(), perm)
    assert adaptive.thresholds_px[0] > MatchingConfig().sampson_threshold_px
    assert adaptive.noise_px > 1.0
    r_fixed = matching_precision_recall(fixed, ids).recall
    r_adapt = matching_precision_recall(adaptive, ids)
    assert r_adapt.recall >= r_fixed and r_adapt.recall >= 0.9 and r_adapt.precision >= 0.95
    clean = match_instances(*sat_views(gear, scene, P, 0.3, rng)[:2], scene.K,
                            scene.T_cam_world, MatchingConfig(), perm)
    assert clean.thresholds_px[0] == MatchingConfig().sampson_threshold_px


def test_relabelings_shape_is_checked(gear):
    with pytest.raises(ValueError, match="relabelings"):
        match_instances([np.zeros((1, 8, 2))] * 2, [np.ones((1, 8), bool)] * 2,
                        np.repeat(np.eye(3)[None], 2, 0), np.repeat(np.eye(4)[None], 2, 0),
                        relabelings=np.zeros((2, 5), int))
