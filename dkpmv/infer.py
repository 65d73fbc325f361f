"""Run the pipeline on one multi-view scene and write what a user looks at.

What ``scripts/infer.py scene=<path> checkpoint=<path>`` calls (or ``keypoints=oracle``:
ground-truth keypoints, :mod:`dkpmv.oracle`, no checkpoint; the object then comes from
``object=`` or the scene's folder). Writes into ``out_dir``:
- ``poses.json``: per object T_world_obj (mm), score, supporting views, solver timings;
- ``poses_bop.csv``: BOP format ``scene_id,im_id,obj_id,score,R,t,time`` (one row per
  object and view; im_id = k of the view stem ``view_<k>``; R row-major and t in mm in
  that view's camera frame; time = seconds of the whole scene);
- ``overlay_<stem>.png``: model contours at the estimated poses (green: within
  (5 mm, 10°) of a ground truth, red: not; cyan when the scene has no ground truth);
- ``tracks.png``: every detection's keypoints coloured by its multi-view track.
"""

from __future__ import annotations

import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dkpmv.eval.protocol import DEFAULT_CRITERIA, EvalObject, criterion_errors
from dkpmv.io import atomic_write_json, atomic_write_text, to_container
from dkpmv.paths import PathsConfig
from dkpmv.pipeline import PipelineSchema

__all__ = ["InferConfig", "InferResult", "pose_status", "view_image_id", "bop_rows", "infer_scene",
           "register_configs"]


@dataclass
class InferConfig:
    """Schema of configs/infer.yaml (sensor/detector/matching/solver/keypoints/object are
    their groups' nodes).

    Attributes:
        scene: ``<root>/<Obj>/Scene_<k>`` in the ROBI test layout.
        checkpoint: ``best.pt``, a training run folder, or ``pretrained`` (the shipped
            ``<paths.weights>/<object>.pt``).
        views: None = every view of the scene; else a seeded subset of this size
            (``view_seed``).
        device: "auto" (cuda when present) | "cpu" | "cuda".
        symmetric_fusion: None (auto) | True | False, see :func:`dkpmv.build.sat_symmetries`
            (the old strings "auto"/"true"/"false" still work, with a FutureWarning:
            :func:`dkpmv.build.symmetric_fusion_setting`).
        models_root: retired, an error when set: the meshes are ``paths.models_root``.
        pipeline: :class:`dkpmv.pipeline.PipelineConfig`'s fields (the schema eval_robi uses).
        paths: the ``configs/paths`` node.
    """

    sensor: Any = None
    detector: Any = None
    matching: Any = None
    solver: Any = None
    keypoints: Any = None
    object: Any = None
    scene: str | None = None
    checkpoint: str | None = None
    views: int | None = None
    view_seed: int = 0
    models_root: str | None = None
    device: str = "auto"
    symmetric_fusion: bool | str | None = None
    pipeline: PipelineSchema = field(default_factory=PipelineSchema)
    paths: PathsConfig = field(default_factory=PathsConfig)


def register_configs() -> None:
    """Register :class:`InferConfig` as ``infer_schema`` and the ``keypoints``, ``sensor``,
    ``paths``, ``solver``, ``detector`` and ``matching`` groups' schemas."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.data.sensors import register_configs as register_sensors
    from dkpmv.oracle import register_configs as register_keypoints
    from dkpmv.paths import register_configs as register_paths
    from dkpmv.pose.schemas import register_solver_schemas
    from dkpmv.schemas import register_component_schemas

    ConfigStore.instance().store(name="infer_schema", node=InferConfig)
    register_keypoints()
    register_sensors()
    register_paths()
    register_solver_schemas()
    register_component_schemas()


@dataclass
class InferResult:
    """What :func:`infer_scene` wrote and found (``estimate``: a SceneEstimate)."""

    out_dir: Path
    estimate: object
    files: list[Path]
    status: list[str]


def pose_status(T_est: np.ndarray, T_gt: np.ndarray | None, eval_obj: EvalObject) -> list[str]:
    """Per estimate (E, 4, 4): "correct" when within (5 mm, 10°) of some GT (symmetric
    minimum), "wrong" otherwise, "unknown" when there is no ground truth."""
    if T_gt is None or len(T_gt) == 0:
        return ["unknown"] * len(T_est)
    if len(T_est) == 0:
        return []
    crit = next(c for c in DEFAULT_CRITERIA if c.name == "rt_5_10")
    err = criterion_errors(T_est[:, None], T_gt[None], eval_obj, crit)  # (E, G)
    return ["correct" if e < 1.0 else "wrong" for e in err.min(axis=1)]


def view_image_id(stem: str, default: int) -> int:
    """BOP ``im_id`` of a view: ``k`` of a ROBI stem ``view_<k>`` (else ``default``)."""
    m = re.search(r"(\d+)$", stem)
    return int(m.group(1)) if m else int(default)


def bop_rows(scene_id: int, obj_id: int, T_cam_world: np.ndarray, T_world_obj: np.ndarray,
             scores: np.ndarray, seconds: float, im_ids: Sequence[int] | None = None
             ) -> list[str]:
    """BOP CSV rows (no header) for E world poses seen from V cameras (V, 4, 4).

    ``im_ids``: (V,) image id of each camera (default 0..V-1); with a view subset pass the
    views' own ids (:func:`view_image_id`) so rows name the images they belong to.
    """
    T_cam_world = np.asarray(T_cam_world, dtype=np.float64).reshape(-1, 4, 4)
    ids = list(range(len(T_cam_world))) if im_ids is None else [int(i) for i in im_ids]
    if len(ids) != len(T_cam_world):
        raise ValueError(f"im_ids: expected {len(T_cam_world)} ids (one per view), got {len(ids)}")
    rows = []
    for e, T in enumerate(np.asarray(T_world_obj).reshape(-1, 4, 4)):
        for im_id, T_cw in zip(ids, T_cam_world):
            T_co = T_cw @ T
            R = " ".join(f"{x:.8f}" for x in T_co[:3, :3].reshape(-1))
            t = " ".join(f"{x:.6f}" for x in T_co[:3, 3])
            rows.append(f"{scene_id},{im_id},{obj_id},{scores[e]:.6f},{R},{t},{seconds:.4f}")
    return rows


def _scene_object_name(cfg) -> str:
    """The object of a run without a checkpoint that names it (``keypoints=oracle``,
    ``checkpoint=pretrained``): ``object=`` or the scene's folder name."""
    from dkpmv.objects import resolve_name

    node = cfg.get("object")
    if node is not None:
        return node if isinstance(node, str) else str(node.name)
    folder = Path(str(cfg.scene)).resolve().parent.name
    try:
        return resolve_name(folder)
    except ValueError:
        raise ValueError(f"object: keypoints=oracle / checkpoint=pretrained have no trained "
                         f"checkpoint to name the object and the scene's folder {folder!r} is "
                         "no object name; pass object=<name>") from None


def infer_scene(cfg, out_dir: str | Path, keypoint_source=None) -> InferResult:
    """Estimate every object of ``cfg.scene`` (ROBI test layout) with ``cfg.checkpoint``
    (or the ground-truth oracle with ``keypoints=oracle``, or ``keypoint_source``: a ready
    source used instead of the checkpoint's network, see :func:`dkpmv.build.build_pipeline`).
    """
    from dkpmv.build import (
        PRETRAINED,
        build_pipeline,
        find_checkpoint,
        is_oracle,
        keypoints_label,
        symmetric_fusion_setting,
    )
    from dkpmv.data.robi import read_robi_scene
    from dkpmv.data.robi_files import GT_FILENAME
    from dkpmv.data.sensors import sensor_spec
    from dkpmv.detection.base import DetectionContext
    from dkpmv.paths import check_moved_keys
    from dkpmv.visualize import draw_pose_contours, draw_tracks, write_png

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if not cfg.scene:
        raise ValueError("scene: expected a ROBI-layout scene folder (<root>/<Obj>/Scene_<k>)")
    check_moved_keys(cfg)  # models_root / object.models_root: now paths.models_root
    kp_node = to_container(cfg.get("keypoints"))
    oracle = is_oracle(kp_node)
    ckpt = name = None
    if oracle or cfg.checkpoint == PRETRAINED:
        name = _scene_object_name(cfg)
    if not oracle:
        ckpt = find_checkpoint(name or "", cfg.checkpoint, None, weights=cfg.paths.weights)
        if ckpt is None:
            raise ValueError("checkpoint: expected a trained KeypointNet checkpoint (best.pt "
                             "or a run folder), checkpoint=pretrained for the shipped weights, "
                             "or keypoints=oracle for ground-truth keypoints")
    built = build_pipeline({
        "object": name, "checkpoint": ckpt, "keypoints": kp_node,
        "detector": cfg.detector, "matching": cfg.matching, "pipeline": cfg.pipeline,
        "solvers": {"solver": cfg.solver},
        "symmetric_fusion": symmetric_fusion_setting(cfg.get("symmetric_fusion")),
        "models_root": cfg.paths.models_root, "device": str(cfg.device),
    }, keypoint_source)
    obj, estimator = built.obj, built.estimator
    sensor = sensor_spec(cfg.sensor)
    scene = read_robi_scene(Path(cfg.scene), sensor, require_gt=False)
    if not scene.instances and (cfg.detector.get("name") == "gt" or oracle):
        raise ValueError(
            f"scene {cfg.scene}: no {GT_FILENAME}, so detector=gt / keypoints=oracle have "
            "no ground truth to give; use a real detector and the network (detector=yolo "
            "detector.weights=<best.pt> keypoints=network)"
        )
    if cfg.views and int(cfg.views) < len(scene.views):
        scene = scene.select_views(int(cfg.views), int(cfg.view_seed))
    images = [v.load_image() for v in scene.views]
    has_gt = len(scene.instances) > 0
    context = DetectionContext.from_scene(scene, obj, seed=scene.scene_number,
                                          load_depth=oracle)
    t0 = time.perf_counter()
    obs = estimator.observe(images, scene.K, scene.T_cam_world, context)
    est = estimator.solve(obs)
    seconds = time.perf_counter() - t0

    eval_obj = EvalObject.from_object_model(obj)
    status = pose_status(est.poses, scene.T_world_obj if has_gt else None, eval_obj)
    files: list[Path] = []
    poses_json = {
        "scene": str(scene.scene_dir), "object": obj.name, "obj_id": obj.obj_id,
        "sensor": sensor.name, "views": scene.view_stems,
        "checkpoint": None if ckpt is None else str(ckpt),
        "keypoints": keypoints_label(kp_node), "keypoints_config": kp_node or {"name": "network"},
        "solver": to_container(cfg.solver), "seconds": seconds,
        "timings_ms": est.timings_ms,
        "objects": [
            {"T_world_obj": o.T_world_obj.tolist(), "score": o.score,
             "support": {scene.view_stems[v]: i for v, i in o.support.items()},
             "reprojection_rmse_px": o.estimate.reprojection_rmse_px,
             "solver_timings_ms": o.estimate.timings_ms, "status": st}
            for o, st in zip(est.objects, status)
        ],
    }
    files.append(atomic_write_json(out / "poses.json", poses_json, indent=1))
    header = "scene_id,im_id,obj_id,score,R,t,time"
    rows = bop_rows(scene.scene_number, obj.obj_id, scene.T_cam_world, est.poses, est.scores,
                    seconds, im_ids=[view_image_id(s, v) for v, s in enumerate(scene.view_stems)])
    files.append(atomic_write_text(out / "poses_bop.csv", "\n".join([header, *rows]) + "\n"))
    verts = np.asarray(obj.mesh.vertices)
    faces = np.asarray(obj.mesh.faces)
    for v, view in enumerate(scene.views):
        overlay = draw_pose_contours(images[v], verts, faces, view.K, view.T_cam_world,
                                     est.poses, status)
        path = out / f"overlay_{view.stem}.png"
        write_png(path, overlay)
        files.append(path)
    tracks = draw_tracks(images, [k.keypoints for k in obs.keypoints],
                         [k.visible for k in obs.keypoints], obs.matches.assignment)
    write_png(out / "tracks.png", tracks)
    files.append(out / "tracks.png")
    return InferResult(out_dir=out, estimate=est, files=files, status=status)
