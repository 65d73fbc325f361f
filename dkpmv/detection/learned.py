"""The built-in learned detector (:mod:`dkpmv.detection.centernet`) behind the ``Detector``
protocol, plus the evaluation helpers that score any detector against ground truth.

``LearnedDetector(LearnedDetectorConfig(weights="pretrained"))`` loads, on first use,
``<weights dir>/detector_<object>.pt`` for the scene's object (``DetectionContext.class_id``
-> ``OBJECT_NAMES``; the folder is :func:`dkpmv.models.zoo.weights_dir`, i.e. ``weights/``
or ``$DKPMV_WEIGHTS``), or the file ``weights`` names (``{object}`` in the path is replaced
by the object's short name). Images are (H, W) gray or (H, W, 3) RGB uint8 as
``RobiView.load_image`` returns them; a view whose width differs from the training renders'
(e.g. a 1280-px ROBI view for a model trained on 640-px renders) is resized to it first
and the boxes mapped back (``input_scale``). Boxes are xyxy image pixels (pixel centres at
integers), class = ``context.class_id``, ``gt_instance_id`` None.

For evaluation (the detector never sees ground truth):

- :func:`view_ground_truth`: per view, the ground-truth ids, boxes (instance masks, else the
  projected model) and visibilities of a context;
- :func:`assign_gt_instance_ids`: give learned detections the id of the ground-truth object
  they overlap with IoU >= 0.5 (greedy by score, one detection per object), so the
  multi-view matching precision / recall can still be scored;
- :func:`accumulate_detections`: feed one scene's detections into a
  :class:`dkpmv.eval.detection_metrics.DetectionAccumulator` (AP50 / recall of the valid
  objects).

``python -m dkpmv.detection.learned [--weights PATH] [--views 4] [--size 640 512]`` times
the detector on one CPU thread and prints ms per view (:func:`benchmark_detector`).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dkpmv.detection.base import Detection, DetectionContext, detections_to_arrays
from dkpmv.detection.centernet import (
    OUTPUT_STRIDE,
    CenterNet,
    CenterNetConfig,
    LoadedDetector,
    PreprocessConfig,
    decode_output,
    flip_input,
    load_detector_checkpoint,
    merge_flipped,
    preprocess_images,
)

__all__ = [
    "LearnedDetectorConfig",
    "LearnedDetector",
    "resolve_weights",
    "GroundTruthBoxes",
    "view_ground_truth",
    "assign_gt_instance_ids",
    "accumulate_detections",
    "DetectorTiming",
    "benchmark_detector",
]


@dataclass(frozen=True)
class LearnedDetectorConfig:
    """Fields of configs/detector/learned.yaml.

    Fields:
        weights: ``"pretrained"`` (``<weights dir>/detector_<object>.pt`` of the scene's
            object) or a checkpoint path (``{object}`` is replaced by the short name).
        score_threshold: minimum peak score of a detection.
        top_k: peaks considered per view.
        nms_iou: greedy box NMS at this IoU after the peak NMS (touching parts whose
            peaks both survive); None or 0 = off.
        input_scale: resize factor before the network; None = the checkpoint's training
            width / the view's width (1 for views rendered like the training set).
        device: "auto" (cuda when present), "cpu" or "cuda[:i]".
        fuse: fold BatchNorm into the convolutions (faster, same outputs).
        flip_test: also run the mirrored views and average the centre heatmaps and box
            sizes of both passes (:func:`~dkpmv.detection.centernet.merge_flipped`);
            twice the network time (a view whose network width is not a multiple of
            the output stride, 4, is decoded from the plain pass alone).
        assign_gt_ids: label detections with ground-truth ids when the context has masks
            or poses (:func:`assign_gt_instance_ids`; evaluation only: matching scores).
    """

    weights: str = "pretrained"
    score_threshold: float = 0.3
    top_k: int = 100
    nms_iou: float | None = 0.7
    input_scale: float | None = None
    device: str = "auto"
    fuse: bool = True
    flip_test: bool = True
    assign_gt_ids: bool = False

    def __post_init__(self) -> None:
        if not self.weights:
            raise ValueError("LearnedDetectorConfig.weights: expected 'pretrained' or a path")
        if not 0.0 <= self.score_threshold <= 1.0:
            raise ValueError(f"LearnedDetectorConfig.score_threshold: expected in [0, 1], got "
                             f"{self.score_threshold}")
        if int(self.top_k) < 1:
            raise ValueError(f"LearnedDetectorConfig.top_k: expected >= 1, got {self.top_k}")
        if self.input_scale is not None and not self.input_scale > 0:
            raise ValueError(f"LearnedDetectorConfig.input_scale: expected > 0 or null, got "
                             f"{self.input_scale}")


def resolve_weights(weights: str, class_id: int | None) -> Path:
    """The checkpoint file of ``weights`` for object class ``class_id`` (BOP obj_id - 1).

    Raises FileNotFoundError naming the file (and how to make it) when it does not exist.
    """
    from dkpmv.models.zoo import weights_dir
    from dkpmv.objects import OBJECT_NAMES

    names = list(OBJECT_NAMES)
    name = None
    if class_id is not None:
        if not 0 <= int(class_id) < len(names):
            raise ValueError(f"context.class_id: expected 0..{len(names) - 1}, got {class_id}")
        name = names[int(class_id)]
    w = str(weights)
    if w == "pretrained" or "{object}" in w:
        if name is None:
            raise ValueError(f"LearnedDetectorConfig.weights={w!r} needs the object: pass a "
                             "DetectionContext with class_id, or a checkpoint path")
        path = (weights_dir() / f"detector_{name}.pt" if w == "pretrained"
                else Path(w.replace("{object}", name)))
    else:
        path = Path(w)
    if not path.is_file():
        hint = f"object={name}" if name else "object=<name>"
        raise FileNotFoundError(
            f"LearnedDetectorConfig.weights: detector weights {path} not found; train them "
            f"with `python scripts/train_detector.py {hint}` and copy the run's best.pt there "
            "(or set detector.config.weights=<path>)")
    return path


def _resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"LearnedDetectorConfig.device={name!r} but CUDA is not available")
    return torch.device(name)


class LearnedDetector:
    """The CenterNet detector as a :class:`~dkpmv.detection.base.Detector`.

    ``weights`` naming a file is loaded at construction (a missing or corrupt file fails
    here, naming it); ``"pretrained"`` and ``{object}`` paths on the first
    :meth:`detect`, once per object.
    """

    def __init__(self, config: LearnedDetectorConfig | None = None, name: str = "learned"
                 ) -> None:
        self.config = config or LearnedDetectorConfig()
        self.name = name  # reported in result tables (detector=learned)
        self.device = _resolve_device(self.config.device)
        self._fixed: LoadedDetector | None = None
        self._cache: dict[str, LoadedDetector] = {}
        w = str(self.config.weights)
        if w != "pretrained" and "{object}" not in w:
            self._fixed = self._prepare(load_detector_checkpoint(resolve_weights(w, None)))

    @classmethod
    def from_model(cls, model: CenterNet, preprocess: PreprocessConfig, class_id: int,
                   config: LearnedDetectorConfig | None = None, object_name: str = "?"
                   ) -> LearnedDetector:
        """A detector around an in-memory network (tests, benchmarks, training checks)."""
        det = cls(config or LearnedDetectorConfig(), name="learned")
        det._fixed = det._prepare(LoadedDetector(
            model=model, preprocess=preprocess, object_name=object_name,
            class_id=int(class_id), path="<in memory>"))
        return det

    def _prepare(self, loaded: LoadedDetector) -> LoadedDetector:
        loaded.model.eval().to(self.device)
        if self.config.fuse:
            loaded.model.fuse()
        return loaded

    def network(self, class_id: int | None) -> LoadedDetector:
        """The network for an object class (loaded and cached on first use); ValueError
        when the weights were trained for another object."""
        if self._fixed is not None:
            loaded = self._fixed
        else:
            path = resolve_weights(self.config.weights, class_id)
            key = str(path.resolve())
            if key not in self._cache:
                self._cache[key] = self._prepare(load_detector_checkpoint(path))
            loaded = self._cache[key]
        if class_id is not None and loaded.class_id != int(class_id):
            raise ValueError(f"detector weights {loaded.path}: trained for object "
                             f"{loaded.object_name!r} (class {loaded.class_id}), the scene's "
                             f"class is {class_id}")
        return loaded

    @torch.inference_mode()
    def detect(self, images: Sequence[np.ndarray], context: DetectionContext | None = None
               ) -> list[list[Detection]]:
        """Per view, the detections sorted by descending score.

        Args:
            images: V views, (H, W) gray or (H, W, 3) RGB uint8.
            context: gives ``class_id`` (which weights; the detections' class); with
                ``assign_gt_ids`` also the ground truth for :func:`assign_gt_instance_ids`.
        """
        cfg = self.config
        class_id = None if context is None else int(context.class_id)
        loaded = self.network(class_id)
        cid = loaded.class_id if class_id is None else class_id
        out: list[list[Detection]] = []
        for group in _same_size_groups(images):
            batch = preprocess_images([images[i] for i in group], loaded.preprocess,
                                      scale=cfg.input_scale)
            x = batch.tensor.to(self.device)
            raw = loaded.model(x)
            width = batch.sizes[0][0]  # a group shares its size
            if cfg.flip_test and width % OUTPUT_STRIDE == 0:
                raw = merge_flipped(raw, loaded.model(flip_input(x, width)), width)
            decoded = decode_output(raw, top_k=cfg.top_k, score_threshold=cfg.score_threshold,
                                    nms_iou=cfg.nms_iou, image_size=batch.sizes[0])
            for i, d in zip(group, decoded):
                h, w = np.asarray(images[i]).shape[:2]
                boxes = (d.boxes + 0.5) / batch.scale - 0.5
                boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], -0.5, w - 0.5)
                boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], -0.5, h - 0.5)
                ok = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
                out.append((i, [Detection(b, cid, float(s)) for b, s in
                                zip(boxes[ok], d.scores[ok])]))
        result = [dets for _, dets in sorted(out, key=lambda x: x[0])]
        if cfg.assign_gt_ids and context is not None and context.instance_ids is not None:
            result = assign_gt_instance_ids(result, context, images)
        return result


def _same_size_groups(images: Sequence[np.ndarray]) -> list[list[int]]:
    """View indices grouped by image shape (one network batch per group)."""
    groups: dict[tuple, list[int]] = {}
    for i, im in enumerate(images):
        groups.setdefault(tuple(np.asarray(im).shape[:2]), []).append(i)
    return list(groups.values())


# --------------------------------------------------------------------------- evaluation


@dataclass
class GroundTruthBoxes:
    """Ground truth of one view.

    Fields:
        instance_ids: (G,) ids of the objects with a box in the view.
        boxes: (G, 4) xyxy px (instance mask where the view has one, else projected model).
        visibility: (G,) visibility in the view (NaN = unknown).
    """

    instance_ids: np.ndarray
    boxes: np.ndarray
    visibility: np.ndarray


def _sizes(images_or_sizes: Sequence) -> list[tuple[int, int]]:
    out = []
    for x in images_or_sizes:
        if isinstance(x, tuple) and len(x) == 2 and all(isinstance(v, int | np.integer)
                                                        for v in x):
            out.append((int(x[0]), int(x[1])))
        else:
            h, w = np.asarray(x).shape[:2]
            out.append((int(w), int(h)))
    return out


def view_ground_truth(context: DetectionContext, images_or_sizes: Sequence,
                      min_mask_pixels: int = 20) -> list[GroundTruthBoxes]:
    """Per view, the ground-truth boxes of a context (all objects with a box there).

    Args:
        context: needs ``instance_ids`` and masks, or K, T_cam_world, T_world_obj and
            model_vertices (projected boxes), as :class:`~dkpmv.detection.gt.GtDetector`.
        images_or_sizes: the V views, or their (W, H).
        min_mask_pixels: mask boxes need this many pixels.
    """
    from dkpmv.detection.gt import GtDetector, GtDetectorConfig

    sizes = _sizes(images_or_sizes)
    gt = GtDetector(GtDetectorConfig(source="auto", min_visibility=-1.0,
                                     min_mask_pixels=int(min_mask_pixels)))
    views = gt.detect([np.broadcast_to(np.uint8(0), (h, w)) for w, h in sizes], context)
    ids_all = np.asarray(context.instance_ids, dtype=np.int64).reshape(-1)
    row = {int(i): g for g, i in enumerate(ids_all)}
    vis = (None if context.visibility is None
           else np.asarray(context.visibility, dtype=np.float64))
    out = []
    for v, dets in enumerate(views):
        ids = np.array([d.gt_instance_id for d in dets], dtype=np.int64)
        boxes = np.stack([d.box_xyxy for d in dets]) if dets else np.zeros((0, 4))
        if vis is None:
            visibility = np.full(len(ids), np.nan)
        else:
            visibility = np.array([vis[row[int(i)], v] for i in ids], dtype=np.float64)
        out.append(GroundTruthBoxes(instance_ids=ids, boxes=boxes, visibility=visibility))
    return out


def assign_gt_instance_ids(detections: Sequence[Sequence[Detection]],
                           context: DetectionContext, images_or_sizes: Sequence,
                           iou_threshold: float = 0.5,
                           ground_truth: Sequence[GroundTruthBoxes] | None = None
                           ) -> list[list[Detection]]:
    """The detections with ``gt_instance_id`` set where they match a ground-truth object.

    Per view, greedily by descending score, a detection takes the unmatched object of
    highest IoU >= ``iou_threshold`` (every object with a box, whatever its visibility);
    the others get None (false positives). Order and everything else are kept.

    Args:
        detections: per view, that view's detections.
        context: the scene's ground truth (see :func:`view_ground_truth`).
        images_or_sizes: the views or their (W, H).
        ground_truth: precomputed :func:`view_ground_truth` (else computed here).
    """
    from dkpmv.data.boxes import match_detections

    out = []
    for dets, (boxes, scores, gt) in zip(detections, _per_view(detections, context,
                                                               images_or_sizes, ground_truth)):
        m = match_detections(boxes, scores, gt.boxes, None, iou_threshold)
        ids: list[int | None] = [None] * len(dets)
        for g, d in enumerate(m.gt_match):
            if d >= 0:
                ids[int(d)] = int(gt.instance_ids[g])
        out.append([dataclasses.replace(det, gt_instance_id=i) for det, i in zip(dets, ids)])
    return out


def accumulate_detections(accumulator, detections: Sequence[Sequence[Detection]],
                          context: DetectionContext, images_or_sizes: Sequence,
                          ground_truth: Sequence[GroundTruthBoxes] | None = None) -> list:
    """Score one scene's detections into a ``DetectionAccumulator``.

    Every view's detections are matched against its ground truth (objects with
    visibility > the accumulator's ``visibility_threshold`` are the positives; the others
    ignore regions). Returns the per-view ``ViewDetectionResult`` list.
    """
    return [accumulator.add_view(boxes, scores, gt.boxes, gt.visibility)
            for boxes, scores, gt in _per_view(detections, context, images_or_sizes,
                                               ground_truth)]


def _per_view(detections: Sequence[Sequence[Detection]], context: DetectionContext,
              images_or_sizes: Sequence, ground_truth: Sequence[GroundTruthBoxes] | None
              ) -> list[tuple[np.ndarray, np.ndarray, GroundTruthBoxes]]:
    """Per view, the detections' (K, 4) boxes and (K,) scores with the view's ground truth
    (``ground_truth``, else :func:`view_ground_truth`); ValueError on a view-count mismatch."""
    gts = list(ground_truth) if ground_truth is not None else view_ground_truth(
        context, images_or_sizes)
    if len(gts) != len(detections):
        raise ValueError(f"detections: expected {len(gts)} views, got {len(detections)}")
    return [(*detections_to_arrays(list(dets))[:2], gt) for dets, gt in zip(detections, gts)]


# --------------------------------------------------------------------------- timing


@dataclass
class DetectorTiming:
    """CPU timing of :meth:`LearnedDetector.detect` (preprocessing + network + decoding).

    Fields:
        ms_per_view: median wall time per view, ms.
        cpu_ms_per_view: median process CPU time per view, ms (close to the wall time of an
            idle core when other processes compete for it).
        views, image_size: views per call and their (W, H).
        threads: torch intra-op threads. iterations: timed calls.
    """

    ms_per_view: float
    cpu_ms_per_view: float
    views: int
    image_size: tuple[int, int]
    threads: int
    iterations: int


def benchmark_detector(detector: LearnedDetector | None = None, *, views: int = 4,
                       image_size: tuple[int, int] = (640, 512), threads: int = 1,
                       iterations: int = 10, warmup: int = 2, seed: int = 0,
                       images: Sequence[np.ndarray] | None = None,
                       config: LearnedDetectorConfig | None = None) -> DetectorTiming:
    """Time a detector on ``views`` gray views of ``image_size`` with ``threads`` threads.

    Args:
        detector: default = an untrained default :class:`CenterNet` (same cost as trained)
            behind ``config`` (default: :class:`LearnedDetectorConfig`'s, on the CPU).
        images: views to use (default: random-noise views, the worst case for decoding).
    """
    prev = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        if detector is None:
            torch.manual_seed(seed)
            detector = LearnedDetector.from_model(
                CenterNet(CenterNetConfig()), PreprocessConfig(train_width=image_size[0]), 0,
                config or LearnedDetectorConfig(device="cpu"))
        if images is None:
            rng = np.random.default_rng(seed)
            images = [rng.integers(0, 256, (image_size[1], image_size[0]), dtype=np.uint8)
                      for _ in range(views)]
        ctx = DetectionContext(class_id=detector.network(None).class_id)
        for _ in range(warmup):
            detector.detect(images, ctx)
        wall, cpu = [], []
        for _ in range(iterations):
            t0, c0 = time.perf_counter(), time.process_time()
            detector.detect(images, ctx)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    finally:
        torch.set_num_threads(prev)
    n = len(images)
    h, w = np.asarray(images[0]).shape[:2]
    return DetectorTiming(ms_per_view=1e3 * statistics.median(wall) / n,
                          cpu_ms_per_view=1e3 * statistics.median(cpu) / n, views=n,
                          image_size=(int(w), int(h)), threads=int(threads),
                          iterations=int(iterations))


def _main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(description="Time the learned detector on one CPU thread.")
    p.add_argument("--weights", default=None, help="a detector checkpoint (default: an "
                   "untrained default network, same cost)")
    p.add_argument("--views", type=int, default=4)
    p.add_argument("--size", type=int, nargs=2, default=(640, 512), metavar=("W", "H"))
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--iterations", type=int, default=10)
    p.add_argument("--flip-test", action=argparse.BooleanOptionalAction,
                   default=LearnedDetectorConfig.flip_test,
                   help="run the mirrored views too (LearnedDetectorConfig.flip_test)")
    a = p.parse_args(argv)
    cfg = LearnedDetectorConfig(weights=a.weights or "pretrained", device="cpu",
                                flip_test=a.flip_test)
    det = LearnedDetector(cfg) if a.weights else None
    t = benchmark_detector(det, views=a.views, image_size=tuple(a.size), threads=a.threads,
                           iterations=a.iterations, config=cfg)
    print(f"learned detector: {t.ms_per_view:.1f} ms/view wall, {t.cpu_ms_per_view:.1f} ms/view "
          f"CPU ({t.views} views of {t.image_size[0]}x{t.image_size[1]}, {t.threads} thread(s), "
          f"flip test {'on' if a.flip_test else 'off'}, median of {t.iterations})")


if __name__ == "__main__":
    _main()
