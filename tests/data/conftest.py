"""Hand-written ROBI-layout fixtures (DESIGN.md §5), independent of our synthetic writers.

The builders write files exactly as the documented layouts say, so the readers are tested
against the format rather than against our own writer.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from dkpmv.data.sensors import get_sensor
from dkpmv.data.synthetic.cameras import look_at as camera_look_at
from dkpmv.geometry.transforms import make_transform, random_rotation


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_world_cam (4, 4) of an OpenCV camera at ``eye`` looking at ``target``."""
    return camera_look_at(eye, target, np.asarray(up, float))


def hemisphere_cameras(n: int, radius: float, rng: np.random.Generator,
                       max_polar_deg: float = 40.0, min_polar_deg: float = 5.0) -> np.ndarray:
    """(n, 4, 4) T_world_cam on a spherical cap above the origin, looking at it."""
    az = rng.uniform(0, 2 * np.pi, n)
    pol = np.deg2rad(rng.uniform(min_polar_deg, max_polar_deg, n))
    eyes = radius * np.stack([np.sin(pol) * np.cos(az), np.sin(pol) * np.sin(az), np.cos(pol)], 1)
    return np.stack([look_at(e, np.zeros(3)) for e in eyes])


def random_poses(n: int, rng: np.random.Generator, spread: float = 40.0) -> np.ndarray:
    """(n, 4, 4) T_world_obj: random rotations, positions in a box around the origin."""
    t = rng.uniform(-spread, spread, (n, 3))
    t[:, 2] = rng.uniform(0, 20, n)
    return make_transform(random_rotation(rng, n), t)


def _flat(T: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(T).reshape(-1)]


def write_mask_png(path: Path, ids: np.ndarray) -> None:
    """Instance ids in channel 2 as OpenCV loads it (the red channel); others hold noise."""
    ids = np.asarray(ids, np.uint8)
    bgr = np.zeros(ids.shape + (3,), np.uint8)
    bgr[..., 2] = ids
    bgr[..., 0] = 255 - ids  # a distractor: readers must pick channel 2, not 0
    bgr[..., 1] = 7
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), bgr)


@dataclass
class TestSceneSpec:
    """What a written test-layout scene holds (ground truth for assertions)."""

    scene_dir: Path
    sensor: str
    stems: list[str]
    T_world_cam: np.ndarray  # (V, 4, 4)
    T_world_obj: dict[int, np.ndarray]
    visibility: list[dict[int, float]]
    K: np.ndarray | None  # cam_K written, or None


def write_test_scene(root: Path, *, obj: str = "Gear", scene: int = 3, sensor: str = "ensenso",
                     stems=("view_0", "view_2", "view_5", "view_11"), T_world_cam=None,
                     T_world_obj=None, jsonl: bool = True, cam_K: np.ndarray | None = None,
                     image_size=(64, 48), masks=None, images=None, seed: int = 0,
                     nested_pose: bool = False) -> TestSceneSpec:
    """Write ``<root>/<obj>/Scene_<scene>/`` in the real ROBI test layout for one sensor.

    ``jsonl`` picks the JSON Lines view files (cam_pose on line 1, one visibility per
    line) or plain JSON ``{"cam_pose": ...}``. Images are (h, w) = image_size[::-1].
    """
    rng = np.random.default_rng(seed)
    spec = get_sensor(sensor)
    stems = list(stems)
    if T_world_cam is None:
        T_world_cam = hemisphere_cameras(len(stems), 500.0, rng)
    if T_world_obj is None:
        T_world_obj = {i + 1: T for i, T in enumerate(random_poses(5, rng))}
    scene_dir = Path(root) / obj / f"Scene_{scene}"
    sensor_dir = scene_dir / spec.folder
    image_dir = sensor_dir / spec.image_dir
    image_dir.mkdir(parents=True, exist_ok=True)
    (scene_dir / "GT_world2obj.json").write_text(
        json.dumps({f"Object_{i}": _flat(T) for i, T in T_world_obj.items()}))
    (sensor_dir / "list.txt").write_text("\n".join(stems) + "\n")
    w, h = image_size
    vis_all = []
    for v, stem in enumerate(stems):
        vis = {i: float(np.round(rng.uniform(0, 1), 4)) for i in T_world_obj}
        vis_all.append(vis)
        pose = np.asarray(T_world_cam[v]).tolist() if nested_pose else _flat(T_world_cam[v])
        head = {"cam_pose": pose}
        if cam_K is not None:
            head["cam_K"] = _flat(cam_K)
        json_path = image_dir / f"{spec.image_prefix}{stem}.json"
        if jsonl:
            lines = [json.dumps(head)] + [
                json.dumps({f"object_{i}_visibility": x}) for i, x in vis.items()]
            json_path.write_text("\n".join(lines) + "\n")
        else:
            json_path.write_text(json.dumps(head, indent=2))
        if images is not None:
            img = images[v]
        elif spec.grayscale:
            img = rng.integers(0, 255, (h, w), dtype=np.uint8)
        else:
            img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
        if img.ndim == 3:
            img = img[..., ::-1]  # RGB -> BGR for OpenCV
        assert cv2.imwrite(str(image_dir / f"{spec.image_prefix}{stem}{spec.image_ext}"), img)
        if masks is not None:
            write_mask_png(sensor_dir / "Mask" / f"MASK_{stem}.png", masks[v])
    return TestSceneSpec(scene_dir, sensor, stems, np.asarray(T_world_cam), T_world_obj, vis_all,
                         cam_K)


@dataclass
class SyntheticFrameSpec:
    stem: str
    T_world_cam: np.ndarray
    instances: list[dict]  # key, mask_id, visibility, T_world_obj
    K: np.ndarray | None


def write_synthetic_frame(obj_dir: Path, stem: str, *, T_world_cam: np.ndarray,
                          instances: list[dict], image: np.ndarray, mask: np.ndarray,
                          cam_K: np.ndarray | None = None,
                          depth: np.ndarray | None = None) -> SyntheticFrameSpec:
    """Write one frame of ``<Obj>_synthetic/`` (JSON last, like the real writer).

    ``instances``: dicts with key (``"Object_2"``), mask_id, visibility, T_world_obj.
    """
    obj_dir = Path(obj_dir)
    obj_dir.mkdir(parents=True, exist_ok=True)
    img = image[..., ::-1] if image.ndim == 3 else image
    assert cv2.imwrite(str(obj_dir / f"{stem}_Left.png"), img)
    write_mask_png(obj_dir / f"{stem}_Mask.png", mask)
    d = np.zeros(mask.shape, np.uint16) if depth is None else depth
    assert cv2.imwrite(str(obj_dir / f"{stem}_Depth.png"), d)
    data: dict = {"T_world2cam": _flat(T_world_cam)}
    if cam_K is not None:
        data["cam_K"] = _flat(cam_K)
    for inst in instances:
        data[inst["key"]] = {"visibility": inst["visibility"], "mask_id": inst["mask_id"],
                             "T_world2obj": _flat(inst["T_world_obj"])}
    (obj_dir / f"{stem}.json").write_text(json.dumps(data))
    return SyntheticFrameSpec(stem, T_world_cam, instances, cam_K)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture
def robi_fx():
    """The builders above, for test modules (conftest modules are not importable by name)."""
    from types import SimpleNamespace

    return SimpleNamespace(
        look_at=look_at, hemisphere_cameras=hemisphere_cameras, random_poses=random_poses,
        write_mask_png=write_mask_png, write_test_scene=write_test_scene,
        write_synthetic_frame=write_synthetic_frame,
    )


# --------------------------------------------------------------------------- rendered piles


@dataclass
class RenderedPile:
    """A depth-rendered pile: per-instance masks and depths, for label checks."""

    K: np.ndarray
    T_world_cam: np.ndarray
    T_world_obj: np.ndarray  # (M, 4, 4)
    ids: np.ndarray  # (H, W) uint8, mask id m + 1 for instance m, 0 background
    depth: np.ndarray  # (H, W) scene depth mm, 0 = background
    full: np.ndarray  # (M, H, W) bool unoccluded silhouettes
    visibility: np.ndarray  # (M,)
    image: np.ndarray  # (H, W) uint8 shading


def render_pile(mesh, T_world_obj: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray,
                size: tuple[int, int]) -> RenderedPile:
    """Render instance depths with pyrender (offscreen EGL) and compose masks by z-test."""
    np.infty = np.inf  # noqa: NPY201  (pyrender 0.1.45 on NumPy 2)
    import pyrender

    w, h = size
    renderer = pyrender.OffscreenRenderer(w, h)
    try:
        scene = pyrender.Scene()
        # one pyrender.Mesh per node: visibility is a property of the mesh, not the node
        nodes = [scene.add(pyrender.Mesh.from_trimesh(mesh), pose=T) for T in T_world_obj]
        # pixel centres at integers (OpenCV) vs pixel corners (OpenGL): +0.5 on c
        cam = pyrender.IntrinsicsCamera(K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5,
                                        znear=10.0, zfar=5000.0)
        scene.add(cam, pose=T_world_cam @ np.diag([1.0, -1.0, -1.0, 1.0]))
        depths = []
        for node in nodes:
            for other in nodes:
                other.mesh.is_visible = False
            node.mesh.is_visible = True
            depths.append(renderer.render(scene, flags=pyrender.RenderFlags.DEPTH_ONLY).copy())
            node.mesh.is_visible = False
        for node in nodes:
            node.mesh.is_visible = True
    finally:
        renderer.delete()
    d = np.stack(depths)
    d_inf = np.where(d > 0, d, np.inf)
    nearest = d_inf.argmin(axis=0)
    depth = d_inf.min(axis=0)
    fg = np.isfinite(depth)
    ids = np.where(fg, nearest + 1, 0).astype(np.uint8)
    full = d > 0
    vis = np.array([(ids == m + 1).sum() / max(full[m].sum(), 1) for m in range(len(d))])
    depth = np.where(fg, depth, 0.0)
    image = np.where(fg, 255 - np.clip((depth - depth[fg].min()) * 3, 0, 200), 20)
    return RenderedPile(K, T_world_cam, T_world_obj, ids, depth, full, vis,
                        image.astype(np.uint8))


def write_rendered_frame(obj_dir: Path, stem: str, pile: RenderedPile, first_key: int = 2):
    """Write a rendered pile as a synthetic-layout frame (keys Object_<first_key>...)."""
    instances = [
        {"key": f"Object_{first_key + m}", "mask_id": m + 1,
         "visibility": float(pile.visibility[m]), "T_world_obj": pile.T_world_obj[m]}
        for m in range(len(pile.T_world_obj))
    ]
    return write_synthetic_frame(obj_dir, stem, T_world_cam=pile.T_world_cam,
                                 instances=instances, image=pile.image, mask=pile.ids,
                                 cam_K=pile.K,
                                 depth=np.round(pile.depth / 0.03125).astype(np.uint16))


def pile_poses(n: int, rng: np.random.Generator, spread: float = 25.0) -> np.ndarray:
    """(n, 4, 4) random poses in a tight heap around the origin (overlaps occur)."""
    t = rng.uniform(-spread, spread, (n, 3))
    t[:, 2] = np.linspace(0.0, 10.0 * n, n)
    return make_transform(random_rotation(rng, n), t)


@pytest.fixture(scope="session")
def rendered_gear(tmp_path_factory):
    """A synthetic-layout directory of 3 rendered gear piles (keys from Object_2), 320x256."""
    from dkpmv.objects import get_object

    obj = get_object("gear")
    K = get_sensor("ensenso").K(0.25)
    rng = np.random.default_rng(7)
    obj_dir = tmp_path_factory.mktemp("synth") / "Gear_synthetic"
    piles = []
    for f in range(3):
        eye = np.array([rng.uniform(-60, 60), rng.uniform(-60, 60), 320.0])
        T_world_cam = look_at(eye, np.array([0.0, 0.0, 10.0]), up=(0.0, 1.0, 0.0))
        # the look_at target must sit at the principal point-ish; poses around it
        pile = render_pile(obj.mesh, pile_poses(4, rng), K, T_world_cam, (320, 256))
        write_rendered_frame(obj_dir, f"{f:06d}_00", pile)
        piles.append(pile)
    return obj_dir, piles
