"""Multi-view instance matching on simulated multi-instance bin scenes."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpmv.eval.matching_metrics import matching_precision_recall
from dkpmv.geometry.camera import make_intrinsics, project_world_points
from dkpmv.geometry.transforms import (
    make_transform,
    random_rotation,
    rotation_from_axis_angle,
    transform_points,
)
from dkpmv.matching import MatchingConfig, MatchResult, match_instances
from dkpmv.matching.costs import mutual_nearest_pairs, reduce_errors
from dkpmv.matching.tracks import triangulate_tracks

K_ENSENSO = make_intrinsics(1083.097046, 1083.097046, 379.326874, 509.437195)
W, H = 1280, 1024


def look_at(eye, target=None):
    """T_cam_world of an OpenCV camera at ``eye`` looking at ``target`` (world z up)."""
    z = (np.zeros(3) if target is None else target) - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in world
    return make_transform(R, -R @ eye)


def simulate_scene(
    rng,
    n_views=6,
    n_instances=8,
    n_keypoints=64,
    noise_px=1.0,
    dropout=0.3,
    miss_rate=0.15,
    n_false=(0, 3),
    shuffle=True,
):
    """A bin of ``n_instances`` parts under ``n_views`` cameras; per-view detections with
    keypoints, visibility, misses and false detections. Returns (kps, vis, K, T, gt_ids)."""
    model = rng.normal(size=(n_keypoints, 3)) * np.array([20.0, 10.0, 6.0])
    az = np.sort(rng.uniform(0, 2 * np.pi, n_views))
    rad = rng.uniform(80, 250, n_views)
    height = rng.uniform(380, 580, n_views)
    eyes = np.stack([rad * np.cos(az), rad * np.sin(az), height], 1)
    T = np.stack([look_at(e, rng.uniform(-20, 20, 3) * [1, 1, 0]) for e in eyes])
    K = np.repeat(K_ENSENSO[None], n_views, 0)
    pos = np.stack(
        [
            rng.uniform(-110, 110, n_instances),
            rng.uniform(-110, 110, n_instances),
            rng.uniform(0, 60, n_instances),
        ],
        1,
    )
    T_wo = make_transform(random_rotation(rng, n_instances), pos)
    kps, vis, gts = [], [], []
    for v in range(n_views):
        dets_kp, dets_vis, dets_gt = [], [], []
        for g in range(n_instances):
            if rng.random() < miss_rate:
                continue
            # Per-view structured error: the view's keypoints agree with a slightly wrong pose.
            dT = make_transform(
                rotation_from_axis_angle(rng.normal(size=3) * np.radians(0.5)),
                rng.normal(size=3) * 0.5,
            )
            x = transform_points(T_wo[g] @ dT, model)
            uv, z = project_world_points(x, K[v : v + 1], T[v : v + 1])
            uv = uv[0] + rng.normal(size=uv[0].shape) * noise_px
            inside = (uv[:, 0] > -0.5) & (uv[:, 0] < W - 0.5) & (uv[:, 1] > -0.5)
            inside &= (uv[:, 1] < H - 0.5) & (z[0] > 0)
            seen = inside & (rng.random(n_keypoints) > dropout)
            dets_kp.append(uv)
            dets_vis.append(seen)
            dets_gt.append(g)
        for _ in range(rng.integers(n_false[0], n_false[1] + 1)):
            c = rng.uniform([100, 100], [W - 100, H - 100])
            dets_kp.append(c + rng.uniform(-60, 60, size=(n_keypoints, 2)))
            dets_vis.append(rng.random(n_keypoints) > dropout)
            dets_gt.append(-1)
        order = rng.permutation(len(dets_gt)) if shuffle else np.arange(len(dets_gt))
        kps.append(np.asarray(dets_kp).reshape(-1, n_keypoints, 2)[order])
        vis.append(np.asarray(dets_vis).reshape(-1, n_keypoints)[order])
        gts.append(np.asarray(dets_gt, dtype=np.int64)[order])
    return kps, vis, K, T, gts


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("n_views", [4, 8])
def test_tracks_correct_under_noise_clutter_and_misses(seed, n_views):
    rng = np.random.default_rng(100 * seed + n_views)
    kps, vis, K, T, gts = simulate_scene(rng, n_views=n_views)
    res = match_instances(kps, vis, K, T, MatchingConfig())
    s = matching_precision_recall(res, gts)
    assert s.precision == 1.0
    assert s.recall >= 0.97
    assert s.false_unmatched == 1.0
    # Every false detection is unmatched, every track holds one object at most once per view.
    for v, g in enumerate(gts):
        assert np.all(res.assignment[v][g < 0] == -1)
    for t in res.tracks:
        assert len(t) >= 2 and t.points_3d.shape == (kps[0].shape[1], 3)


def test_objects_seen_in_only_some_views_form_tracks():
    rng = np.random.default_rng(7)
    kps, vis, K, T, gts = simulate_scene(rng, n_views=6, miss_rate=0.0, n_false=(0, 0))
    # Object 0 only in views 4 and 5 (not in the closest pair, whichever it is), object 1
    # only in views 0 and 3.
    keep = {0: {4, 5}, 1: {0, 3}}
    for v in range(6):
        m = np.array([not (g in keep and v not in keep[g]) for g in gts[v]])
        kps[v], vis[v], gts[v] = kps[v][m], vis[v][m], gts[v][m]
    res = match_instances(kps, vis, K, T)
    s = matching_precision_recall(res, gts)
    assert s.precision == 1.0 and s.recall == 1.0
    objs = {frozenset(t.members): t for t in res.tracks}
    views_of = [{v for v in range(6) if g in gts[v]} for g in (0, 1)]
    member_views = [set(t.members) for t in objs.values()]
    assert views_of[0] in member_views and views_of[1] in member_views


def test_single_view_object_and_empty_views_stay_unmatched():
    rng = np.random.default_rng(3)
    kps, vis, K, T, gts = simulate_scene(rng, n_views=4, miss_rate=0.0, n_false=(0, 0))
    for v in range(1, 4):  # object 2 only in view 0
        m = gts[v] != 2
        kps[v], vis[v], gts[v] = kps[v][m], vis[v][m], gts[v][m]
    kps[3], vis[3], gts[3] = kps[3][:0], vis[3][:0], gts[3][:0]
    res = match_instances(kps, vis, K, T)
    i = int(np.flatnonzero(gts[0] == 2)[0])
    assert res.assignment[0][i] == -1 and (0, i) in res.unmatched
    assert res.assignment[3].shape == (0,)
    assert matching_precision_recall(res, gts).precision == 1.0
    empty = match_instances([k[:0] for k in kps], [v[:0] for v in vis], K, T)
    assert empty.tracks == [] and all(a.size == 0 for a in empty.assignment)


def test_greedy_assignment_and_median_statistic_also_work():
    rng = np.random.default_rng(11)
    kps, vis, K, T, gts = simulate_scene(rng, n_views=5)
    for cfg in (
        MatchingConfig(assignment="greedy"),
        MatchingConfig(statistic="median"),
    ):
        s = matching_precision_recall(match_instances(kps, vis, K, T, cfg), gts)
        assert s.precision == 1.0 and s.recall >= 0.95, cfg


def _memberships(res: MatchResult, perms):
    """Tracks as frozensets of (view, original instance index)."""
    return {frozenset((v, int(perms[v][i])) for v, i in t.members.items()) for t in res.tracks}


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_property_invariant_to_instance_order(seed):
    rng = np.random.default_rng(seed)
    kps, vis, K, T, _ = simulate_scene(rng, n_views=4, n_instances=5, n_keypoints=32)
    base = match_instances(kps, vis, K, T)
    perms = [rng.permutation(k.shape[0]) for k in kps]
    res = match_instances(
        [k[p] for k, p in zip(kps, perms)], [v[p] for v, p in zip(vis, perms)], K, T
    )
    ident = [np.arange(k.shape[0]) for k in kps]
    assert _memberships(res, perms) == _memberships(base, ident)


def test_triangulation_exact_without_noise():
    rng = np.random.default_rng(0)
    T = np.stack([look_at(np.array([x, 0.0, 500.0])) for x in (-100.0, 0.0, 120.0)])
    K = np.repeat(K_ENSENSO[None], 3, 0)
    X = rng.normal(size=(2, 10, 3)) * 30
    uv = np.stack([project_world_points(X[t], K, T)[0] for t in range(2)])  # (T, W, N, 2)
    vis = np.ones(uv.shape[:-1], bool)
    vis[0, 2] = False
    vis[1, :, 0] = False
    vis[1, 1:, 1] = False  # point 1 of track 1 seen once: NaN
    Xh = triangulate_tracks(uv, vis, K, T)
    np.testing.assert_allclose(Xh[0], X[0], atol=1e-6)
    assert np.isnan(Xh[1, :2]).all()
    np.testing.assert_allclose(Xh[1, 2:], X[1, 2:], atol=1e-6)


def test_mutual_nearest_hand_cases():
    D = np.array([[1.0, 5.0, 9.0], [0.5, 0.7, 9.0], [9.0, 9.0, 20.0]])
    np.testing.assert_array_equal(mutual_nearest_pairs(D, 10.0), [[1, 0]])
    np.testing.assert_array_equal(mutual_nearest_pairs(np.zeros((0, 3)), 1.0).shape, (0, 2))


def test_bad_inputs_raise():
    K = np.repeat(K_ENSENSO[None], 2, 0)
    T = np.repeat(np.eye(4)[None], 2, 0)
    with pytest.raises(ValueError, match="keypoints\\[1\\]"):
        match_instances([np.zeros((1, 4, 2)), np.zeros((1, 4))], [np.ones((1, 4), bool)] * 2, K, T)
    with pytest.raises(ValueError, match="visible\\[0\\]"):
        match_instances([np.zeros((1, 4, 2))] * 2, [np.ones((2, 4), bool)] * 2, K, T)
    with pytest.raises(ValueError, match="T_cam_world"):
        match_instances([np.zeros((1, 4, 2))] * 2, [np.ones((1, 4), bool)] * 2, K, T[:1])
    with pytest.raises(ValueError, match="statistic"):
        MatchingConfig(statistic="max")
    with pytest.raises(ValueError, match="assignment"):
        MatchingConfig(assignment="greedyy")


@pytest.mark.parametrize("candidate_triangulation", [True, False])
def test_low_noise_scene_is_perfect_in_both_scoring_modes(candidate_triangulation):
    rng = np.random.default_rng(21)
    kps, vis, K, T, gts = simulate_scene(rng, n_views=6, noise_px=0.2, miss_rate=0.0)
    cfg = MatchingConfig(candidate_triangulation=candidate_triangulation, max_keypoints=None)
    res = match_instances(kps, vis, K, T, cfg)
    s = matching_precision_recall(res, gts)
    assert s.precision == 1.0 and s.recall == 1.0 and s.n_tracks == 8
    assert all(len(t) == 6 for t in res.tracks)


def test_hydra_config_instantiates_matcher_and_rejects_typos():
    from config_helpers import compose_config
    from hydra.utils import instantiate

    from dkpmv.matching import MultiViewMatcher
    from dkpmv.schemas import register_component_schemas

    # configs/matching/default.yaml extends multiview_schema
    cfg = compose_config(None, ["+matching=default"], register=register_component_schemas).matching
    with pytest.raises(Exception, match="sampson_treshold_px"):
        compose_config(None, ["+matching=default", "matching.config.sampson_treshold_px=3"])
    matcher = instantiate(cfg)
    assert isinstance(matcher, MultiViewMatcher)
    assert matcher.config == MatchingConfig()  # the YAML holds only the defaults


def _add_outliers(rng, kps, frac, magnitude_px=60.0):
    for v in range(len(kps)):
        bad = rng.random(kps[v].shape[:2]) < frac
        kps[v] = kps[v] + bad[..., None] * rng.normal(size=kps[v].shape) * magnitude_px


@pytest.mark.parametrize(
    ("frac", "cfg", "min_score"),
    [
        (0.1, MatchingConfig(), 0.97),
        (0.3, MatchingConfig(statistic="quantile", quantile=0.25), 0.9),
    ],
)
def test_robust_statistics_survive_outlier_keypoints(frac, cfg, min_score):
    for seed in range(2):
        rng = np.random.default_rng(77 + seed)
        kps, vis, K, T, gts = simulate_scene(
            rng, n_views=6, n_instances=10, n_keypoints=128, noise_px=1.5
        )
        _add_outliers(rng, kps, frac)
        s = matching_precision_recall(match_instances(kps, vis, K, T, cfg), gts)
        assert s.precision >= min_score and s.recall >= min_score, (seed, s)
        if cfg.statistic == "median":
            assert s.false_unmatched == 1.0


def test_masked_reductions_match_numpy():
    import warnings

    rng = np.random.default_rng(0)
    err = rng.random((6, 4, 20))
    mask = rng.random((6, 4, 20)) < 0.6
    mask[0, 0] = False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        masked = np.where(mask, err, np.nan)
        for stat, ref in [
            ("mean", np.nanmean(masked, -1)),
            ("median", np.nanmedian(masked, -1)),
            (0.25, np.nanquantile(masked, 0.25, axis=-1)),
        ]:
            got = reduce_errors(err, mask, stat, 1)
            assert got[0, 0] == np.inf
            np.testing.assert_allclose(got[mask.any(-1)], ref[mask.any(-1)])
    few = reduce_errors(err, mask, "median", 13)
    assert np.all(np.isinf(few[mask.sum(-1) < 13]))


def test_fragments_of_one_object_merge_and_other_objects_do_not():
    """Two-member tracks of one object in disjoint view pairs merge into one track (with
    both members' costs under the join gate); a pair of another object stays apart."""
    from dkpmv.matching.config import Track
    from dkpmv.matching.multiview import _Views
    from dkpmv.matching.repair import merge_fragments

    rng = np.random.default_rng(5)
    kps, vis, K, T, gts = simulate_scene(rng, n_views=4, n_instances=3, n_false=(0, 0),
                                         miss_rate=0.0, shuffle=False, dropout=0.1)
    S = _Views.build(kps, vis, K, T, np.arange(kps[0].shape[1])[None], 64)
    cfg = MatchingConfig()

    def pair(g, views):
        return Track({v: int(np.flatnonzero(gts[v] == g)[0]) for v in views}, tuple(views),
                     relabeling={v: 0 for v in views})

    frags = [pair(0, (0, 1)), pair(1, (2, 3)), pair(0, (2, 3))]
    out = merge_fragments(frags, 1, S.kpR, S.visR, S.normals, K, T, S.N,
                          cfg.reprojection_threshold_px, cfg)
    assert len(out) == 2
    merged = next(t for t in out if len(t) == 4)
    assert {int(gts[v][i]) for v, i in merged.members.items()} == {0}
    assert all(c <= cfg.reprojection_threshold_px for c in merged.costs_px.values())
    assert next(t for t in out if len(t) == 2).members == frags[1].members
