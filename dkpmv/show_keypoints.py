"""Pictures of what the network does (the paper's Figs. 3, 7, 8): predicted keypoints beside
their labels, error-coloured, for a grid of test crops and several checkpoints side by side.
What ``scripts/show_keypoints.py`` calls:

    python scripts/show_keypoints.py object=gear \
        'checkpoints=[pretrained,outputs/train/gear/<run>]' 'labels=[shipped,my run]' num_crops=16

Rows are test crops (ground-truth boxes of the embedded synthetic test scenes, chosen with a
seeded RNG, instances with visibility >= ``min_visibility`` first), columns are checkpoints
(the same instances for every checkpoint, each in its own network input crop). A label is
the projection of a model keypoint under the ground-truth pose, for the symmetry element
that fits the detection best (:func:`dkpmv.eval.keypoint_error.detection_keypoint_errors`);
the colour scale is :data:`dkpmv.visualize.ERROR_BOUNDS_CELLS` (grid cells). Writes the PNG
atomically to ``out`` and prints it with a table of the median / p90 error per checkpoint.
configs/show_keypoints.yaml documents the overrides; the schema is
:class:`ShowKeypointsConfig`.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import DictConfig

from dkpmv.data.sensors import SensorSpec
from dkpmv.io import to_container
from dkpmv.paths import PathsConfig

log = logging.getLogger(__name__)


@dataclass
class ShowKeypointsConfig:
    """Schema of configs/show_keypoints.yaml.

    Attributes:
        object: the object's ``configs/object`` node, or its short name.
        sensor: the ``configs/sensor`` node, or a sensor name (``ensenso``, ``realsense``).
        checkpoints: what :func:`dkpmv.build.find_checkpoint` resolves: ``pretrained``
            (weights/<object>.pt), a training run folder, or a ``.pt`` file. One column each.
        labels: a column title per checkpoint; empty: derived from ``checkpoints``.
        num_crops: rows of the grid (test crops).
        seed: seed of the crop choice.
        min_visibility: instances at least this visible in the view are preferred (ROBI's
            valid-GT rule, 0.75); less visible ones only fill up when there are too few.
        data_root: root of the ROBI test layout ``<root>/<RobiName>/Scene_<k>/`` (the
            schema default: ``<paths.data_root>/synthetic``).
        max_scenes: use only the first this many scenes (None: all).
        panel_px: panels are drawn at the smallest integer zoom of the crop that reaches
            this many pixels.
        device: torch device of the networks; ``auto``: CUDA when available.
        out: the PNG written; None: ``<paths.outputs_root>/show_keypoints/<object>/keypoints.png``.
        paths: the ``configs/paths`` node (:class:`dkpmv.paths.PathsConfig`): the meshes
            are ``paths.models_root``, ``pretrained`` is ``<paths.weights>/<object>.pt``.
    """

    object: Any = "gear"
    sensor: Any = "ensenso"
    checkpoints: list[str] = field(default_factory=lambda: ["pretrained"])
    labels: list[str] = field(default_factory=list)
    num_crops: int = 16
    seed: int = 0
    min_visibility: float = 0.75
    data_root: str = "${paths.data_root}/synthetic"
    max_scenes: int | None = None
    panel_px: int = 256
    device: str = "auto"
    out: str | None = None
    paths: PathsConfig = field(default_factory=PathsConfig)




@dataclass
class ShownCrop:
    """One ground-truth detection of a test view.

    Attributes:
        scene: the ``Scene_<k>`` folder name. view: the view's stem. view_index: its index.
        instance_id: ``Object_<id>`` of the instance. visibility: its visibility in the view
            (NaN: unknown).
        image: (H, W) or (H, W, 3) uint8 image of the view (shared by its crops).
        box: (4,) xyxy image pixels of the ground-truth detector's box.
        K: (3, 3) intrinsics. T_cam_obj: (4, 4) ground-truth pose in the camera, mm.
    """

    scene: str
    view: str
    view_index: int
    instance_id: int
    visibility: float
    image: np.ndarray = field(repr=False)
    box: np.ndarray
    K: np.ndarray = field(repr=False)
    T_cam_obj: np.ndarray = field(repr=False)

    @property
    def title(self) -> str:
        """Row title, e.g. ``Scene_3 view_5 #7 vis 0.92``."""
        return f"{self.scene} {self.view} #{self.instance_id} vis {self.visibility:.2f}"


@dataclass
class CheckpointKeypoints:
    """One checkpoint's predictions on the crops and their symmetry-aware errors.

    Attributes:
        label: the column title. checkpoint: the resolved file.
        errors_px: (R, N) image-pixel errors (NaN: not scored, prediction not visible).
        errors_cells: (R, N) the same in grid cells of the network's input crop.
        element: (R,) chosen symmetry element per crop.
        panels: R drawn panels (h, w, 3) uint8.
    """

    label: str
    checkpoint: str
    errors_px: np.ndarray = field(repr=False)
    errors_cells: np.ndarray = field(repr=False)
    element: np.ndarray = field(repr=False)
    panels: list[np.ndarray] = field(repr=False)

    def summary(self) -> dict[str, float]:
        """Median and p90 (image px), median (cells) and count of the scored errors."""
        px = self.errors_px[np.isfinite(self.errors_px)]
        cells = self.errors_cells[np.isfinite(self.errors_cells)]
        if px.size == 0:
            nan = float("nan")
            return {"median_px": nan, "p90_px": nan, "median_cells": nan, "count": 0.0}
        return {"median_px": float(np.median(px)), "p90_px": float(np.percentile(px, 90)),
                "median_cells": float(np.median(cells)), "count": float(px.size)}


@dataclass
class ShowKeypointsResult:
    """What :func:`show_keypoints` made.

    Attributes:
        path: the PNG. crops: the R rows. checkpoints: the C columns.
        panel_origins: (R, C, 2) int (y, x) of each panel's top-left pixel in the PNG.
        image_shape: (H, W, 3) of the PNG.
    """

    path: Path
    crops: list[ShownCrop]
    checkpoints: list[CheckpointKeypoints]
    panel_origins: np.ndarray
    image_shape: tuple[int, ...]

    def table(self) -> str:
        """Plain-text table: per checkpoint the median / p90 error (image px and cells)."""
        width = max([len(c.label) for c in self.checkpoints] + [10])
        lines = [f"{'checkpoint':<{width}}  keypoints  median px  p90 px  median cells  file"]
        for c in self.checkpoints:
            s = c.summary()
            lines.append(f"{c.label:<{width}}  {int(s['count']):>9}  {s['median_px']:>9.2f}  "
                         f"{s['p90_px']:>6.2f}  {s['median_cells']:>12.2f}  {c.checkpoint}")
        return "\n".join(lines)


# ------------------------------------------------------------------ configuration
def _object_model(node: Any, models_root: str | None):
    """The :class:`~dkpmv.objects.catalog.ObjectModel` of an ``object`` node or name, with
    the meshes of ``models_root`` (None: procedural)."""
    from dkpmv.objects import get_object
    from dkpmv.objects.config import object_config

    if isinstance(node, str):
        try:
            return get_object(node, models_root)
        except ValueError as err:
            raise ValueError(f"object: {err}") from err
    return get_object(object_config(node).name, models_root)


def _sensor(node: Any) -> SensorSpec:
    """The :class:`SensorSpec` of a ``configs/sensor`` node (overrides such as
    ``sensor.cx=...`` applied: they give the intrinsics of views without ``cam_K``) or of
    a sensor name."""
    from dkpmv.data.sensors import sensor_spec

    if not node:
        raise ValueError(f"sensor: expected a sensor name or configs/sensor node, got {node!r}")
    return sensor_spec(node)


def _default_label(checkpoint: str) -> str:
    """``pretrained``, a run folder's name, or ``<run>/<file>.pt``."""
    p = Path(checkpoint)
    return p.name if p.suffix != ".pt" else f"{p.parent.name}/{p.name}"


def column_labels(cfg: ShowKeypointsConfig) -> list[str]:
    """The column titles, checked against ``checkpoints``."""
    if not cfg.checkpoints:
        raise ValueError("checkpoints: expected at least one checkpoint (e.g. [pretrained])")
    if cfg.labels and len(cfg.labels) != len(cfg.checkpoints):
        raise ValueError(f"labels: expected {len(cfg.checkpoints)} entries (one per "
                         f"checkpoint), got {len(cfg.labels)}")
    return [str(x) for x in cfg.labels] or [_default_label(str(c)) for c in cfg.checkpoints]


def _check_numbers(cfg: ShowKeypointsConfig) -> None:
    if cfg.num_crops < 1:
        raise ValueError(f"num_crops: expected >= 1, got {cfg.num_crops}")
    if cfg.panel_px < 1:
        raise ValueError(f"panel_px: expected >= 1, got {cfg.panel_px}")
    if not 0.0 <= cfg.min_visibility <= 1.0:
        raise ValueError(f"min_visibility: expected in [0, 1], got {cfg.min_visibility}")
    if cfg.max_scenes is not None and cfg.max_scenes < 1:
        raise ValueError(f"max_scenes: expected >= 1 or null, got {cfg.max_scenes}")


# ------------------------------------------------------------------ test crops
def _scene_dirs(obj, data_root: str, sensor: SensorSpec, max_scenes: int | None) -> list[Path]:
    from dkpmv.data.robi import list_robi_scenes
    from dkpmv.data.robi_files import RobiFormatError

    try:
        scenes = list_robi_scenes(Path(data_root), obj.robi_name, sensor)
    except RobiFormatError:
        scenes = []
    if not scenes:
        raise ValueError(
            f"data_root: no {sensor.name} test scenes of {obj.name} under {data_root} "
            f"(expected {data_root}/{obj.robi_name}/Scene_<k>/ with a {sensor.name} list.txt; "
            f"render them with `python scripts/render_synthetic.py object={obj.name} "
            f"split=test num_scenes=10 views=8 sensor={sensor.name}`)")
    return scenes[:max_scenes] if max_scenes else scenes


def _scene_detections(scene_dir: Path, obj, sensor: SensorSpec) -> list[ShownCrop]:
    """Every ground-truth detection (with an instance id) of one scene's views."""
    from dkpmv.data.robi import read_robi_scene
    from dkpmv.detection.base import DetectionContext
    from dkpmv.detection.gt import GtDetector

    scene = read_robi_scene(scene_dir, sensor)
    images = [v.load_image() for v in scene.views]
    context = DetectionContext.from_scene(scene, obj, seed=scene.scene_number)
    row = {int(i): g for g, i in enumerate(np.asarray(context.instance_ids).reshape(-1))}
    out = []
    for v, dets in enumerate(GtDetector().detect(images, context)):
        for d in dets:
            if d.gt_instance_id is None or int(d.gt_instance_id) not in row:
                continue
            g = row[int(d.gt_instance_id)]
            vis = np.nan if context.visibility is None else float(context.visibility[g, v])
            out.append(ShownCrop(
                scene=scene_dir.name, view=scene.views[v].stem, view_index=v,
                instance_id=int(d.gt_instance_id), visibility=vis, image=images[v],
                box=np.asarray(d.box_xyxy, np.float64), K=np.asarray(scene.K[v], np.float64),
                T_cam_obj=scene.T_cam_world[v] @ scene.T_world_obj[g]))
    return out


def choose_crops(visibility: np.ndarray, num: int, min_visibility: float,
                 rng: np.random.Generator) -> np.ndarray:
    """Indices (<= num,) of the chosen candidates, ascending.

    Candidates with visibility >= ``min_visibility`` come first in a random order, then the
    others (NaN visibility included) in a random order; the first ``num`` are kept.
    """
    vis = np.asarray(visibility, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        good = vis >= min_visibility
    order = np.concatenate([rng.permutation(np.flatnonzero(good)),
                            rng.permutation(np.flatnonzero(~good))]).astype(np.int64)
    return np.sort(order[:num])


def collect_test_crops(cfg: ShowKeypointsConfig, obj) -> list[ShownCrop]:
    """``num_crops`` ground-truth detections of the test scenes (fewer when there are not
    that many), chosen by :func:`choose_crops` with ``np.random.default_rng(seed)``."""
    sensor = _sensor(cfg.sensor)
    candidates: list[ShownCrop] = []
    for scene_dir in _scene_dirs(obj, cfg.data_root, sensor, cfg.max_scenes):
        candidates.extend(_scene_detections(scene_dir, obj, sensor))
    if not candidates:
        raise ValueError(f"data_root: the {sensor.name} test scenes of {obj.name} under "
                         f"{cfg.data_root} have no ground-truth detections")
    keep = choose_crops(np.array([c.visibility for c in candidates]), cfg.num_crops,
                        cfg.min_visibility, np.random.default_rng(cfg.seed))
    if len(keep) < cfg.num_crops:
        log.warning("num_crops=%d: only %d test crops exist", cfg.num_crops, len(keep))
    return [candidates[i] for i in keep]


# ------------------------------------------------------------------ checkpoints
def load_predictor(obj, checkpoint: str, index: int, device: str, weights: str | None = None):
    """The :class:`dkpmv.models.KeypointPredictor` of ``checkpoints[index]`` (``pretrained``:
    ``<weights>/<object>.pt``, None = the default weights folder)."""
    from dkpmv.build import find_checkpoint
    from dkpmv.models import KeypointPredictor

    path = find_checkpoint(obj.name, str(checkpoint), None, weights=weights)
    if path is None:
        raise ValueError(f"checkpoints[{index}]: expected a checkpoint, got {checkpoint!r}")
    predictor = KeypointPredictor.from_checkpoint(path, device=None if device == "auto"
                                                  else device)
    if predictor.object_name != obj.name:
        raise ValueError(f"checkpoints[{index}]={checkpoint!r}: trained for object "
                         f"{predictor.object_name!r}, not object={obj.name!r}")
    return predictor, Path(path)


def cell_px(predictor) -> float:
    """The network's grid cell in crop pixels, S / 2^L."""
    config = predictor.model.config
    return config.crop_size / 2**config.levels


def _predict(predictor, crops: list[ShownCrop]) -> tuple[np.ndarray, np.ndarray]:
    """(R, N, 2) image-pixel keypoints and (R, N) visibility, one forward pass per view."""
    kp: list[np.ndarray | None] = [None] * len(crops)
    vis: list[np.ndarray | None] = [None] * len(crops)
    groups: dict[tuple[str, int], list[int]] = {}
    for r, c in enumerate(crops):
        groups.setdefault((c.scene, c.view_index), []).append(r)
    for rows in groups.values():
        pred = predictor.predict(crops[rows[0]].image, np.stack([crops[r].box for r in rows]))
        for k, r in enumerate(rows):
            kp[r] = np.asarray(pred.keypoints[k], np.float64)
            vis[r] = np.asarray(pred.visible[k], bool)
    return np.stack(kp), np.stack(vis)


def score_checkpoint(predictor, label: str, checkpoint: str, crops: list[ShownCrop],
                     symmetries: np.ndarray | None, panel_px: int) -> CheckpointKeypoints:
    """Predict on the crops, score them against the symmetry-aware labels, draw the panels."""
    from dkpmv.data.image_ops import extract_crop
    from dkpmv.eval.keypoint_error import detection_keypoint_errors
    from dkpmv.visualize import draw_keypoint_errors

    kp, vis = _predict(predictor, crops)
    res = detection_keypoint_errors(kp, vis, np.stack([c.T_cam_obj for c in crops]),
                                    np.stack([c.K for c in crops]), predictor.keypoints_3d,
                                    symmetries)
    windows = predictor.windows_for_boxes(np.stack([c.box for c in crops]))
    cell = cell_px(predictor)
    scale = np.array([w.scale for w in windows])[:, None]  # crop px per image px
    zoom = max(1, math.ceil(panel_px / windows[0].size))
    panels = []
    for c, w, labels, pred, v in zip(crops, windows, res.labels, kp, vis):
        t, q = w.image_to_crop(labels), w.image_to_crop(pred)
        panels.append(draw_keypoint_errors(extract_crop(c.image, w), t, q,
                                           np.all(np.isfinite(t), axis=-1), v, cell, zoom))
    return CheckpointKeypoints(label=label, checkpoint=checkpoint, errors_px=res.errors,
                               errors_cells=res.errors * scale / cell, element=res.element,
                               panels=panels)


def _column_title(c: CheckpointKeypoints) -> str:
    s = c.summary()
    if not s["count"]:
        return f"{c.label}\nno visible keypoints"
    return f"{c.label}\nmedian {s['median_cells']:.2f} cells ({s['median_px']:.1f} image px)"


# ------------------------------------------------------------------ entry point
def show_keypoints(cfg: ShowKeypointsConfig, load=None) -> ShowKeypointsResult:
    """Draw the grid of ``cfg`` and write it to ``cfg.out`` (temp file + rename).

    ``load(obj, checkpoint, index, device) -> (predictor, path)`` loads one column's
    network (default :func:`load_predictor` with ``paths.weights``; tests inject stand-ins
    here).
    """
    if load is None:
        load = functools.partial(load_predictor, weights=cfg.paths.weights)
    from dkpmv.visualize import draw_keypoint_grid, write_png

    labels = column_labels(cfg)
    _check_numbers(cfg)
    obj = _object_model(cfg.object, cfg.paths.models_root)
    symmetries = obj.symmetry_transforms() if obj.symmetric else None
    loaded = [load(obj, ckpt, i, cfg.device) for i, ckpt in enumerate(cfg.checkpoints)]
    crops = collect_test_crops(cfg, obj)
    columns = [score_checkpoint(p, label, str(path), crops, symmetries, cfg.panel_px)
               for (p, path), label in zip(loaded, labels)]
    grid, origins = draw_keypoint_grid(
        [[col.panels[r] for col in columns] for r in range(len(crops))],
        [_column_title(col) for col in columns], [c.title for c in crops])
    out = (Path(cfg.out) if cfg.out
           else Path(cfg.paths.outputs_root) / "show_keypoints" / obj.name / "keypoints.png")
    write_png(out, grid)
    return ShowKeypointsResult(path=out, crops=crops, checkpoints=columns,
                               panel_origins=origins, image_shape=grid.shape)


def config_from_node(node: DictConfig | dict) -> ShowKeypointsConfig:
    """The typed config of a composed ``show_keypoints`` node (interpolations resolved; the
    retired ``object.models_root`` raises naming ``paths.models_root``)."""
    from dkpmv.paths import app_config, check_moved_keys

    check_moved_keys(node)
    return app_config(ShowKeypointsConfig, to_container(node))


def register_configs() -> None:
    """Register the schema of configs/show_keypoints.yaml (``show_keypoints_schema``) and the
    ``sensor`` and ``paths`` groups' schemas."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.data.sensors import register_configs as register_sensors
    from dkpmv.paths import register_configs as register_paths

    ConfigStore.instance().store(name="show_keypoints_schema", node=ShowKeypointsConfig)
    register_sensors()
    register_paths()
