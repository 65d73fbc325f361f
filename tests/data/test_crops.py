import cv2
import numpy as np
import pytest
import torch

from dkpmv.data.crops import (
    AugmentConfig,
    CropConfig,
    KeypointCropDataset,
    augment_crop,
    load_frames,
    scene_key,
    split_frames,
)
from dkpmv.data.image_ops import extract_crop
from dkpmv.geometry.camera import project_points
from dkpmv.geometry.codes import decode_codes
from dkpmv.geometry.crop import CropWindow
from dkpmv.geometry.transforms import invert_transform
from dkpmv.objects import get_object
from dkpmv.objects.symmetry import rotation_symmetries

S, N, L = 64, 64, 5


@pytest.fixture(scope="module")
def gear():
    return get_object("gear")


def _cfg(**kw):
    base = dict(crop_size=S, num_keypoints=N, levels=L, min_visibility=0.1)
    base.update(kw)
    return CropConfig(**base)


def test_items_have_the_contract_shapes(rendered_gear, gear):
    obj_dir, piles = rendered_gear
    ds = KeypointCropDataset(obj_dir, gear, _cfg())
    n_expected = sum(int((p.visibility >= 0.1).sum()) for p in piles)
    assert len(ds) == n_expected > 0
    item = ds[0]
    shapes = {k: tuple(v.shape) for k, v in item.items()}
    assert shapes == {
        "image": (3, S, S), "keypoints": (N, 2), "roi": (N,), "codes": (N, 2, L),
        "mask_visible": (S // 4, S // 4), "mask_full": (S // 4, S // 4), "crop": (4,),
        "box": (4,), "K": (3, 3), "T_cam_obj": (4, 4), "T_cam_obj_raw": (4, 4),
        "visibility": (), "index": (),
    }
    assert all(v.dtype == torch.float32 for k, v in item.items() if k != "index")
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=3)))
    assert batch["image"].shape == (3, 3, S, S) and batch["codes"].shape == (3, N, 2, L)


def test_visibility_threshold_skips_instances(rendered_gear, gear):
    obj_dir, piles = rendered_gear
    vis = np.concatenate([p.visibility for p in piles])
    for thr in (0.0, 0.5, 0.9):
        ds = KeypointCropDataset(obj_dir, gear, _cfg(min_visibility=thr))
        assert len(ds) == int((vis >= thr).sum())
        assert all(float(ds[i]["visibility"]) >= thr for i in range(len(ds)))


def test_keypoints_of_visible_surface_fall_inside_instance_masks(rendered_gear, gear):
    """Labels (crop px -> image px) of keypoints whose surface point is visible in the
    render land on the instance's mask pixels (> 95%)."""
    obj_dir, piles = rendered_gear
    ds = KeypointCropDataset(obj_dir, gear, _cfg(augment=False))  # jitter on, SAT on
    kp = gear.keypoints(N)
    hits = total = 0
    for i in range(len(ds)):
        item = ds[i]
        _, stem, key = ds.describe(i)
        pile = piles[int(stem[:6])]
        m = int(key.split("_")[1]) - 2  # instance index; keys start at Object_2
        # independent ground truth: the fixture's own camera and (canonical) pose
        T_cam_obj = invert_transform(pile.T_world_cam) @ pile.T_world_obj[m]
        T = gear.canonical_pose(T_cam_obj).T_canon
        np.testing.assert_allclose(item["T_cam_obj"].numpy(), T, atol=1e-3)
        uv_true, z = project_points(pile.K, kp @ T[:3, :3].T + T[:3, 3])
        px = np.round(uv_true).astype(int)
        inside = (px[:, 0] >= 0) & (px[:, 0] < 320) & (px[:, 1] >= 0) & (px[:, 1] < 256)
        px = np.clip(px, 0, [319, 255])
        visible = inside & (np.abs(pile.depth[px[:, 1], px[:, 0]] - z) < 1.5)
        window = CropWindow.from_array(item["crop"].numpy())
        uv_label = window.crop_to_image(item["keypoints"].numpy().astype(np.float64))
        lab = np.clip(np.round(uv_label).astype(int), 0, [319, 255])
        on_mask = pile.ids[lab[:, 1], lab[:, 0]] == m + 1
        hits += int((on_mask & visible).sum())
        total += int(visible.sum())
    assert total > 0.25 * N * len(ds)  # the visibility test itself finds surface points
    assert hits / total > 0.95


def _stride4(mask_image: np.ndarray, window: CropWindow) -> np.ndarray:
    crop = extract_crop(mask_image.astype(np.float32), window)
    return cv2.resize(crop, (S // 4, S // 4), interpolation=cv2.INTER_AREA) >= 0.5


def test_masks_match_the_render(rendered_gear, gear):
    """Visible mask = the instance's rendered pixels; full mask (rasterised mesh) = its
    unoccluded render; both at stride 4."""
    obj_dir, piles = rendered_gear
    ds = KeypointCropDataset(obj_dir, gear, _cfg(augment=False))
    ious = []
    for i in range(len(ds)):
        item = ds[i]
        _, stem, key = ds.describe(i)
        pile, m = piles[int(stem[:6])], int(key.split("_")[1]) - 2
        window = CropWindow.from_array(item["crop"].numpy())
        vis, full = item["mask_visible"].numpy() > 0, item["mask_full"].numpy() > 0
        np.testing.assert_array_equal(vis, _stride4(pile.ids == m + 1, window))
        ref = _stride4(pile.full[m], window)
        ious.append((full & ref).sum() / (full | ref).sum())
        assert (vis & full).sum() >= 0.95 * vis.sum()  # the visible part of the silhouette
    assert min(ious) > 0.8 and np.mean(ious) > 0.86, ious


def test_codes_decode_to_within_half_a_cell(rendered_gear, gear):
    obj_dir, _ = rendered_gear
    ds = KeypointCropDataset(obj_dir, gear, _cfg())
    cell = S / 2**L
    for i in range(min(len(ds), 4)):
        item = ds[i]
        roi = item["roi"].numpy() > 0
        assert roi.sum() > N // 2
        dec = decode_codes(item["codes"].numpy().astype(np.uint8), S)
        err = np.abs(dec - item["keypoints"].numpy())[roi]
        assert err.max() <= cell / 2 + 1e-4


def test_sat_labels_identical_for_symmetry_equivalent_poses(rendered_gear, gear, tmp_path,
                                                            robi_fx):
    """Gear rotated by one tooth renders the same: SAT labels are the same; raw differ."""
    _, piles = rendered_gear
    pile = piles[0]
    tooth = rotation_symmetries(14)[1]
    dirs = []
    for j, extra in enumerate([np.eye(4), tooth]):
        d = tmp_path / f"run{j}" / "Gear_synthetic"
        robi_fx.write_synthetic_frame(
            d, "000000_00", T_world_cam=pile.T_world_cam, image=pile.image, mask=pile.ids,
            cam_K=pile.K,
            instances=[{"key": "Object_2", "mask_id": 1, "visibility": 1.0,
                        "T_world_obj": pile.T_world_obj[0] @ extra}])
        dirs.append(d)
    for sat in (True, False):
        a, b = (KeypointCropDataset(d, gear, _cfg(sat=sat))[0] for d in dirs)
        same = {k: torch.allclose(a[k], b[k], atol=1e-4) for k in ("keypoints", "roi", "codes")}
        if sat:
            assert all(same.values()), same
            assert torch.allclose(a["T_cam_obj"], b["T_cam_obj"], atol=1e-3)
            assert torch.equal(a["image"], b["image"])
            assert not torch.allclose(a["T_cam_obj_raw"], b["T_cam_obj_raw"], atol=1e-3)
        else:
            assert not same["keypoints"]


def test_augmentation_deterministic_under_seed(rendered_gear, gear):
    obj_dir, _ = rendered_gear
    a = KeypointCropDataset(obj_dir, gear, _cfg(seed=3))
    b = KeypointCropDataset(obj_dir, gear, _cfg(seed=3))
    for i in (0, len(a) - 1):
        x, y = a[i], b[i]
        assert all(torch.equal(x[k], y[k]) for k in x)
        assert torch.equal(a[i]["image"], x["image"])  # re-reading gives the same item
    b.set_epoch(1)
    assert not torch.equal(a[0]["image"], b[0]["image"])
    c = KeypointCropDataset(obj_dir, gear, _cfg(seed=4))
    assert not torch.equal(a[0]["crop"], c[0]["crop"])  # jitter follows the seed
    # without jitter and augmentation the crop is the box's, whatever the seed
    d, e = (KeypointCropDataset(obj_dir, gear, _cfg(seed=s, jitter=0.0, augment=False))
            for s in (0, 1))
    assert torch.equal(d[0]["image"], e[0]["image"])


def test_frame_cache_gives_the_same_items_within_its_budget(rendered_gear, gear):
    """Cached frames give bit-identical items (read-only arrays: nothing writes into
    them), and the cache stops growing at its budget."""
    obj_dir, _ = rendered_gear
    plain = KeypointCropDataset(obj_dir, gear, _cfg(seed=3))
    cached = KeypointCropDataset(obj_dir, gear, _cfg(seed=3), frame_cache_mb=1e4)
    small = KeypointCropDataset(obj_dir, gear, _cfg(seed=3), frame_cache_mb=1.0)
    for _ in range(2):  # filling, then from the cache
        for i in range(len(plain)):
            x, y, z = plain[i], cached[i], small[i]
            assert all(torch.equal(x[k], y[k]) and torch.equal(x[k], z[k]) for k in x)
    assert len(cached.frame_cache) == len(cached.frames)
    assert plain.frame_cache.nbytes == 0 and 0 < small.frame_cache.nbytes <= 2**20
    with pytest.raises(ValueError, match="frame_cache_mb"):
        KeypointCropDataset(obj_dir, gear, _cfg(), frame_cache_mb=-1)


def test_augment_crop_changes_pixels_and_keeps_range():
    rng = np.random.default_rng(0)
    crop = np.full((32, 32), 128, np.uint8)
    always = AugmentConfig(contrast_prob=1, brightness_prob=1, blur_prob=1, noise_prob=1,
                           dropout_prob=1)
    out = augment_crop(crop, rng, always)
    assert out.dtype == np.uint8 and out.shape == crop.shape and out.std() > 1
    never = AugmentConfig(contrast_prob=0, brightness_prob=0, blur_prob=0, noise_prob=0,
                          dropout_prob=0)
    np.testing.assert_array_equal(augment_crop(crop, rng, never), crop)
    rgb = augment_crop(np.full((16, 16, 3), 10, np.uint8), rng, always)
    assert rgb.shape == (16, 16, 3)


def test_config_validation_and_round_trip():
    with pytest.raises(ValueError, match="crop_size"):
        CropConfig(crop_size=66)
    with pytest.raises(ValueError, match="levels"):
        CropConfig(crop_size=64, levels=7)
    with pytest.raises(ValueError, match="jitter"):
        CropConfig(jitter=True)
    with pytest.raises(ValueError, match="contrast"):
        AugmentConfig(contrast=(2.0, 1.0))
    cfg = CropConfig(crop_size=96, levels=4, augmentation=AugmentConfig(blur_prob=0.9))
    assert CropConfig(**cfg.to_dict()) == cfg


def test_split_holds_out_whole_scenes(rendered_gear):
    stems = [f"{s:06d}_{v:02d}" for s in range(10) for v in range(3)]
    train, val = split_frames(stems, 0.2, seed=0)
    assert len(val) == 6 and len(train) == 24
    assert not {scene_key(s) for s in train} & {scene_key(s) for s in val}
    assert split_frames(stems, 0.2, seed=0) == (train, val)
    assert split_frames(stems, 0.2, seed=1) != (train, val)
    obj_dir, _ = rendered_gear
    frames = load_frames(obj_dir)
    tr, va = split_frames(frames, 0.34, seed=0)
    assert len(va) == 2 and len(tr) == 1
    assert scene_key("scene_000012_view_3") == "scene_000012_view"
    assert scene_key("000012") == "000012"
    pairs = [(obj_dir, f.stem) for _, f in frames]
    assert [f.stem for _, f in load_frames(pairs)] == [f.stem for _, f in frames]
    assert [p[1] for p in split_frames(pairs, 0.34, seed=0)[1]] == [f.stem for _, f in va]


def test_dataloader_workers_give_the_same_items(rendered_gear, gear):
    obj_dir, _ = rendered_gear
    ds = KeypointCropDataset(obj_dir, gear, _cfg(seed=5))
    ds.set_epoch(2)
    direct = [ds[i] for i in range(4)]
    loader = torch.utils.data.DataLoader(ds, batch_size=2, num_workers=2)
    batches = list(loader)[:2]
    for b, batch in enumerate(batches):
        for j in range(2):
            for k, v in direct[2 * b + j].items():
                assert torch.equal(batch[k][j], v), k


def test_simplified_mesh_keeps_the_silhouette(gear, rng):
    import trimesh

    from dkpmv.data.crops import rasterize_silhouette, simplify_for_raster
    from dkpmv.geometry.camera import make_intrinsics
    from dkpmv.geometry.transforms import make_transform, random_rotation

    v, f = trimesh.remesh.subdivide(gear.mesh.vertices, gear.mesh.faces)
    v2, f2 = simplify_for_raster(v, f, max_faces=2000)
    assert len(f2) <= 2000 < len(f)
    small = simplify_for_raster(gear.mesh.vertices, gear.mesh.faces, max_faces=10**6)
    np.testing.assert_array_equal(small[1], gear.mesh.faces)  # small meshes stay as they are
    K = make_intrinsics(1000.0, 1000.0, 63.5, 63.5)
    window = CropWindow(63.5, 63.5, 128.0, 128)
    for R in random_rotation(rng, 3):
        T = make_transform(R, np.array([0.0, 0.0, 400.0]))
        a = rasterize_silhouette(v, f, K, T, window) > 0
        b = rasterize_silhouette(v2, f2, K, T, window) > 0
        assert a.sum() > 500 and (a & b).sum() / (a | b).sum() > 0.9


def test_labels_follow_the_given_keypoints(rendered_gear, gear):
    """A trained network's own keypoints (its checkpoint's) label the crops, not a fresh
    FPS of the running code; a wrong count is an error that names the argument."""
    obj_dir, _ = rendered_gear
    cfg = _cfg(augment=False, jitter=0.0)
    default = KeypointCropDataset(obj_dir, gear, cfg)
    reversed_kp = default.keypoints_3d[::-1].copy()
    given = KeypointCropDataset(obj_dir, gear, cfg, keypoints_3d=reversed_kp)
    np.testing.assert_array_equal(given.keypoints_3d, reversed_kp)
    a, b = default[0], given[0]
    np.testing.assert_allclose(b["keypoints"].numpy(), a["keypoints"].numpy()[::-1], atol=1e-4)
    with pytest.raises(ValueError, match="keypoints_3d"):
        KeypointCropDataset(obj_dir, gear, cfg, keypoints_3d=reversed_kp[:-1])
