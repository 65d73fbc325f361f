"""The single-view orientation cue of matching (dkpmv.matching.orientation): each
detection's PnP orientation tells which relabelling of a symmetric object's SAT labels maps
it onto another detection's, and rules out the others."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from integration_helpers import make_scene, sat_views
from scipy.spatial.transform import Rotation

from dkpmv.eval.matching_metrics import matching_precision_recall
from dkpmv.geometry.camera import project_points
from dkpmv.matching import MatchingConfig, keypoint_relabelings, match_instances
from dkpmv.matching.orientation import (
    OrientationCue,
    detection_orientations,
    detection_poses,
    orientation_agreement,
)
from dkpmv.objects import get_object


@pytest.fixture(scope="module")
def gear():
    return get_object("gear")


def _angle_deg(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(A.T @ B).magnitude()))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), m=st.integers(0, 27),
       noise_deg=st.floats(0.0, 8.0))
def test_agreement_picks_the_relabelling_element(gear, seed, m, noise_deg):
    """A candidate whose orientation is the reference's under element m (plus a few degrees
    of noise) agrees under m, and, with ``nearest``, only under m."""
    G = gear.symmetry_transforms()[:, :3, :3]
    rng = np.random.default_rng(seed)
    R_ref = Rotation.random(random_state=rng).as_matrix()
    jitter = Rotation.from_rotvec(np.radians(noise_deg) * Rotation.random(
        random_state=rng).apply([1.0, 0.0, 0.0])).as_matrix()
    R_cand = jitter @ R_ref @ G[m].T  # R_cand · G_m = jitter · R_ref
    ok = orientation_agreement(R_ref[None], R_cand[None], G, gate_deg=10.0)[0, 0]
    assert ok[m]
    nearest = orientation_agreement(R_ref[None], R_cand[None], G, 10.0, nearest=True)[0, 0]
    assert nearest.sum() == 1 and nearest[m]


def test_agreement_unknown_orientations_and_veto(gear):
    G = gear.symmetry_transforms()[:, :3, :3]
    R_ref = np.eye(3)[None]
    far = Rotation.from_euler("x", 90, degrees=True).as_matrix()[None]  # 90° off every element
    assert not orientation_agreement(R_ref, far, G, 20.0).any()
    assert orientation_agreement(R_ref, far, G, 20.0, veto=False).all()
    unknown = np.full((1, 3, 3), np.nan)
    assert orientation_agreement(R_ref, unknown, G, 20.0).all()
    assert orientation_agreement(unknown, far, G, 20.0).all()


def test_detection_orientations_recover_the_pose(gear):
    """Noisy keypoints with 20 % gross outliers: the PnP orientation is within a few
    degrees; too few visible keypoints leave it unknown (NaN)."""
    rng = np.random.default_rng(0)
    P = gear.keypoints(128)
    K = np.array([[1000.0, 0, 320], [0, 1000.0, 256], [0, 0, 1]])
    T_cam_world = np.eye(4)
    R = Rotation.random(4, random_state=rng).as_matrix()
    t = np.array([0.0, 0.0, 600.0])
    uv = np.stack([project_points(K, P @ r.T + t)[0] for r in R])
    uv += rng.normal(scale=1.0, size=uv.shape)
    bad = rng.random(uv.shape[:2]) < 0.2
    uv[bad] += rng.uniform(-40, 40, size=(bad.sum(), 2))
    vis = np.ones(uv.shape[:2], bool)
    vis[3, 5:] = False  # five keypoints: too few
    Rs = detection_orientations(uv, vis, K, T_cam_world, P)
    for k in range(3):
        assert _angle_deg(Rs[k], R[k]) < 3.0
    assert np.isnan(Rs[3]).all()
    # the full pose, in a world frame the camera is not at the origin of
    W = np.eye(4)
    W[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    W[:3, 3] = [100.0, -50.0, 20.0]                     # T_cam_world
    T = detection_poses(uv, vis, K, W, P)
    np.testing.assert_allclose(T[:3, :3, :3], np.linalg.inv(W)[:3, :3] @ Rs[:3], atol=1e-9)
    for k in range(3):
        T_cam_obj = W @ T[k]
        assert _angle_deg(T_cam_obj[:3, :3], R[k]) < 3.0
        # depth is the weak direction of a single view: ~1 % of the 600 mm
        assert np.linalg.norm(T_cam_obj[:3, 3] - t) < 10.0
        np.testing.assert_allclose(T[k, 3], [0, 0, 0, 1])
    assert np.isnan(T[3]).all()


def _degraded_sat_pile(gear, seed):
    """8 Gears in 4 views, SAT labels, 3 px noise, 20 % gross outliers (±25 px), 30 % of
    the keypoints hidden: the degraded-oracle regime of docs/benchmarks.md."""
    rng = np.random.default_rng(seed)
    scene = make_scene(8, 4, rng, spacing=40.0)
    P = gear.keypoints(128)
    kps, vis, ids, _ = sat_views(gear, scene, P, 3.0, rng)
    for v in range(len(kps)):
        bad = rng.random(kps[v].shape[:2]) < 0.2
        kps[v][bad] += rng.uniform(-25, 25, size=(bad.sum(), 2))
        vis[v] &= rng.random(vis[v].shape) > 0.3
    return scene, P, kps, vis, ids


def _worst_track_mm(res, scene, ids, P) -> float:
    """The largest, over tracks, median distance (mm) of a track's triangulated points to
    the nearest model point at its object's pose: ~the noise when every member is
    relabelled onto one element, far more when one member carries another element."""
    worst = 0.0
    for t in res.tracks:
        v, i = next(iter(t.members.items()))
        T = scene.T_world_obj[list(scene.instance_ids).index(ids[v][i])]
        X = t.points_3d[np.all(np.isfinite(t.points_3d), axis=1)]
        Y = P @ T[:3, :3].T + T[:3, 3]
        d = np.min(np.linalg.norm(X[:, None] - Y[None], axis=-1), axis=1)
        worst = max(worst, float(np.median(d)))
    return worst


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_degraded_sat_views_get_one_consistent_labelling(gear, seed):
    """Regression (issue 8, degraded keypoints): with the orientation cue every track's
    members are relabelled onto one element and matching stays exact; the keypoint
    distances alone (next test) relabel one member of some track wrongly."""
    scene, P, kps, vis, ids = _degraded_sat_pile(gear, seed)
    G = gear.symmetry_transforms()
    perm = keypoint_relabelings(P, G)
    R = [detection_orientations(kp, vs, scene.K[v], scene.T_cam_world[v], P)
         for v, (kp, vs) in enumerate(zip(kps, vis))]
    res = match_instances(kps, vis, scene.K, scene.T_cam_world, MatchingConfig(), perm, R,
                          G[:, :3, :3])
    m = matching_precision_recall(res, ids)
    assert m.precision == 1.0 and m.recall == 1.0
    assert _worst_track_mm(res, scene, ids, P) < 5.0


def test_keypoint_distances_alone_mislabel_degraded_views(gear):
    """The defect the cue fixes: without orientations, the minimum over the 28
    relabellings picks a wrong element for a member of some track (with 64 of the 128
    keypoints in every one of these piles, with all 128 in one of them)."""
    G = gear.symmetry_transforms()
    for max_keypoints, n_wrong in ((64, 4), (128, 1)):
        worst = []
        for seed in range(4):
            scene, P, kps, vis, ids = _degraded_sat_pile(gear, seed)
            res = match_instances(kps, vis, scene.K, scene.T_cam_world,
                                  MatchingConfig(max_keypoints=max_keypoints),
                                  keypoint_relabelings(P, G))
            worst.append(_worst_track_mm(res, scene, ids, P))
        assert sum(w > 6.0 for w in worst) >= n_wrong, (max_keypoints, worst)


def test_orientation_inputs_are_checked(gear):
    rng = np.random.default_rng(1)
    scene = make_scene(3, 3, rng)
    P = gear.keypoints(64)
    perm = keypoint_relabelings(P, gear.symmetry_transforms())
    kps, vis, _, _ = sat_views(gear, scene, P, 0.5, rng)
    cfg = MatchingConfig(orientation_gate_deg=30.0)
    bad = [np.zeros((len(k) + 1, 3, 3)) for k in kps]
    with pytest.raises(ValueError, match=r"orientations\[0\]"):
        match_instances(kps, vis, scene.K, scene.T_cam_world, cfg, perm, bad,
                        gear.symmetry_transforms()[:, :3, :3])
    good = [np.full((len(k), 3, 3), np.nan) for k in kps]
    with pytest.raises(ValueError, match="element_rotations"):
        match_instances(kps, vis, scene.K, scene.T_cam_world, cfg, perm, good, np.eye(3)[None])
    with pytest.raises(ValueError, match="orientation_gate_deg"):
        MatchingConfig(orientation_gate_deg=0.0)
    # unknown orientations everywhere: the cue changes nothing
    a = match_instances(kps, vis, scene.K, scene.T_cam_world, cfg, perm, good,
                        gear.symmetry_transforms()[:, :3, :3])
    b = match_instances(kps, vis, scene.K, scene.T_cam_world, MatchingConfig(), perm)
    assert [t.members for t in a.tracks] == [t.members for t in b.tracks]


def test_cue_reference_of_a_track(gear):
    """A track's reference orientation is its first known member's, composed with that
    member's relabelling element."""
    G = gear.symmetry_transforms()[:, :3, :3]
    R0 = Rotation.from_euler("z", 10, degrees=True).as_matrix()
    cue = OrientationCue([np.full((1, 3, 3), np.nan), R0[None]], G, 30.0)

    class T:
        members = {0: 0, 1: 0}
        relabeling = {0: 0, 1: 3}
        seed_views = (0, 1)

    np.testing.assert_allclose(cue.track(T()), R0 @ G[3])
    assert np.isnan(cue.track(T(), skip=1)).all()


def test_adaptive_gate_widens_with_orientation_noise_and_drops_a_useless_cue(gear):
    """The gate follows the orientation noise of the first seed pair's matches
    (``orientation_adaptive_factor``); orientations noisier than the widest gate drop the
    cue, and the matching is then exactly the keypoint distances' own."""
    G = gear.symmetry_transforms()
    cue = OrientationCue([np.zeros((0, 3, 3))], G[:, :3, :3], 30.0)
    assert cue.calibrate(np.array([4.0, 5.0, 6.0]), 2.5, 30.0, 90.0) and cue.gate_deg == 30.0
    assert cue.calibrate(np.array([20.0, 22.0, 18.0, np.nan]), 2.5, 30.0, 90.0)
    assert cue.gate_deg == pytest.approx(50.0)
    assert not cue.calibrate(np.array([40.0, 45.0, 50.0]), 2.5, 30.0, 90.0)
    assert cue.calibrate(np.array([80.0]), 2.5, 30.0, 90.0)  # too few pairs: unchanged

    scene, P, kps, vis, ids = _degraded_sat_pile(gear, 0)
    perm = keypoint_relabelings(P, G)
    rng = np.random.default_rng(0)
    noisy = [Rotation.random(len(k), random_state=rng).as_matrix() for k in kps]  # useless
    res = match_instances(kps, vis, scene.K, scene.T_cam_world, MatchingConfig(), perm, noisy,
                          G[:, :3, :3])
    plain = match_instances(kps, vis, scene.K, scene.T_cam_world, MatchingConfig(), perm)
    assert not res.orientation_used and res.orientation_gate_deg > 90.0
    assert [t.members for t in res.tracks] == [t.members for t in plain.tracks]
    good = [detection_orientations(kp, vs, scene.K[v], scene.T_cam_world[v], P)
            for v, (kp, vs) in enumerate(zip(kps, vis))]
    used = match_instances(kps, vis, scene.K, scene.T_cam_world, MatchingConfig(), perm, good,
                           G[:, :3, :3])
    assert used.orientation_used and 30.0 <= used.orientation_gate_deg <= 90.0


def test_candidate_rows_keep_the_elements_the_cue_lets_through():
    """Only the agreeing elements get the re-triangulated cost; where more agree than
    ``candidate_elements`` and the cheap plain cost is undefined for all (the track's
    points do not see the candidate's keypoints), the agreeing ones still come first
    (they used to be cut for the first elements by index)."""
    from types import SimpleNamespace

    from dkpmv.matching.multiview import _candidate_rows

    P, M, N = 3, 12, 32
    rows_all = np.arange(P)[:, None] * M + np.arange(M)
    S = SimpleNamespace(N=N, kpR=[np.zeros((P * M, N, 2))], visR=[np.ones((P * M, N), bool)],
                        K=[np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])],
                        T_cw=[np.eye(4)])
    Q = np.zeros((1, N, 4, 4))
    n_seen = np.zeros((1, N), int)  # no triangulated point: every plain cost undefined
    t_idx = np.zeros(P, int)
    cfg = MatchingConfig(candidate_elements=4)
    one = np.zeros((P, M), bool)
    one[np.arange(P), [9, 10, 11]] = True  # the cue's nearest element, past the first 4
    got = _candidate_rows(S, Q, n_seen, t_idx, rows_all, one, 0, cfg)
    assert got.shape == (P, 1) and (got[:, 0] % M).tolist() == [9, 10, 11]
    many = np.zeros((P, M), bool)
    many[:, 5:] = True  # 7 agree: more than candidate_elements, ranked by plain cost
    got = _candidate_rows(S, Q, n_seen, t_idx, rows_all, many, 0, cfg)
    assert got.shape == (P, 4) and np.all(got % M >= 5)
    assert _candidate_rows(S, Q, n_seen, t_idx, rows_all, None, 0, cfg).shape == (P, 4)


def test_refine_pnp_reaches_opencvs_least_squares_optimum():
    """The batched Gauss-Newton refinement lands where cv2.solvePnPRefineLM does, from a
    start a few degrees and millimetres off, for every detection of the batch at once."""
    import cv2

    from dkpmv.geometry.transforms import rotation_angle_deg
    from dkpmv.matching.orientation import refine_pnp

    rng = np.random.default_rng(4)
    B, N = 5, 60
    P = rng.normal(size=(N, 3)) * 25.0
    K = np.array([[900.0, 0.0, 330.0], [0, 880.0, 250.0], [0, 0, 1]])  # OpenCV: no skew
    R = Rotation.random(B, random_state=rng).as_matrix()
    t = np.column_stack([rng.uniform(-50, 50, (B, 2)), rng.uniform(500, 800, B)])
    uv = np.einsum("bij,nj->bni", R, P) + t[:, None]
    uv = np.einsum("ij,bnj->bni", K, uv)
    uv = uv[..., :2] / uv[..., 2:] + rng.normal(scale=2.0, size=(B, N, 2))
    mask = rng.random((B, N)) > 0.3
    R0 = Rotation.from_rotvec(rng.normal(scale=0.05, size=(B, 3))).as_matrix() @ R
    t0 = t + rng.normal(scale=3.0, size=(B, 3))
    R_gn, t_gn = refine_pnp(R0, t0, P, uv, mask, K)
    for b in range(B):
        m = mask[b]
        rv, tv = cv2.solvePnPRefineLM(P[m], uv[b, m], K, None,
                                      cv2.Rodrigues(R0[b])[0], t0[b].reshape(3, 1).copy())
        assert rotation_angle_deg(R_gn[b], cv2.Rodrigues(rv)[0]) < 0.01
        np.testing.assert_allclose(t_gn[b], tv.reshape(3), atol=0.05)
        assert rotation_angle_deg(R_gn[b], R[b]) < 5.0  # near the truth (2 px noise, 0.6 m)
