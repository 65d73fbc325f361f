"""Shared builders for the pipeline / evaluation / inference tests.

- :func:`make_scene`: a simulated multi-instance, multi-view scene (cameras on a cap above
  a flat pile of non-overlapping instances), with per-view visibility scores.
- :class:`OracleKeypoints`: a keypoint source (the ``KeypointSource`` protocol of
  :mod:`dkpmv.pipeline`) that returns the projected ground-truth keypoints (+ Gaussian noise)
  of the instance whose projected box best overlaps each query box. Images carry a tag
  (pixel (0, 0) = scene number, (0, 1) = view index) so the oracle knows which camera an
  image came from; an optional object-frame ``pose_error`` makes it a consistently *wrong*
  keypoint source (the solver then recovers ``T_world_obj @ pose_error``).
- :func:`write_robi_scene`: the scene in the exact ROBI test layout (GT_world2obj.json,
  ``<Sensor>/list.txt``, ``LEFT_<stem>.bmp`` / ``RGB_<stem>.bmp`` and JSON Lines views).
- :func:`write_tiny_checkpoint`: a random-init tiny KeypointNet-SAT checkpoint (contract 5).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dkpmv.data.boxes import boxes_from_projection
from dkpmv.data.sensors import get_sensor
from dkpmv.data.synthetic.cameras import look_at as camera_look_at
from dkpmv.geometry.camera import project_points, project_world_points
from dkpmv.geometry.transforms import invert_transform, make_transform, rotation_from_axis_angle


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """T_world_cam (4, 4) of an OpenCV camera at ``eye`` looking at ``target``."""
    return camera_look_at(eye, target, np.asarray(up, float))


@dataclass
class SimScene:
    """A simulated scene.

    Fields: K (V, 3, 3); T_cam_world (V, 4, 4); T_world_obj (G, 4, 4) mm; instance_ids (G,);
    visibility (G, V); image_size (W, H); scene_number (the image tag).
    """

    K: np.ndarray
    T_cam_world: np.ndarray
    T_world_obj: np.ndarray
    instance_ids: np.ndarray
    visibility: np.ndarray
    image_size: tuple[int, int]
    scene_number: int = 1

    @property
    def num_views(self) -> int:
        return len(self.K)

    def images(self, grayscale: bool = True) -> list[np.ndarray]:
        """V tagged images."""
        return [tag_image(self.scene_number, v, self.image_size, grayscale)
                for v in range(self.num_views)]


def make_scene(num_instances: int, num_views: int, rng: np.random.Generator,
               scene_number: int = 1, scale: float = 0.5, distance: float = 420.0,
               spacing: float = 55.0, low_visibility: tuple[int, ...] = ()) -> SimScene:
    """Instances on a jittered grid (``spacing`` mm apart, random rotations), cameras on a cap.

    ``low_visibility``: indices of instances given visibility 0.5 in every view (invalid GTs
    under the 0.75 rule); the others get visibilities in [0.8, 1].
    """
    sensor = get_sensor("ensenso")
    K = sensor.K(scale)
    size = sensor.image_size(scale)
    cols = int(np.ceil(np.sqrt(num_instances)))
    grid = np.array([(i % cols, i // cols) for i in range(num_instances)], float)
    grid = (grid - grid.mean(axis=0)) * spacing
    t = np.concatenate([grid + rng.uniform(-5, 5, grid.shape),
                        rng.uniform(0, 10, (num_instances, 1))], axis=1)
    axes = rng.normal(size=(num_instances, 3))
    angles = rng.uniform(0.2, np.pi, num_instances)
    R = rotation_from_axis_angle(axes / np.linalg.norm(axes, axis=1, keepdims=True)
                                 * angles[:, None])
    T_world_obj = make_transform(R, t)
    az = 2 * np.pi * (np.arange(num_views) / num_views) + rng.uniform(0, 0.3, num_views)
    pol = np.deg2rad(rng.uniform(12, 30, num_views))
    eyes = distance * np.stack([np.sin(pol) * np.cos(az), np.sin(pol) * np.sin(az),
                                np.cos(pol)], axis=1)
    T_world_cam = np.stack([look_at(e, np.zeros(3)) for e in eyes])
    vis = rng.uniform(0.8, 1.0, (num_instances, num_views))
    for g in low_visibility:
        vis[g] = 0.5
    return SimScene(K=np.repeat(K[None], num_views, 0), T_cam_world=invert_transform(T_world_cam),
                    T_world_obj=T_world_obj, instance_ids=np.arange(1, num_instances + 1),
                    visibility=np.round(vis, 4), image_size=size, scene_number=scene_number)


def tag_image(scene_number: int, view: int, size: tuple[int, int], grayscale: bool = True
              ) -> np.ndarray:
    """A mid-grey image whose pixel (0, 0) is the scene number and (0, 1) the view index."""
    w, h = size
    img = np.full((h, w) if grayscale else (h, w, 3), 128, np.uint8)
    img[0, 0] = scene_number
    img[0, 1] = view
    return img


def read_tag(image: np.ndarray) -> tuple[int, int]:
    """(scene number, view index) of a :func:`tag_image` image (after any disk round trip)."""
    img = np.asarray(image)
    px = img[0, :2] if img.ndim == 2 else img[0, :2, 0]
    return int(px[0]), int(px[1])


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU (M, G) of xyxy boxes a (M, 4) and b (G, 4); NaN boxes give 0."""
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=-1)
    area_a = np.prod(a[:, 2:] - a[:, :2], axis=-1)
    area_b = np.prod(b[:, 2:] - b[:, :2], axis=-1)
    iou = inter / (area_a[:, None] + area_b[None] - inter)
    return np.nan_to_num(iou, nan=0.0)


@dataclass
class OraclePrediction:
    """What the oracle returns (the fields the pipeline reads from a KeypointPrediction)."""

    keypoints: np.ndarray  # (M, N, 2)
    visible: np.ndarray  # (M, N)
    confidence: np.ndarray  # (M, N)
    gt_index: np.ndarray  # (M,) which GT instance each box was taken for (-1: none)


class OracleKeypoints:
    """Projected GT keypoints (+ noise) of the GT instance best overlapping each box.

    Args:
        model_points: (N, 3) model keypoints, mm.
        model_vertices: (P, 3) mesh vertices for the instances' projected boxes.
        scenes: scene number -> :class:`SimScene` (the image tags select the scene/view).
        noise_px: std of the Gaussian pixel noise.
        pose_error: (4, 4) object-frame error: keypoints of ``T_world_obj @ pose_error``.
        min_iou: boxes overlapping no GT box this much get random keypoints.
    """

    def __init__(self, model_points, model_vertices, scenes: dict[int, SimScene],
                 noise_px: float = 0.3, seed: int = 0, pose_error: np.ndarray | None = None,
                 min_iou: float = 0.5, object_name: str = "gear") -> None:
        self.model_points = np.asarray(model_points, float)
        self.model_vertices = np.asarray(model_vertices, float)
        self.scenes = scenes
        self.noise_px = float(noise_px)
        self.rng = np.random.default_rng(seed)
        self.pose_error = np.eye(4) if pose_error is None else np.asarray(pose_error, float)
        self.min_iou = min_iou
        self.object_name = object_name
        self.calls = 0

    @property
    def keypoints_3d(self) -> np.ndarray:
        return self.model_points

    def predict(self, image: np.ndarray, boxes: np.ndarray) -> OraclePrediction:
        self.calls += 1
        scene_number, v = read_tag(image)
        s = self.scenes[scene_number]
        boxes = np.asarray(boxes, float).reshape(-1, 4)
        M, N = len(boxes), len(self.model_points)
        gt_boxes = boxes_from_projection(self.model_vertices, s.K[v],
                                         s.T_cam_world[v] @ s.T_world_obj, s.image_size)
        iou = box_iou(boxes, gt_boxes)
        g = np.where(iou.max(axis=1, initial=0.0) >= self.min_iou, iou.argmax(axis=1), -1)
        kp = np.empty((M, N, 2))
        T = s.T_world_obj @ self.pose_error
        for m in range(M):
            if g[m] >= 0:
                x_world = self.model_points @ T[g[m], :3, :3].T + T[g[m], :3, 3]
                uv, _ = project_world_points(x_world, s.K[v:v + 1], s.T_cam_world[v:v + 1])
                kp[m] = uv[0] + self.rng.normal(scale=self.noise_px, size=(N, 2))
            else:
                lo, hi = boxes[m, :2], boxes[m, 2:]
                kp[m] = self.rng.uniform(lo, hi, size=(N, 2))
        return OraclePrediction(kp, np.ones((M, N), bool), np.ones((M, N)), g)


class SatOracle(OracleKeypoints):
    """What a perfectly trained ``sat=true`` network outputs: in each view, the keypoints of
    that view's SAT-canonical pose ``T_cam_obj @ S*_v`` (S*_v chosen per view)."""

    def __init__(self, obj, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.obj = obj

    def canonical(self, T_cam_obj):
        return self.obj.canonical_pose(T_cam_obj).T_canon

    def predict(self, image, boxes):
        from dkpmv.geometry.camera import project_points

        p = super().predict(image, boxes)
        s = self.scenes[read_tag(image)[0]]
        v = read_tag(image)[1]
        for m, g in enumerate(p.gt_index):
            if g >= 0:
                T = self.canonical(s.T_cam_world[v] @ s.T_world_obj[g])
                uv, _ = project_points(s.K[v], self.model_points @ T[:3, :3].T + T[:3, 3])
                p.keypoints[m] = uv + self.rng.normal(scale=self.noise_px, size=uv.shape)
        return p


def pose_error_transform(angle_deg: float = 25.0, shift_mm: float = 20.0) -> np.ndarray:
    """(4, 4) object-frame error: a rotation about the object x axis and a shift."""
    R = rotation_from_axis_angle(np.array([np.deg2rad(angle_deg), 0.0, 0.0]))
    return make_transform(R, np.array([shift_mm, 0.0, 0.0]))


def _flat(T: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(T).reshape(-1)]


def write_robi_scene(root: Path, robi_name: str, scene: SimScene, sensor: str = "ensenso",
                     write_cam_k: bool = True) -> Path:
    """``<root>/<robi_name>/Scene_<k>/`` in the real ROBI test layout (JSON Lines views).

    Images are the scene's tagged images (BMP, lossless); ``cam_K`` is written (DKPMV
    extension for scaled images) unless ``write_cam_k`` is False.
    """
    spec = get_sensor(sensor)
    scene_dir = Path(root) / robi_name / f"Scene_{scene.scene_number}"
    sensor_dir = scene_dir / spec.folder
    image_dir = sensor_dir / spec.image_dir
    image_dir.mkdir(parents=True, exist_ok=True)
    (scene_dir / "GT_world2obj.json").write_text(json.dumps(
        {f"Object_{i}": _flat(T) for i, T in zip(scene.instance_ids, scene.T_world_obj)}))
    stems = [f"view_{2 * v}" for v in range(scene.num_views)]  # not contiguous, like ROBI
    (sensor_dir / "list.txt").write_text("\n".join(stems) + "\n")
    for v, (stem, img) in enumerate(zip(stems, scene.images(spec.grayscale))):
        head = {"cam_pose": _flat(invert_transform(scene.T_cam_world[v]))}
        if write_cam_k:
            head["cam_K"] = _flat(scene.K[v])
        lines = [json.dumps(head)] + [
            json.dumps({f"object_{i}_visibility": float(scene.visibility[g, v])})
            for g, i in enumerate(scene.instance_ids)]
        (image_dir / f"{spec.image_prefix}{stem}.json").write_text("\n".join(lines) + "\n")
        bgr = img if img.ndim == 2 else img[..., ::-1]
        assert cv2.imwrite(str(image_dir / f"{spec.image_prefix}{stem}{spec.image_ext}"), bgr)
    return scene_dir


def tiny_model_config(num_keypoints: int = 16, crop_size: int = 64):
    """A ~80 k-parameter KeypointNet-SAT configuration (fast on CPU)."""
    from dkpmv.models import KeypointNetConfig

    return KeypointNetConfig(
        crop_size=crop_size, levels=4, initial_bits=2, num_keypoints=num_keypoints,
        stem_width=8, widths=[8, 16, 16, 32], blocks=[1, 1, 1, 1], decoder_widths=[16, 16, 16],
        node_dim=32, knn=8, num_heads=4, initial_gnn_layers=1, refine_gnn_layers=1,
        mask_head=False)


def write_tiny_checkpoint(path: Path, object_name: str = "gear", num_keypoints: int = 16,
                          seed: int = 0) -> Path:
    """A random-init tiny checkpoint with the contract-5 keys (via the model's helpers)."""
    import torch

    from dkpmv.models import KeypointNetSAT, model_checkpoint_entries
    from dkpmv.objects import get_object

    torch.manual_seed(seed)
    obj = get_object(object_name)
    model = KeypointNetSAT(tiny_model_config(num_keypoints), obj.keypoints(num_keypoints))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({**model_checkpoint_entries(model, obj.name, {"enlarge": 1.5}), "step": 0}, path)
    return path


def sat_views(obj, scene, model_points, noise_px, rng, sat=True):
    """SAT-labelled keypoints of a simulated pile (matching tests).

    Per view: (G, N, 2) keypoints of every instance labelled with the view's own SAT
    element, (G, N) visibility, (G,) gt ids (shuffled order); and the number of instances
    whose views chose different elements."""
    kps, vis, ids = [], [], []
    chosen = []
    for v in range(scene.num_views):
        T = scene.T_cam_world[v] @ scene.T_world_obj  # (G, 4, 4)
        Tc = obj.canonical_pose(T).T_canon if sat else T
        chosen.append(np.linalg.inv(T) @ Tc)
        x = np.einsum("gij,nj->gni", Tc[:, :3, :3], model_points) + Tc[:, None, :3, 3]
        uv, _ = project_points(scene.K[v], x.reshape(-1, 3))
        noise = rng.normal(scale=noise_px, size=(len(T), len(model_points), 2))
        uv = uv.reshape(len(T), -1, 2) + noise
        order = rng.permutation(len(T))
        kps.append(uv[order])
        vis.append(np.ones(uv.shape[:2], bool)[order])
        ids.append(scene.instance_ids[order])
    S = np.stack(chosen, axis=1)  # (G, V, 4, 4)
    differ = int(np.sum([not np.allclose(s, s[0], atol=1e-6) for s in S]))
    return kps, vis, ids, differ
