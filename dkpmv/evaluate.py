"""ROBI-protocol evaluation of the multi-view pipeline: what ``scripts/eval_robi.py`` runs.

For every object (or one), every scene of the test set (real ROBI at ``data.robi_root``
when it exists, else the embedded synthetic test set, rendered on first use), the chosen
V views (``views``, seeded rule of :meth:`dkpmv.data.robi.RobiScene.select_views`):

1. detector -> keypoint source -> multi-view matching, once per scene; the keypoint source
   (``keypoints=network|oracle``, configs/keypoints) is the trained checkpoint or the
   ground-truth oracle of :mod:`dkpmv.oracle` (no checkpoint: every object is evaluated);
2. every configured solver on the same tracks (ours, ours w/o NO, Min3P +/- NO, PnP fusion);
3. the protocol of :mod:`dkpmv.eval.protocol`: valid GT (visibility > 0.75), greedy
   matching by score, recall of ADD / (5 mm, 10°) / (2 mm, 3°) with the symmetric minimum.

Outputs under the run dir: ``results_<solver>.{md,json,csv}`` (objects x metrics + ALL,
the paper's Table I/II shape), ``solvers.{md,json,csv}`` (ALL row of each solver, Table V
shape), ``scenes.json`` (per-scene records: chosen views, poses, timings per stage,
matching precision/recall) and a TensorBoard summary. Scenes run in worker processes and
can be sharded (``shard``/``num_shards``) across machines.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dkpmv.eval.keypoint_error import keypoint_error_summary, symmetric_keypoint_errors
from dkpmv.eval.protocol import (
    DEFAULT_CRITERIA,
    EvalObject,
    RecallAccumulator,
    SceneResult,
    evaluate_scene,
    valid_gt_mask,
    visibility_matrix,
)
from dkpmv.eval.tables import ResultTable, atomic_write_text, table_from_accumulator
from dkpmv.pipeline import PipelineSchema

log = logging.getLogger(__name__)

__all__ = [
    "EvalJob",
    "SceneRecord",
    "EvalReport",
    "PRETRAINED",
    "find_checkpoint",
    "is_pretrained_path",
    "is_oracle",
    "keypoints_label",
    "build_keypoint_source",
    "resolve_test_root",
    "detection_context",
    "evaluate_scene_job",
    "evaluate",
]


# --------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class EvalJob:
    """One (object, scene) unit of work; picklable so worker processes can run it.

    Fields:
        object_name: short object name. scene_dir: the ROBI-layout scene folder.
        sensor: sensor name. views: V views evaluated. view_seed: seed of the view rule.
        checkpoint: keypoint-network checkpoint (None with the oracle).
        solvers: solver names (table rows).
        solver_configs: solver name -> plain dict of its ``configs/solver`` node
            (instantiated in the worker); a name without one uses
            ``dkpmv.pose.make_solver(name)`` (the dataclass defaults).
        detector, matching, pipeline: plain dicts of the Hydra configs (instantiated in
            the worker). protocol: {visibility_threshold, visibility_aggregation, add_mode}.
        models_root: real meshes (None = procedural). device: "auto" | "cpu" | "cuda".
        symmetric_fusion: "auto" | "true" | "false", see :func:`sat_symmetries`.
        keypoints: plain dict of the ``configs/keypoints`` node (``name`` network|oracle).
    """

    object_name: str
    scene_dir: str
    sensor: str
    views: int
    view_seed: int
    checkpoint: str | None
    solvers: tuple[str, ...]
    detector: dict
    matching: dict
    pipeline: dict
    protocol: dict
    models_root: str | None = None
    device: str = "auto"
    solver_configs: dict = field(default_factory=dict)
    symmetric_fusion: str = "false"
    keypoints: dict = field(default_factory=lambda: {"name": "network"})


@dataclass
class SceneRecord:
    """What one scene contributed.

    Fields:
        object_name, scene_dir, view_stems: which scene and views.
        results: solver -> :class:`SceneResult` (per-criterion correct counts, matches).
        poses: solver -> (E, 4, 4) estimated T_world_obj; scores: solver -> (E,).
        timings_ms: {"detection", "keypoints", "matching"} plus "solver/<name>", ms.
        matching: matching precision/recall against the detector's ground-truth ids
            (None when the detector gives none).
        n_detections: per view.
        detection: the scene's :class:`dkpmv.eval.detection_metrics.DetectionAccumulator`
            (None without ground truth).
        keypoint_errors: (E,) symmetry-aware image errors (px) of the keypoints of the
            detections with a ground-truth instance (:mod:`dkpmv.eval.keypoint_error`;
            None when the detector gives no ids). Not written to ``scenes.json``.
    """

    object_name: str
    scene_dir: str
    view_stems: list[str]
    results: dict[str, SceneResult]
    poses: dict[str, np.ndarray]
    scores: dict[str, np.ndarray]
    timings_ms: dict[str, float]
    matching: dict[str, float] | None
    n_detections: list[int]
    keypoint_errors: np.ndarray | None = None
    detection: Any = None

    def to_json(self) -> dict:
        return {
            "object": self.object_name,
            "scene": self.scene_dir,
            "views": self.view_stems,
            "n_detections": self.n_detections,
            "timings_ms": self.timings_ms,
            "matching": self.matching,
            "keypoint_error_px": (None if self.keypoint_errors is None
                                  else keypoint_error_summary(self.keypoint_errors)),
            "detection": (None if self.detection is None
                          else self.detection.summary().scalars()),
            "solvers": {
                s: {
                    "n_gt": r.n_gt,
                    "n_valid": r.n_valid,
                    "n_estimates": r.n_estimates,
                    "correct": r.correct,
                    "T_world_obj": self.poses[s].tolist(),
                    "scores": self.scores[s].tolist(),
                }
                for s, r in self.results.items()
            },
        }


@dataclass
class EvalReport:
    """All tables of a run and where they were written.

    Fields:
        tables: solver -> objects x metrics :class:`ResultTable` (recall %).
        solver_table: solvers x metrics (ALL row of each), the Table V shape.
        records: per-scene :class:`SceneRecord`.
        out_dir: where the files are. data_source: "robi" or "synthetic".
    """

    tables: dict[str, ResultTable]
    solver_table: ResultTable
    records: list[SceneRecord] = field(default_factory=list)
    out_dir: Path | None = None
    data_source: str = ""


# ------------------------------------------------------------------- resolving inputs
PRETRAINED = "pretrained"  #: ``checkpoint=pretrained``: the shipped weights (dkpmv.models.zoo)


def find_checkpoint(object_name: str, checkpoint: str | None, search_root: str | None,
                    pretrained_fallback: bool = False) -> Path | None:
    """The keypoint-network checkpoint for ``object_name``.

    ``checkpoint`` is used as given (a file, or a folder holding ``best.pt``/``last.pt``);
    ``"pretrained"`` is the object's shipped weights (``weights/<object>.pt``, verified
    against the manifest); otherwise the newest ``<search_root>/<object>/*/best.pt`` (the
    layout ``scripts/train.py`` writes) is taken, and without one the shipped weights when
    ``pretrained_fallback``. Returns None when there is none.
    """
    from dkpmv.models.zoo import available_pretrained, pretrained_checkpoint

    if checkpoint == PRETRAINED:
        return pretrained_checkpoint(object_name)
    if checkpoint:
        p = Path(checkpoint)
        if p.is_dir():
            for name in ("best.pt", "last.pt"):
                if (p / name).is_file():
                    return p / name
            raise FileNotFoundError(f"checkpoint: no best.pt or last.pt in folder {p}")
        if not p.is_file():
            raise FileNotFoundError(f"checkpoint: no such file {p}")
        return p
    if search_root:
        root = Path(search_root) / object_name
        found = sorted(root.glob("*/best.pt"), key=lambda q: q.stat().st_mtime)
        if found:
            return found[-1]
    if pretrained_fallback and object_name in available_pretrained():
        return pretrained_checkpoint(object_name)
    return None


def is_pretrained_path(path: str | Path | None) -> bool:
    """Whether ``path`` is a file of the shipped weights folder."""
    from dkpmv.models.zoo import weights_dir

    if path is None:
        return False
    return Path(path).resolve().parent == weights_dir().resolve()


def resolve_test_root(robi_root: str | None, synthetic_root: str) -> tuple[Path, str]:
    """(root, "robi") when a real ROBI copy is configured and present, else the synthetic."""
    if robi_root and Path(robi_root).is_dir():
        return Path(robi_root), "robi"
    if robi_root:
        log.warning("data.robi_root=%s does not exist: using the synthetic test set at %s",
                    robi_root, synthetic_root)
    return Path(synthetic_root), "synthetic"


def detection_context(scene, obj, seed: int, load_depth: bool = False):
    """A :class:`DetectionContext` of a :class:`RobiScene` (GT for simulated detectors and
    the keypoint oracle); with ``load_depth`` the views' depth images (mm, None where a
    view has none) go to ``extra["depths"]`` (the oracle's self-occlusion test)."""
    from dkpmv.detection.base import DetectionContext

    ids = np.array([inst.instance_id for inst in scene.instances], dtype=np.int64)
    masks = [v.load_mask() for v in scene.views]
    extra = {"depths": [v.load_depth() for v in scene.views]} if load_depth else {}
    return DetectionContext(
        class_id=obj.obj_id - 1,
        K=scene.K,
        T_cam_world=scene.T_cam_world,
        T_world_obj=scene.T_world_obj,
        instance_ids=ids,
        masks=masks if any(m is not None for m in masks) else None,
        visibility=visibility_matrix([v.visibility for v in scene.views], ids),
        model_vertices=np.asarray(obj.mesh.vertices, dtype=np.float64),
        seed=seed,
        extra=extra,
    )


# ------------------------------------------------------------------ keypoint sources
def is_oracle(keypoints_node) -> bool:
    """Whether a ``configs/keypoints`` node (or dict, None = network) is the oracle."""
    return keypoints_node is not None and str(keypoints_node.get("name", "network")) == "oracle"


def _oracle_config(keypoints_node):
    from dkpmv.oracle import OracleConfig

    return OracleConfig.from_node(keypoints_node)


def keypoints_label(keypoints_node) -> str:
    """``network`` or the oracle's short description (``oracle σ1px``) for table titles."""
    return _oracle_config(keypoints_node).label if is_oracle(keypoints_node) else "network"


def build_keypoint_source(keypoints_node, obj, checkpoint: str | None, device: str = "auto"):
    """The keypoint source of a ``configs/keypoints`` node and whether its labels are SAT.

    Returns ``(source, sat)``: the :class:`dkpmv.oracle.OracleKeypointSource` (``sat`` =
    the object is symmetric and ``oracle.sat``) or the checkpoint's
    :class:`dkpmv.models.KeypointPredictor` (``sat`` None: read from the checkpoint by
    :func:`sat_symmetries`); both have ``keypoints_3d`` and ``object_name``.
    """
    if is_oracle(keypoints_node):
        from dkpmv.oracle import OracleKeypointSource

        source = OracleKeypointSource(obj, _oracle_config(keypoints_node))
        return source, source.sat
    name = "network" if keypoints_node is None else str(keypoints_node.get("name", "network"))
    if name != "network":
        raise ValueError(f"keypoints: expected 'network' or 'oracle', got {name!r}")
    if not checkpoint:
        raise ValueError("checkpoint: keypoints=network needs a trained KeypointNet "
                         "checkpoint (or use keypoints=oracle)")
    from dkpmv.models import KeypointPredictor

    predictor = KeypointPredictor.from_checkpoint(
        checkpoint, device=None if device == "auto" else device)
    if predictor.object_name != obj.name:
        raise ValueError(
            f"checkpoint {checkpoint}: trained for object {predictor.object_name!r}, "
            f"evaluated on {obj.name!r}"
        )
    return predictor, None


# ------------------------------------------------------------------ per-scene worker
_ESTIMATORS: dict[tuple, Any] = {}


def build_estimator(job: EvalJob):
    """The pipeline for a job's object and checkpoint (cached per process)."""
    key = (job.object_name, job.checkpoint, json.dumps([job.detector, job.matching,
                                                        job.pipeline, job.solver_configs,
                                                        job.symmetric_fusion, job.keypoints],
                                                       sort_keys=True))
    if key in _ESTIMATORS:
        return _ESTIMATORS[key]
    from hydra.utils import instantiate

    from dkpmv.objects import get_object
    from dkpmv.pipeline import MultiViewPoseEstimator, PipelineConfig
    from dkpmv.pose import make_solver

    obj = get_object(job.object_name, models_root=job.models_root)
    source, sat = build_keypoint_source(job.keypoints, obj, job.checkpoint, job.device)
    solvers = {
        name: make_solver(instantiate(job.solver_configs[name]) if name in job.solver_configs
                          else name)
        for name in job.solvers
    }
    estimator = MultiViewPoseEstimator(
        detector=instantiate(job.detector),
        keypoints=source,
        matcher=instantiate(job.matching),
        model_points=source.keypoints_3d,
        solver=solvers[job.solvers[0]],
        class_id=obj.obj_id - 1,
        config=PipelineConfig(**job.pipeline),
        symmetries=sat_symmetries(obj, job.checkpoint, job.symmetric_fusion, sat=sat),
    )
    eval_obj = EvalObject.from_object_model(obj, add_mode=job.protocol["add_mode"])
    _ESTIMATORS[key] = (obj, estimator, solvers, eval_obj)
    return _ESTIMATORS[key]


FUSION_MODES = ("auto", "true", "false")


def sat_symmetries(obj, checkpoint: str | None, mode: str, sat: bool | None = None
                   ) -> np.ndarray | None:
    """The object's symmetry group (M, 4, 4) for the solvers' per-view symmetry resolution,
    or None.

    A network trained with SAT labels predicts, in each view, the keypoints of that view's
    canonical pose, so the views of one object may label different symmetry elements; the
    solvers then resolve the element per view (``estimate(..., symmetries=G)``).
    ``mode``: ``auto`` = the object is symmetric and its keypoints are SAT labels (``sat``
    when the source says so, as the oracle does; else the checkpoint's ``crop_config``);
    ``true`` = the object is symmetric; ``false`` = never.
    """
    m = str(mode).lower()
    if m not in FUSION_MODES:
        raise ValueError(f"symmetric_fusion: expected one of {FUSION_MODES}, got {mode!r}")
    if m == "false" or not obj.symmetric:
        return None
    if m == "auto" and sat is not None:
        return obj.symmetry_transforms() if sat else None
    if m == "auto":
        from dkpmv.models import load_checkpoint

        if not bool(dict(load_checkpoint(checkpoint)["crop_config"]).get("sat", False)):
            return None
    return obj.symmetry_transforms()


def _gt_ids_of_detections(detections) -> list[np.ndarray] | None:
    ids = [np.array([-1 if d.gt_instance_id is None else d.gt_instance_id for d in dets],
                    dtype=np.int64) for dets in detections]
    if all(len(i) == 0 or np.all(i < 0) for i in ids):
        return None
    return ids


def evaluate_scene_job(job: EvalJob) -> SceneRecord:
    """Run the pipeline and every solver on one scene and score them."""
    from dkpmv.data.robi import read_robi_scene
    from dkpmv.matching.multiview import matching_precision_recall

    obj, estimator, solvers, eval_obj = build_estimator(job)
    scene = read_robi_scene(Path(job.scene_dir), job.sensor)
    if job.views < len(scene.views):
        scene = scene.select_views(job.views, job.view_seed)
    elif job.views > len(scene.views):
        raise ValueError(
            f"views={job.views}: scene {job.scene_dir} has only {len(scene.views)} "
            f"{job.sensor} views"
        )
    images = [v.load_image() for v in scene.views]
    context = detection_context(scene, obj, seed=scene.scene_number,
                                load_depth=_needs_depth(job.keypoints))
    obs = estimator.observe(images, scene.K, scene.T_cam_world, context)
    gt_boxes = None
    if context.instance_ids is not None and len(np.asarray(context.instance_ids)):
        from dkpmv.detection.learned import view_ground_truth

        gt_boxes = view_ground_truth(context, images)  # once: detection scores and gt ids
    detection = _score_detections(obs, context, images, job.protocol, gt_boxes)
    valid = valid_gt_mask(context.visibility, job.protocol["visibility_threshold"],
                          job.protocol["visibility_aggregation"])
    results, poses, scores = {}, {}, {}
    timings = dict(obs.timings_ms)
    for name, solver in solvers.items():
        est = estimator.solve(obs, solver)
        poses[name] = est.poses
        scores[name] = est.scores
        timings[f"solver/{name}"] = est.timings_ms["solver"]
        results[name] = evaluate_scene(est.poses, est.scores, scene.T_world_obj, valid,
                                       eval_obj, DEFAULT_CRITERIA)
    gt_ids = _gt_ids_of_detections(obs.detections)
    if gt_ids is None and gt_boxes is not None:
        # a real detector knows no instances: name them by IoU with the ground truth, so
        # matching and keypoints are scored as with simulated boxes
        from dkpmv.detection.learned import assign_gt_instance_ids

        gt_ids = _gt_ids_of_detections(assign_gt_instance_ids(
            obs.detections, context, images, ground_truth=gt_boxes))
    matching = kp_errors = None
    if gt_ids is not None:
        m = matching_precision_recall(obs.matches, gt_ids)
        matching = {"precision": float(m.precision), "recall": float(m.recall)}
        kp_errors = _keypoint_errors(obs, gt_ids, context, estimator.model_points, obj)
    return SceneRecord(
        object_name=obj.name,
        scene_dir=str(job.scene_dir),
        view_stems=scene.view_stems,
        results=results,
        poses=poses,
        scores=scores,
        timings_ms=timings,
        matching=matching,
        n_detections=[len(d) for d in obs.detections],
        keypoint_errors=kp_errors,
        detection=detection,
    )


def _score_detections(obs, context, images, protocol: dict, gt_boxes):
    """The scene's detections against its ground-truth boxes ``gt_boxes`` (per view,
    :func:`dkpmv.detection.learned.view_ground_truth`): AP50 / recall of the valid objects
    (visibility > the protocol's threshold); None without ground truth."""
    from dkpmv.detection.learned import accumulate_detections
    from dkpmv.eval.detection_metrics import DetectionAccumulator

    if gt_boxes is None:
        return None
    acc = DetectionAccumulator(visibility_threshold=float(protocol["visibility_threshold"]))
    accumulate_detections(acc, obs.detections, context, images, ground_truth=gt_boxes)
    return acc


def _keypoint_errors(obs, gt_ids: list[np.ndarray], context, keypoints_3d: np.ndarray,
                     obj) -> np.ndarray | None:
    """Symmetry-aware keypoint errors of the detections with a ground-truth id."""
    if context.instance_ids is None or context.T_world_obj is None:
        return None
    lookup = {int(i): g for g, i in enumerate(np.asarray(context.instance_ids).reshape(-1))}
    index = [np.array([lookup.get(int(i), -1) for i in ids], dtype=np.int64) for ids in gt_ids]
    return symmetric_keypoint_errors(
        [k.keypoints for k in obs.keypoints], [k.visible for k in obs.keypoints], index,
        obs.K, obs.T_cam_world, np.asarray(context.T_world_obj), keypoints_3d,
        obj.symmetry_transforms() if obj.symmetric else None)


def _needs_depth(keypoints_node) -> bool:
    """The oracle's occlusion visibility reads the views' depth images."""
    return is_oracle(keypoints_node) and keypoints_node.get("visibility", "occlusion") == (
        "occlusion")


def _worker_init(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def run_jobs(jobs: Sequence[EvalJob], workers: int, progress: bool = True,
             torch_threads: int | None = 1) -> list[SceneRecord]:
    """Evaluate ``jobs`` in ``workers`` processes (1 = in this process), in job order.

    Each process gets ``torch_threads`` intra-op torch threads (None: ``cpu_count //
    workers``), also when a single job runs in this process. One is the default: the
    network sees a few dozen small crops per view, and on a CPU that other work also uses
    torch's spinning threads are far slower than one (the tiny model on an 8-view Gear
    scene, 2-core machine with two other busy processes: 14.1 s with 2 threads, 0.51 s
    with 1).
    """
    import torch
    from tqdm.auto import tqdm

    bar = tqdm(total=len(jobs), desc="scenes", unit="scene", disable=not progress)
    records: list[SceneRecord] = []
    threads = (int(torch_threads) if torch_threads else
               max(1, (os.cpu_count() or 1) // max(workers, 1)))
    if workers <= 1 or len(jobs) <= 1:
        previous = torch.get_num_threads()
        torch.set_num_threads(threads)
        try:
            for job in jobs:
                records.append(evaluate_scene_job(job))
                bar.update()
        finally:
            torch.set_num_threads(previous)
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, initializer=_worker_init, initargs=(threads,)) as pool:
            for rec in pool.imap(evaluate_scene_job, jobs):
                records.append(rec)
                bar.update()
    bar.close()
    return records


# ---------------------------------------------------------------------- aggregation
def _mean(values) -> float:
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")


def _detection_columns(records) -> dict[str, float]:
    """Pooled detection AP50 / recall (%) and detection ms per view of an object's scenes."""
    accs = [r.detection for r in records if r.detection is not None]
    nan = float("nan")
    if not accs:
        return {"det_ap50": nan, "det_recall": nan, "ms_det_view": nan}
    from dkpmv.eval.detection_metrics import DetectionAccumulator

    pooled = DetectionAccumulator(visibility_threshold=accs[0].visibility_threshold)
    for a in accs:
        pooled.merge(a)
    summary = pooled.summary()
    return {"det_ap50": 100.0 * summary.ap50, "det_recall": 100.0 * summary.recall,
            "ms_det_view": _mean(r.timings_ms["detection"] / max(len(r.view_stems), 1)
                                 for r in records)}


def _pooled_median(arrays) -> float:
    """Median of the concatenated arrays (None entries skipped; NaN when none)."""
    parts = [np.asarray(a) for a in arrays if a is not None and len(a)]
    return float(np.median(np.concatenate(parts))) if parts else float("nan")


#: Digits of the non-percent columns of the evaluation tables.
TABLE_DECIMALS = {"est_per_gt": 2, "kp_err": 2, "ms_det_view": 1, "s_net": 2, "s_match": 3,
                  "s_solver": 2}


def build_tables(records: Sequence[SceneRecord], solvers: Sequence[str], objects: Sequence[str],
                 meta: dict) -> tuple[dict[str, ResultTable], ResultTable]:
    """Per-solver objects x metrics tables and the solvers x metrics comparison.

    Columns: the recalls (%), matching precision / recall (%, mean over scenes), ``est/GT``
    (estimates per valid ground truth: sum of estimates / sum of valid GTs over the
    object's scenes; 1 = one estimate per object) and seconds per scene by stage.
    """
    tables: dict[str, ResultTable] = {}
    comparison_rows: dict[str, dict[str, float]] = {}
    for s in solvers:
        acc = RecallAccumulator(DEFAULT_CRITERIA)
        for r in records:
            acc.add(r.object_name, r.results[s])
        extra: dict[str, dict[str, float]] = {}
        for o in objects:
            rs = [r for r in records if r.object_name == o]
            n_valid = sum(r.results[s].n_valid for r in rs)
            extra[o] = {
                "match_p": 100.0 * _mean(r.matching["precision"] for r in rs if r.matching),
                "match_r": 100.0 * _mean(r.matching["recall"] for r in rs if r.matching),
                "est_per_gt": (sum(r.results[s].n_estimates for r in rs) / n_valid
                               if n_valid else float("nan")),
                "kp_err": _pooled_median(r.keypoint_errors for r in rs),
                **_detection_columns(rs),
                "s_net": _mean((r.timings_ms["detection"] + r.timings_ms["keypoints"]) / 1e3
                               for r in rs),
                "s_match": _mean(r.timings_ms["matching"] / 1e3 for r in rs),
                "s_solver": _mean(r.timings_ms[f"solver/{s}"] / 1e3 for r in rs),
            }
        table = table_from_accumulator(
            acc, title=f"{meta['title']} — solver {s}", objects=objects, extra=extra,
            extra_labels={"match_p": "match P", "match_r": "match R", "est_per_gt": "est/GT",
                          "kp_err": "kp err px",
                          "det_ap50": "det AP50", "det_recall": "det R",
                          "ms_det_view": "ms/view det",
                          "s_net": "s/scene det+kp", "s_match": "s/scene match",
                          "s_solver": "s/scene solver"},
            meta={**meta, "solver": s},
            column_decimals=TABLE_DECIMALS,
        )
        tables[s] = table
        comparison_rows[s] = table.all_row()
    first = next(iter(tables.values()))
    solver_table = ResultTable(
        title=f"{meta['title']} — solvers on the same keypoints (ALL row)",
        columns=list(first.columns), rows=comparison_rows, labels=dict(first.labels),
        meta=dict(meta), row_header="Solver", summary_row=False,
        column_decimals=TABLE_DECIMALS,
    )
    return tables, solver_table


def write_tensorboard(out_dir: Path, tables: dict[str, ResultTable], solver_table: ResultTable
                      ) -> None:
    """A TensorBoard summary: the markdown tables as text, ALL-row recalls as scalars."""
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(out_dir / "tb"))
    try:
        writer.add_text("solvers", solver_table.to_markdown())
        for s, t in tables.items():
            writer.add_text(f"results/{s}", t.to_markdown())
            for col, value in t.all_row().items():
                if np.isfinite(value):
                    writer.add_scalar(f"{s}/{col}", value, 0)
    finally:
        writer.close()


# -------------------------------------------------------------------------- the run
def _objects_to_evaluate(object_node) -> list[str]:
    """Short names: every object when ``object_node`` is None, else the one it names."""
    from dkpmv.objects import OBJECT_NAMES, get_object

    if object_node is None:
        return list(OBJECT_NAMES)
    name = object_node if isinstance(object_node, str) else object_node.name
    return [get_object(name).name]


def _render_test_set(obj_name: str, root: Path, cfg) -> None:
    from dkpmv.data.synthetic.config import EngineConfig
    from dkpmv.data.synthetic.engine import DatasetConfig, render_dataset

    d = cfg.data
    log.warning("Fewer %s test scenes under %s than data.test_scenes: rendering the embedded "
                "synthetic test set (%d scenes x %d views, scale %.2f; complete scenes are "
                "kept).", obj_name, root,
                d.test_scenes, d.test_views, d.render_scale)
    engine = EngineConfig(sensor=cfg.sensor.name, views=int(d.test_views))
    engine.render.scale = float(d.render_scale)
    render_dataset(DatasetConfig(
        object=obj_name, split="test", num_scenes=int(d.test_scenes),
        base_seed=int(d.test_seed), output_root=str(root), workers=int(cfg.workers),
        models_root=d.models_root, engine=engine,
    ))


def evaluate(cfg, out_dir: str | os.PathLike) -> EvalReport:
    """Evaluate as configured by ``configs/eval_robi.yaml``; write tables into ``out_dir``."""
    from omegaconf import OmegaConf

    from dkpmv.data.robi import list_robi_scenes
    from dkpmv.objects import get_object

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    root, source = resolve_test_root(cfg.data.robi_root, cfg.data.synthetic_root)
    solvers = tuple(cfg.solvers)
    if not solvers:
        raise ValueError("solvers: expected at least one solver name")
    available = dict(cfg.get("solver_configs") or {})
    unknown = [s for s in solvers if s not in available]
    if unknown:
        raise ValueError(
            f"solvers: {unknown} have no entry in solver_configs (configs/solver/<name>.yaml "
            f"added as /solver@solver_configs.<name>); available: {sorted(available)}"
        )
    as_dict = lambda node: OmegaConf.to_container(node, resolve=True)  # noqa: E731
    keypoints = as_dict(cfg.keypoints) if cfg.get("keypoints") is not None else {
        "name": "network"}
    oracle = is_oracle(keypoints)
    label = keypoints_label(keypoints)  # validates an oracle node before any work
    jobs: list[EvalJob] = []
    objects: list[str] = []
    skipped: dict[str, str] = {}
    for name in _objects_to_evaluate(cfg.object):
        obj = get_object(name, models_root=cfg.data.models_root)
        ckpt = None
        if not oracle:  # the oracle needs no checkpoint: every object is evaluated
            given = cfg.checkpoint if (cfg.object is not None
                                       or cfg.checkpoint == PRETRAINED) else None
            try:
                ckpt = find_checkpoint(obj.name, given, cfg.checkpoints_dir,
                                       pretrained_fallback=True)
            except (FileNotFoundError, ValueError) as e:
                if cfg.object is not None:
                    raise
                skipped[obj.name] = str(e)
                continue
            if ckpt is None:
                skipped[obj.name] = (f"no trained run under {cfg.checkpoints_dir}/{obj.name}"
                                     "/*/best.pt and no shipped weights")
                continue
            if is_pretrained_path(ckpt) and given != PRETRAINED:
                log.info("%s: no trained run under %s/%s, using the shipped weights %s",
                         obj.name, cfg.checkpoints_dir, obj.name, ckpt)
        # A missing <root>/<Obj> folder means "no scenes" (rendered below when synthetic),
        # not an error: with object=null other objects may still be evaluated.
        has_dir = (root / obj.robi_name).is_dir()
        scenes = list_robi_scenes(root, obj.robi_name, cfg.sensor.name) if has_dir else []
        if (len(scenes) < int(cfg.data.test_scenes) and source == "synthetic"
                and cfg.data.render_if_missing):
            _render_test_set(obj.name, root, cfg)  # renders only the missing scenes
            scenes = list_robi_scenes(root, obj.robi_name, cfg.sensor.name)
        if not scenes:
            skipped[obj.name] = f"no {cfg.sensor.name} test scenes under {root}"
            continue
        objects.append(obj.name)
        for k, scene_dir in enumerate(scenes):
            if k % int(cfg.num_shards) != int(cfg.shard):
                continue
            jobs.append(EvalJob(
                object_name=obj.name, scene_dir=str(scene_dir), sensor=cfg.sensor.name,
                views=int(cfg.views), view_seed=int(cfg.view_seed),
                checkpoint=None if ckpt is None else str(ckpt),
                solvers=solvers, detector=as_dict(cfg.detector), matching=as_dict(cfg.matching),
                pipeline=as_dict(cfg.pipeline), protocol=as_dict(cfg.protocol),
                models_root=cfg.data.models_root, device=str(cfg.device),
                solver_configs={s: as_dict(available[s]) for s in solvers},
                symmetric_fusion=str(cfg.get("symmetric_fusion", "false")).lower(),
                keypoints=keypoints,
            ))
    for name, why in skipped.items():
        log.warning("skipping %s: %s", name, why)
    if not jobs:
        raise RuntimeError(
            "nothing to evaluate: " + "; ".join(f"{k}: {v}" for k, v in skipped.items())
            + " (train with `python scripts/train.py object=<name>`, or pass "
            "object=<name> checkpoint=<run folder or .pt>)"
        )
    t0 = time.perf_counter()
    records = run_jobs(jobs, workers=int(cfg.workers),
                       torch_threads=cfg.get("torch_threads", 1))
    detector_name = str(cfg.detector.get("name", cfg.detector.get("_target_", "?")))
    meta = {
        "title": f"ROBI protocol, {source} test set, {cfg.sensor.name}, {cfg.views} views, "
                 f"detector={detector_name}, keypoints={label}",
        "data_source": source,
        "root": str(root),
        "sensor": cfg.sensor.name,
        "views": int(cfg.views),
        "view_seed": int(cfg.view_seed),
        "detector": detector_name,
        "keypoints": label,
        "keypoints_config": keypoints,
        "checkpoints": {j.object_name: j.checkpoint for j in jobs},
        "shard": [int(cfg.shard), int(cfg.num_shards)],
        "skipped": skipped,
        "seconds": time.perf_counter() - t0,
        "protocol": as_dict(cfg.protocol),
        "symmetric_fusion": str(cfg.get("symmetric_fusion", "false")).lower(),
    }
    # objects without weights or scenes keep their row ("—"), so a table has every object
    # asked for; the ALL row averages the evaluated ones
    rows = [n for n in _objects_to_evaluate(cfg.object) if n in objects or n in skipped]
    tables, solver_table = build_tables(records, solvers, rows, meta)
    for s, t in tables.items():
        t.write(out, stem=f"results_{s}")
    solver_table.write(out, stem="solvers")
    atomic_write_text(out / "scenes.json",
                      json.dumps([r.to_json() for r in records], indent=1))
    atomic_write_text(out / "config.json", json.dumps(as_dict(cfg), indent=1))
    write_tensorboard(out, tables, solver_table)
    return EvalReport(tables=tables, solver_table=solver_table, records=records,
                      out_dir=out, data_source=source)


def summarize(report: EvalReport) -> str:
    """The markdown printed at the end of a run."""
    first = next(iter(report.tables.values()))
    parts = [first.to_markdown(), "", report.solver_table.to_markdown(), ""]
    checkpoints = {k: v for k, v in first.meta.get("checkpoints", {}).items() if v}
    if checkpoints:
        parts.append("Keypoint weights: " + "; ".join(
            f"{k}: {v}" + (" (shipped)" if is_pretrained_path(v) else "")
            for k, v in checkpoints.items()))
    for name, why in first.meta.get("skipped", {}).items():
        parts.append(f"Not evaluated: {name}: {why}")
    parts.append(f"Tables, per-scene records and TensorBoard summary in {report.out_dir}")
    return "\n".join(parts)



# ---------------------------------------------------------------------------- schema
@dataclass
class EvalDataConfig:
    """Where the test scenes are.

    Attributes:
        robi_root: a real ROBI copy (``<root>/<Obj>/Scene_<k>/``); used when it exists.
        synthetic_root: the embedded synthetic test set (same layout), rendered on first
            use when ``render_if_missing``.
        models_root: real ROBI ``<Obj>.stl`` meshes (None = procedural CAD models).
        test_scenes, test_views, test_seed, render_scale: the synthetic test set rendered
            on first use (scenes x views; scene ``i`` has seed ``test_seed + i``).
    """

    robi_root: str | None = None
    synthetic_root: str = "data/synthetic"
    models_root: str | None = None
    render_if_missing: bool = True
    test_scenes: int = 10
    test_views: int = 8
    test_seed: int = 100000
    render_scale: float = 0.5


@dataclass
class EvalProtocolConfig:
    """The ROBI protocol (DESIGN.md §1 step 6): see :mod:`dkpmv.eval.protocol`."""

    visibility_threshold: float = 0.75
    visibility_aggregation: str = "max"
    add_mode: str = "min_sym"


# The pipeline node's schema is generated from dkpmv.pipeline.PipelineConfig (one source).
EvalPipelineConfig = PipelineSchema


@dataclass
class EvalConfig:
    """Schema of configs/eval_robi.yaml (sensor/detector/matching/keypoints are their groups'
    nodes).

    Attributes:
        object: None (every object) or the ``configs/object`` node of one object.
        keypoints: the ``configs/keypoints`` node: ``network`` (the trained checkpoint) or
            ``oracle`` (ground-truth keypoints, :mod:`dkpmv.oracle`; no checkpoint needed).
        views: views per scene (4 or 8 in the paper); view_seed: seed of the view rule.
        solvers: solver names (keys of ``solver_configs``); the first is the main table.
        solver_configs: name -> ``configs/solver`` node (``_target_`` + config); the
            defaults list adds every shipped solver, so ``solvers=[...]`` picks among them
            and ``solver_configs.dkpmv.config.tau1_px=6`` changes one.
        checkpoint: a checkpoint (file or run folder) for a single object; otherwise the
            newest ``<checkpoints_dir>/<object>/*/best.pt``.
        workers: worker processes over scenes; shard/num_shards: this run's share.
        torch_threads: intra-op torch threads per worker (None: cpu_count // workers);
            1 by default, see :func:`run_jobs`.
        device: "auto" (cuda when present) | "cpu" | "cuda".
        symmetric_fusion: "auto" (symmetric object and a checkpoint trained with SAT
            labels) | "true" | "false": give the solvers the object's symmetry group so
            they resolve each view's own SAT symmetry element (``dkpmv.pose``).
    """

    sensor: Any = None
    detector: Any = None
    matching: Any = None
    object: Any = None
    keypoints: Any = None
    views: int = 4
    view_seed: int = 0
    solvers: list[str] = field(default_factory=lambda: [
        "dkpmv", "dkpmv_no_refine", "min3p", "min3p_refine", "pnp_fusion_refine"])
    solver_configs: dict[str, Any] = field(default_factory=dict)
    checkpoint: str | None = None
    checkpoints_dir: str = "outputs/train"
    symmetric_fusion: str = "auto"
    workers: int = 2
    torch_threads: int | None = 1
    shard: int = 0
    num_shards: int = 1
    device: str = "auto"
    data: EvalDataConfig = field(default_factory=EvalDataConfig)
    protocol: EvalProtocolConfig = field(default_factory=EvalProtocolConfig)
    pipeline: EvalPipelineConfig = field(default_factory=EvalPipelineConfig)


def register_configs() -> None:
    """Register :class:`EvalConfig` as ``eval_schema`` (and the ``keypoints`` group's
    schemas) so typos fail at composition."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.oracle import register_configs as register_keypoints

    ConfigStore.instance().store(name="eval_schema", node=EvalConfig)
    register_keypoints()
