"""ROBI-protocol evaluation of the multi-view pipeline: the runner ``scripts/eval_robi.py``
calls (:func:`evaluate`).

For every object (or one), every scene of the test set (real ROBI at ``data.robi_root``
when it exists, else the embedded synthetic test set, rendered on first use), the chosen
V views (``views``, seeded rule of :meth:`dkpmv.data.robi.RobiScene.select_views`):

1. detector -> keypoint source -> multi-view matching, once per scene; the keypoint source
   (``keypoints=network|oracle``, configs/keypoints) is the trained checkpoint or the
   ground-truth oracle of :mod:`dkpmv.oracle` (no checkpoint: every object is evaluated);
2. every configured solver on the same tracks (ours, ours w/o NO, Min3P +/- NO, PnP fusion);
3. the protocol of :mod:`dkpmv.eval.protocol`: valid GT (visibility > 0.75), greedy
   matching by score, recall of ADD / (5 mm, 10°) / (2 mm, 3°) with the symmetric minimum.

Each (object, scene) is an :class:`EvalJob`; the jobs run in worker processes in chunks of
one object's scenes (each chunk builds its pipeline once with
:func:`dkpmv.build.build_pipeline`) and can be sharded (``shard``/``num_shards``) across
machines. The tables, ``scenes.json`` and the TensorBoard summary are written by
:mod:`dkpmv.eval.report`.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import multiprocessing as mp
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dkpmv.build import (
    PRETRAINED,
    build_pipeline,
    find_checkpoint,
    fusion_label,
    is_oracle,
    is_pretrained_path,
    keypoints_label,
    symmetric_fusion_setting,
)
from dkpmv.data.sensors import SensorSpec, sensor_spec
from dkpmv.eval.keypoint_error import symmetric_keypoint_errors
from dkpmv.eval.protocol import (
    DEFAULT_CRITERIA,
    EvalObject,
    evaluate_scene,
    valid_gt_mask,
)
from dkpmv.eval.report import EvalReport, SceneRecord, write_report
from dkpmv.io import to_container

log = logging.getLogger(__name__)

__all__ = ["EvalJob", "resolve_test_root", "plan_jobs", "evaluate_scene_job",
           "run_jobs", "evaluate", "EvalPlan"]


@dataclass(frozen=True)
class EvalJob:
    """One (object, scene) unit of work; picklable so worker processes can run it.

    Fields:
        object_name: short object name. scene_dir: the ROBI-layout scene folder.
        sensor: the run's :class:`SensorSpec` (``cfg.sensor``, overrides applied).
        views: V views evaluated. view_seed: seed of the view rule.
        build: the plain config :func:`dkpmv.build.build_pipeline` takes (object,
            checkpoint, keypoints, detector, matching, pipeline, solvers in table order,
            symmetric_fusion, models_root, device); equal for the jobs of one object.
        protocol: {visibility_threshold, visibility_aggregation, add_mode}.
    """

    object_name: str
    scene_dir: str
    sensor: SensorSpec
    views: int
    view_seed: int
    build: dict
    protocol: dict

    @property
    def solvers(self) -> tuple[str, ...]:
        """Solver names, in table order."""
        return tuple(self.build["solvers"])

    @property
    def keypoints(self) -> dict | None:
        return self.build.get("keypoints")


def resolve_test_root(robi_root: str | None, synthetic_root: str) -> tuple[Path, str]:
    """(root, "robi") when a real ROBI copy is configured and present, else the synthetic."""
    if robi_root and Path(robi_root).is_dir():
        return Path(robi_root), "robi"
    if robi_root:
        log.warning("data.robi_root=%s does not exist: using the synthetic test set at %s",
                    robi_root, synthetic_root)
    return Path(synthetic_root), "synthetic"



def _gt_ids_of_detections(detections) -> list[np.ndarray] | None:
    ids = [np.array([-1 if d.gt_instance_id is None else d.gt_instance_id for d in dets],
                    dtype=np.int64) for dets in detections]
    if all(len(i) == 0 or np.all(i < 0) for i in ids):
        return None
    return ids



def evaluate_scene_job(job: EvalJob, built=None, keypoint_source=None) -> SceneRecord:
    """Run the pipeline and every solver on one scene and score them.

    ``built``: the job's :class:`dkpmv.build.BuiltPipeline` (built here from ``job.build``
    and ``keypoint_source`` when None; :func:`run_jobs` builds one per chunk of scenes).
    """
    from dkpmv.data.robi import read_robi_scene
    from dkpmv.detection.base import DetectionContext
    from dkpmv.eval.matching_metrics import matching_precision_recall

    if built is None:
        built = build_pipeline(job.build, keypoint_source)
    obj, estimator, solvers = built.obj, built.estimator, built.solvers
    eval_obj = EvalObject.from_object_model(obj, add_mode=job.protocol["add_mode"])
    scene = read_robi_scene(Path(job.scene_dir), job.sensor)
    if job.views < len(scene.views):
        scene = scene.select_views(job.views, job.view_seed)
    elif job.views > len(scene.views):
        raise ValueError(
            f"views={job.views}: scene {job.scene_dir} has only {len(scene.views)} "
            f"{job.sensor.name} views"
        )
    images = [v.load_image() for v in scene.views]
    context = DetectionContext.from_scene(scene, obj, seed=scene.scene_number,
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
    named = obs.detections
    if gt_boxes is not None and _gt_ids_of_detections(named) is None:
        # a real detector knows no instances: name them by IoU with the ground truth, so
        # matching and keypoints are scored as with simulated boxes
        from dkpmv.detection.learned import assign_gt_instance_ids

        named = assign_gt_instance_ids(named, context, images, ground_truth=gt_boxes)
    gt_ids = _gt_ids_of_detections(_name_completions(named, context, images))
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
        n_detections=[sum(d.origin == "detector" for d in dets) for dets in obs.detections],
        n_completed=[sum(d.origin == "completion" for d in dets) for dets in obs.detections],
        keypoint_errors=kp_errors,
        detection=detection,
    )


def _name_completions(detections, context, images, iou_threshold: float = 0.5):
    """The detections with each completion box (``origin == "completion"``) named by its
    IoU with the ground-truth instances' projected boxes: a completion box covers the
    whole part at a track's projection, hidden faces included, so the visible-mask boxes
    that name the detector's boxes would call a correct box on a half-hidden part a false
    one. Without poses and a mesh in ``context`` the detections are returned as they are.
    """
    import dataclasses

    from dkpmv.data.boxes import box_iou, boxes_from_projection

    if (context.T_world_obj is None or context.model_vertices is None
            or context.instance_ids is None or not len(context.instance_ids)):
        return detections
    ids = np.asarray(context.instance_ids, dtype=np.int64).reshape(-1)
    out = []
    for v, dets in enumerate(detections):
        done = [k for k, d in enumerate(dets) if d.origin == "completion"]
        if not done:
            out.append(list(dets))
            continue
        h, w = np.asarray(images[v]).shape[:2]
        amodal = boxes_from_projection(context.model_vertices, context.K[v],
                                       context.T_cam_world[v] @ np.asarray(context.T_world_obj),
                                       (w, h))
        iou = box_iou(np.stack([dets[k].box_xyxy for k in done]), np.nan_to_num(amodal))
        best = iou.argmax(axis=1)
        named = list(dets)
        for j, k in enumerate(done):
            gid = int(ids[best[j]]) if iou[j, best[j]] >= iou_threshold else None
            named[k] = dataclasses.replace(dets[k], gt_instance_id=gid)
        out.append(named)
    return out


def _score_detections(obs, context, images, protocol: dict, gt_boxes):
    """The scene's detections against its ground-truth boxes ``gt_boxes`` (per view,
    :func:`dkpmv.detection.learned.view_ground_truth`): AP50 / recall of the valid objects
    (visibility > the protocol's threshold); None without ground truth."""
    from dkpmv.detection.learned import accumulate_detections
    from dkpmv.eval.detection_metrics import DetectionAccumulator

    if gt_boxes is None:
        return None
    acc = DetectionAccumulator(visibility_threshold=float(protocol["visibility_threshold"]))
    detected = [[d for d in dets if d.origin == "detector"] for dets in obs.detections]
    accumulate_detections(acc, detected, context, images, ground_truth=gt_boxes)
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



def _source_fingerprint() -> str:
    """12 hex digits of SHA-1 over the ``dkpmv`` package's Python sources on disk."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha1()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:12]


#: The package's sources as this process imported them: spawned workers import ``dkpmv``
#: from disk again, so a package edited during a long evaluation (a ladder) would silently
#: mix code versions across its cells; every chunk checks against the parent's.
SOURCE_FINGERPRINT = _source_fingerprint()


def _worker_init(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def _chunks(jobs: Sequence[EvalJob], workers: int) -> list[list[EvalJob]]:
    """Consecutive jobs of one pipeline (same ``build``), split into at most ``workers``
    contiguous chunks each: a chunk builds its pipeline once."""
    groups: list[list[EvalJob]] = []
    for job in jobs:
        if groups and groups[-1][0].build == job.build:
            groups[-1].append(job)
        else:
            groups.append([job])
    chunks = []
    for g in groups:
        for part in np.array_split(np.arange(len(g)), min(max(workers, 1), len(g))):
            chunks.append([g[i] for i in part])
    return chunks


def _run_chunk(chunk: Sequence[EvalJob], keypoint_source=None, bar=None,
               expected_source: str | None = None) -> list[SceneRecord]:
    if expected_source is not None and SOURCE_FINGERPRINT != expected_source:
        raise RuntimeError(
            f"the dkpmv sources changed since this evaluation's process imported them "
            f"(fingerprint {expected_source}, a worker now reads {SOURCE_FINGERPRINT} from "
            f"{Path(__file__).resolve().parents[1]}): its results would mix two code "
            "versions; rerun, or run long evaluations from a separate checkout")
    built = build_pipeline(chunk[0].build, keypoint_source)
    records = []
    for job in chunk:
        records.append(evaluate_scene_job(job, built))
        if bar is not None:
            bar.update()
    return records


def run_jobs(jobs: Sequence[EvalJob], workers: int, progress: bool = True,
             torch_threads: int | None = 1, keypoint_source=None) -> list[SceneRecord]:
    """Evaluate ``jobs`` in ``workers`` processes (1 = in this process), in job order.

    The jobs of one object run in chunks (:func:`_chunks`), each building its pipeline
    once; ``keypoint_source`` (picklable with ``workers`` > 1) replaces the configured
    keypoint source of every pipeline (:func:`dkpmv.build.build_pipeline`).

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
            for chunk in _chunks(jobs, 1):
                records.extend(_run_chunk(chunk, keypoint_source, bar))
        finally:
            torch.set_num_threads(previous)
    else:
        ctx = mp.get_context("spawn")
        chunks = _chunks(jobs, workers)
        run = functools.partial(_run_chunk, keypoint_source=keypoint_source,
                                expected_source=SOURCE_FINGERPRINT)
        with ctx.Pool(workers, initializer=_worker_init, initargs=(threads,)) as pool:
            for chunk, recs in zip(chunks, pool.imap(run, chunks)):
                records.extend(recs)
                bar.update(len(chunk))
    bar.close()
    return records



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
    engine = EngineConfig(sensor=sensor_spec(cfg.sensor), views=int(d.test_views))
    engine.render.scale = float(d.render_scale)
    render_dataset(DatasetConfig(
        object=obj_name, split="test", num_scenes=int(d.test_scenes),
        base_seed=int(d.test_seed), output_root=str(root), workers=int(cfg.workers),
        models_root=cfg.paths.models_root, engine=engine,
    ))


@dataclass
class EvalPlan:
    """What :func:`plan_jobs` found: the jobs of this shard, the objects with scenes (in
    order), the skipped objects (name -> why), the test root and its source ("robi" or
    "synthetic"), the keypoints node (plain) and its label."""

    jobs: list[EvalJob]
    objects: list[str]
    skipped: dict[str, str]
    root: Path
    source: str
    keypoints: dict
    label: str


def _build_config(cfg, name: str, ckpt: Path | None, keypoints: dict) -> dict:
    """The plain :func:`dkpmv.build.build_pipeline` config of one object's jobs."""
    return {
        "object": name, "checkpoint": None if ckpt is None else str(ckpt),
        "keypoints": keypoints, "detector": to_container(cfg.detector),
        "matching": to_container(cfg.matching), "pipeline": to_container(cfg.pipeline),
        "solvers": {s: to_container(cfg.solver_configs[s]) for s in cfg.solvers},
        "symmetric_fusion": symmetric_fusion_setting(cfg.get("symmetric_fusion")),
        "models_root": cfg.paths.models_root, "device": str(cfg.device),
    }


def plan_jobs(cfg) -> EvalPlan:
    """The jobs of ``cfg`` (``configs/eval_robi.yaml`` composed): per object, its checkpoint
    (none with the oracle) and this shard's scenes (the synthetic test set is rendered
    first when scenes are missing)."""
    from dkpmv.data.robi import list_robi_scenes
    from dkpmv.objects import get_object
    from dkpmv.paths import check_moved_keys

    check_moved_keys(cfg)  # data.models_root / object.models_root: now paths.models_root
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
    sensor = sensor_spec(cfg.sensor)
    keypoints = (to_container(cfg.keypoints) if cfg.get("keypoints") is not None
                 else {"name": "network"})
    oracle = is_oracle(keypoints)
    label = keypoints_label(keypoints)  # validates an oracle node before any work
    weights = cfg.paths.weights
    plan = EvalPlan([], [], {}, root, source, keypoints, label)
    for name in _objects_to_evaluate(cfg.object):
        obj = get_object(name, models_root=cfg.paths.models_root)
        ckpt = None
        if not oracle:  # the oracle needs no checkpoint: every object is evaluated
            given = cfg.checkpoint if (cfg.object is not None
                                       or cfg.checkpoint == PRETRAINED) else None
            try:
                ckpt = find_checkpoint(obj.name, given, cfg.checkpoints_dir,
                                       pretrained_fallback=True, weights=weights)
            except (FileNotFoundError, ValueError) as e:
                if cfg.object is not None:
                    raise
                plan.skipped[obj.name] = str(e)
                continue
            if ckpt is None:
                plan.skipped[obj.name] = (f"no trained run under {cfg.checkpoints_dir}/"
                                          f"{obj.name}/*/best.pt and no shipped weights")
                continue
            if is_pretrained_path(ckpt, weights) and given != PRETRAINED:
                log.info("%s: no trained run under %s/%s, using the shipped weights %s",
                         obj.name, cfg.checkpoints_dir, obj.name, ckpt)
        # A missing <root>/<Obj> folder means "no scenes" (rendered below when synthetic),
        # not an error: with object=null other objects may still be evaluated.
        has_dir = (root / obj.robi_name).is_dir()
        scenes = list_robi_scenes(root, obj.robi_name, sensor) if has_dir else []
        if (len(scenes) < int(cfg.data.test_scenes) and source == "synthetic"
                and cfg.data.render_if_missing):
            _render_test_set(obj.name, root, cfg)  # renders only the missing scenes
            scenes = list_robi_scenes(root, obj.robi_name, sensor)
        if not scenes:
            plan.skipped[obj.name] = f"no {sensor.name} test scenes under {root}"
            continue
        plan.objects.append(obj.name)
        build = _build_config(cfg, obj.name, ckpt, keypoints)
        for k, scene_dir in enumerate(scenes):
            if k % int(cfg.num_shards) == int(cfg.shard):
                plan.jobs.append(EvalJob(
                    object_name=obj.name, scene_dir=str(scene_dir), sensor=sensor,
                    views=int(cfg.views), view_seed=int(cfg.view_seed), build=build,
                    protocol=to_container(cfg.protocol)))
    return plan


def evaluate(cfg, out_dir: str | os.PathLike, keypoint_source=None) -> EvalReport:
    """Evaluate as configured by ``configs/eval_robi.yaml``; write tables into ``out_dir``.

    ``keypoint_source``: a ready keypoint source every pipeline uses instead of the
    checkpoint's network (:func:`dkpmv.build.build_pipeline`; tests inject one).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plan = plan_jobs(cfg)
    for name, why in plan.skipped.items():
        log.warning("skipping %s: %s", name, why)
    if not plan.jobs:
        raise RuntimeError(
            "nothing to evaluate: " + "; ".join(f"{k}: {v}" for k, v in plan.skipped.items())
            + " (train with `python scripts/train.py object=<name>`, or pass "
            "object=<name> checkpoint=<run folder or .pt>)"
        )
    t0 = time.perf_counter()
    records = run_jobs(plan.jobs, workers=int(cfg.workers),
                       torch_threads=cfg.get("torch_threads", 1),
                       keypoint_source=keypoint_source)
    detector_name = str(cfg.detector.get("name", cfg.detector.get("_target_", "?")))
    sensor = plan.jobs[0].sensor.name
    meta = {
        "title": f"ROBI protocol, {plan.source} test set, {sensor}, {cfg.views} views, "
                 f"detector={detector_name}, keypoints={plan.label}",
        "data_source": plan.source,
        "root": str(plan.root),
        "sensor": sensor,
        "views": int(cfg.views),
        "view_seed": int(cfg.view_seed),
        "detector": detector_name,
        "keypoints": plan.label,
        "keypoints_config": plan.keypoints,
        "checkpoints": {j.object_name: j.build["checkpoint"] for j in plan.jobs},
        "shard": [int(cfg.shard), int(cfg.num_shards)],
        "skipped": plan.skipped,
        "seconds": time.perf_counter() - t0,
        "protocol": to_container(cfg.protocol),
        "symmetric_fusion": fusion_label(plan.jobs[0].build["symmetric_fusion"]),
        "source_fingerprint": SOURCE_FINGERPRINT,
    }
    # objects without weights or scenes keep their row ("—"), so a table has every object
    # asked for; the ALL row averages the evaluated ones
    rows = [n for n in _objects_to_evaluate(cfg.object)
            if n in plan.objects or n in plan.skipped]
    return write_report(out, records, tuple(cfg.solvers), rows, meta, to_container(cfg),
                        plan.source)
