"""Physics, cameras and rendering of the synthetic engine on a tiny scene."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from dkpmv.data.sensors import get_sensor
from dkpmv.data.synthetic.cameras import look_at, sample_camera_poses
from dkpmv.data.synthetic.config import CameraConfig, EngineConfig, RenderConfig, SceneConfig
from dkpmv.data.synthetic.engine import generate_scene
from dkpmv.data.synthetic.physics import simulate_pile
from dkpmv.geometry.camera import camera_centers, project_world_points
from dkpmv.geometry.transforms import invert_transform, transform_points

SCALE = 0.25  # Ensenso at 320 x 256 px


@pytest.fixture(scope="module")
def ring() -> trimesh.Trimesh:
    # Concave (a bore) and symmetric: a washer, 50 mm across.
    return trimesh.creation.annulus(r_min=9.0, r_max=25.0, height=10.0, sections=48)


def tiny_config(views: int = 2) -> EngineConfig:
    return EngineConfig(
        sensor="ensenso", views=views,
        scene=SceneConfig(min_instances=5, max_instances=5, decomposition="hull",
                          max_steps_per_batch=400),
        render=RenderConfig(scale=SCALE))


@pytest.fixture(scope="module")
def scene_pair(ring, tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    cfg = tiny_config()
    return (generate_scene(ring, cfg, seed=7, cache_dir=cache),
            generate_scene(ring, cfg, seed=7, cache_dir=cache),
            generate_scene(ring, cfg, seed=8, cache_dir=cache))


def test_render_is_deterministic_under_seed(scene_pair):
    a, b, c = scene_pair
    np.testing.assert_array_equal(a.pile.T_world_obj, b.pile.T_world_obj)
    for va, vb in zip(a.views, b.views):
        np.testing.assert_array_equal(va.T_world_cam, vb.T_world_cam)
        np.testing.assert_array_equal(va.output.image, vb.output.image)
        np.testing.assert_array_equal(va.output.mask, vb.output.mask)
        np.testing.assert_array_equal(va.output.depth, vb.output.depth)
    assert not np.array_equal(a.pile.T_world_obj, c.pile.T_world_obj)


def test_outputs_shapes_and_types(scene_pair):
    scene = scene_pair[0]
    W, H = get_sensor("ensenso").image_size(SCALE)
    n = len(scene.pile.T_world_obj)
    assert n == 5
    for v in scene.views:
        o = v.output
        assert o.image.shape == (H, W) and o.image.dtype == np.uint8
        assert o.depth.shape == (H, W) and o.mask.shape == (H, W)
        assert o.visibility.shape == (n,) and o.boxes_visible.shape == (n, 4)
        np.testing.assert_allclose(v.K, get_sensor("ensenso").K(SCALE))


def test_visibility_consistent_with_masks(scene_pair):
    for v in scene_pair[0].views:
        o = v.output
        n = len(o.visibility)
        assert np.all((o.visibility >= 0) & (o.visibility <= 1))
        counts = np.bincount(o.mask.ravel(), minlength=n + 1)[1:n + 1]
        np.testing.assert_array_equal(counts, o.visible_pixels)
        assert np.all(o.visible_pixels <= o.silhouette_pixels)
        expect = np.where(o.silhouette_pixels > 0, counts / np.maximum(o.silhouette_pixels, 1), 0)
        np.testing.assert_allclose(o.visibility, expect)
        # Visible boxes lie inside the full-silhouette boxes.
        ok = np.isfinite(o.boxes_visible[:, 0])
        assert np.all(o.boxes_visible[ok, :2] >= o.boxes_full[ok, :2])
        assert np.all(o.boxes_visible[ok, 2:] <= o.boxes_full[ok, 2:])
        # Depth is positive exactly where something was hit, and masks sit on surfaces.
        assert np.all(o.depth[o.mask > 0] > 0)
    assert max(v.output.visibility.max() for v in scene_pair[0].views) > 0.5


def test_masks_agree_with_projection(scene_pair, ring):
    """Vertices of well-visible instances project into (a 1-px neighbourhood of) their mask,
    and the mask lies within the projected vertices' box: poses, K and T_world_cam agree."""
    import cv2

    scene = scene_pair[0]
    checked = 0
    for v in scene.views:
        o = v.output
        T_cam_world = invert_transform(v.T_world_cam)
        H, W = o.mask.shape
        for i, T in enumerate(scene.pile.T_world_obj):
            if o.visibility[i] < 0.95 or o.visible_pixels[i] < 50:
                continue
            uv, z = project_world_points(transform_points(T, ring.vertices), v.K[None],
                                         T_cam_world[None])
            uv = uv[0]
            assert np.all(z > 0)
            px = np.rint(uv).astype(int)
            inside = (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H)
            m = cv2.dilate((o.mask == i + 1).astype(np.uint8), np.ones((3, 3), np.uint8))
            assert m[px[inside, 1], px[inside, 0]].mean() > 0.97
            box = o.boxes_full[i]
            assert box[0] >= uv[:, 0].min() - 1.5 and box[2] <= uv[:, 0].max() + 1.5
            assert box[1] >= uv[:, 1].min() - 1.5 and box[3] <= uv[:, 1].max() + 1.5
            checked += 1
    assert checked >= 1


def test_pile_rests_inside_bin(ring, tmp_path):
    cfg = SceneConfig(min_instances=8, max_instances=8, decomposition="hull",
                      max_steps_per_batch=400)
    pile = simulate_pile(ring, cfg, np.random.default_rng(3), cache_dir=tmp_path)
    assert len(pile.T_world_obj) == 8
    lows = np.array([transform_points(T, ring.vertices)[:, 2].min() for T in pile.T_world_obj])
    assert np.all(lows > -2.0)  # nothing sank through the floor (contact margin ~1 mm)
    assert np.all(lows < pile.bin.wall_height)  # everything fell into the bin
    half = pile.bin.inner / 2
    c = pile.T_world_obj[:, :2, 3]
    assert np.all(np.abs(c) <= half + 1e-6)
    R = pile.T_world_obj[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-9)


def test_camera_poses_on_cap():
    cfg = CameraConfig(min_distance=300, max_distance=600, max_tilt=40, target_jitter=0.0)
    K = get_sensor("ensenso").K(0.5)
    target = np.array([0.0, 0.0, 20.0])
    T = sample_camera_poses(32, cfg, np.random.default_rng(0), target=target, K=K,
                            aim_pixel=(319.5, 255.5))
    R = T[:, :3, :3]
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    c = camera_centers(invert_transform(T))
    d = np.linalg.norm(c - target, axis=1)
    assert np.all((d >= 300 - 1e-6) & (d <= 600 + 1e-6))
    tilt = np.degrees(np.arccos((c - target)[:, 2] / d))
    assert np.all(tilt <= 40 + 1e-6)
    uv, z = project_world_points(target[None], np.repeat(K[None], 32, 0), invert_transform(T))
    np.testing.assert_allclose(uv[:, 0], np.broadcast_to([319.5, 255.5], (32, 2)), atol=1e-6)
    assert np.all(z > 0)


def test_look_at_is_opencv():
    T = look_at(np.array([0.0, 0.0, 500.0]), np.zeros(3), np.array([0.0, 1.0, 0.0]))
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1])  # z forward, towards the target
    np.testing.assert_allclose(T[:3, 1], [0, -1, 0])  # y down = -up
    with pytest.raises(ValueError, match="up"):
        look_at(np.array([0.0, 0.0, 500.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]))


def test_config_validation():
    with pytest.raises(ValueError, match="min_instances"):
        SceneConfig(min_instances=5, max_instances=3)
    with pytest.raises(ValueError, match="decomposition"):
        SceneConfig(decomposition="exact")
    with pytest.raises(ValueError, match="min_distance"):
        CameraConfig(min_distance=700, max_distance=600)
