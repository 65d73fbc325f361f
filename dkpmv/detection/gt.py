"""Ground-truth detector: boxes from instance masks or from the projected model, with
optional simulated detector errors (box jitter, misses, false positives), seeded.

With every noise setting at zero it isolates the pose stages from detection; the paper's
pitfall applies: tables made with it must say ``detector=gt`` (scores inflate).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dkpmv.data.boxes import boxes_from_mask, boxes_from_projection, clip_boxes
from dkpmv.detection.base import Detection, DetectionContext

__all__ = ["GtDetectorConfig", "GtDetector", "SOURCES"]

SOURCES = ("auto", "mask", "projection")


@dataclass(frozen=True)
class GtDetectorConfig:
    """Fields of configs/detector/gt.yaml.

    Fields:
        source: ``"mask"`` (instance masks), ``"projection"`` (mesh vertices projected with K,
            T_cam_world, T_world_obj; ROBI ships no boxes) or ``"auto"`` (masks where the
            view has one, else projection).
        min_visibility: instances whose known visibility in the view is <= this are not
            detected (0 drops only fully hidden ones; NaN/unknown keeps them).
        min_mask_pixels: mask boxes need at least this many pixels.
        jitter_scale: std of the log of the per-axis box size factor (0 = exact sizes).
        jitter_shift: std of the centre shift, as a fraction of the box width/height.
        miss_rate: probability that a true instance is not detected in a view.
        false_positive_rate: expected number of false boxes per view (Poisson).
        true_score_range, false_score_range: scores drawn uniformly from these ranges.
        seed: combined with ``DetectionContext.seed`` and the view index.
    """

    source: str = "auto"
    min_visibility: float = 0.0
    min_mask_pixels: int = 20
    jitter_scale: float = 0.0
    jitter_shift: float = 0.0
    miss_rate: float = 0.0
    false_positive_rate: float = 0.0
    true_score_range: tuple[float, float] = (1.0, 1.0)
    false_score_range: tuple[float, float] = (0.2, 0.8)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise ValueError(
                f"GtDetectorConfig.source: expected one of {SOURCES}, got {self.source!r}"
            )
        if not 0.0 <= self.miss_rate <= 1.0:
            raise ValueError(
                f"GtDetectorConfig.miss_rate: expected in [0, 1], got {self.miss_rate}"
            )
        for name in ("jitter_scale", "jitter_shift", "false_positive_rate"):
            if getattr(self, name) < 0:
                raise ValueError(f"GtDetectorConfig.{name}: expected >= 0")
        for name in ("true_score_range", "false_score_range"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi <= 1.0:
                raise ValueError(f"GtDetectorConfig.{name}: expected 0 <= lo <= hi <= 1")


class GtDetector:
    """Detector from ground truth (see :class:`GtDetectorConfig`)."""

    def __init__(self, config: GtDetectorConfig | None = None, name: str = "gt") -> None:
        self.config = config or GtDetectorConfig()
        self.name = name  # reported in result tables (detector=gt)

    def detect(
        self, images: Sequence[np.ndarray], context: DetectionContext | None = None
    ) -> list[list[Detection]]:
        """Per view, the boxes of the ground-truth instances (plus simulated errors).

        ``context`` must hold ``instance_ids`` and either ``masks`` (source mask/auto) or
        ``K``, ``T_cam_world``, ``T_world_obj`` and ``model_vertices`` (projection).
        """
        if context is None or context.instance_ids is None:
            raise ValueError(
                "context: GtDetector needs DetectionContext.instance_ids "
                "(and masks or poses) of the ground-truth instances"
            )
        ids = np.asarray(context.instance_ids, dtype=np.int64).reshape(-1)
        G = len(ids)
        vis = None
        if context.visibility is not None:
            vis = np.asarray(context.visibility, dtype=np.float64)
            if vis.shape != (G, len(images)):
                raise ValueError(
                    f"context.visibility: expected shape ({G}, {len(images)}), got {vis.shape}"
                )
        out = []
        for v, image in enumerate(images):
            h, w = np.asarray(image).shape[:2]
            rng = np.random.default_rng([self.config.seed, int(context.seed), v])
            boxes = self._true_boxes(v, (w, h), ids, context)
            keep = np.all(np.isfinite(boxes), axis=1)
            if vis is not None:
                with np.errstate(invalid="ignore"):
                    keep &= ~(vis[:, v] <= self.config.min_visibility)
            out.append(self._simulate(boxes, keep, ids, (w, h), context.class_id, rng))
        return out

    def _true_boxes(
        self, v: int, size: tuple[int, int], ids: np.ndarray, ctx: DetectionContext
    ) -> np.ndarray:
        mask = None
        if ctx.masks is not None and v < len(ctx.masks):
            mask = ctx.masks[v]
        source = self.config.source
        if source == "auto":
            source = "mask" if mask is not None else "projection"
        if len(ids) == 0:
            return np.zeros((0, 4))
        if source == "mask":
            if mask is None:
                raise ValueError(
                    f"context.masks[{v}]: source 'mask' needs an instance mask for every view"
                )
            mask = np.asarray(mask)
            mids = ids if ctx.mask_ids is None else np.asarray(ctx.mask_ids, np.int64)
            boxes = boxes_from_mask(mask, mids)
            counts = np.bincount(np.clip(mask.ravel(), 0, None), minlength=int(mids.max()) + 1)
            boxes[counts[mids] < self.config.min_mask_pixels] = np.nan
            return boxes
        missing = [
            n
            for n in ("K", "T_cam_world", "T_world_obj", "model_vertices")
            if getattr(ctx, n) is None
        ]
        if missing:
            raise ValueError(f"context: projected boxes need {', '.join(missing)}")
        T_cam_obj = np.asarray(ctx.T_cam_world)[v] @ np.asarray(ctx.T_world_obj)
        return boxes_from_projection(ctx.model_vertices, np.asarray(ctx.K)[v], T_cam_obj, size)

    def _simulate(self, boxes, keep, ids, size, class_id, rng) -> list[Detection]:
        cfg = self.config
        dets = []
        sizes = boxes[keep, 2:] - boxes[keep, :2]
        hit = keep & (rng.random(len(ids)) >= cfg.miss_rate)
        b = boxes[hit]
        if len(b):
            wh = b[:, 2:] - b[:, :2]
            c = (b[:, 2:] + b[:, :2]) / 2 + rng.normal(size=wh.shape) * cfg.jitter_shift * wh
            wh = wh * np.exp(rng.normal(size=wh.shape) * cfg.jitter_scale)
            b = clip_boxes(np.concatenate([c - wh / 2, c + wh / 2], axis=1), size)
        scores = rng.uniform(*cfg.true_score_range, size=len(b))
        for box, score, gid in zip(b, scores, ids[hit]):
            if np.all(np.isfinite(box)):
                dets.append(Detection(box, int(class_id), float(score), int(gid)))
        n_false = rng.poisson(cfg.false_positive_rate) if cfg.false_positive_rate > 0 else 0
        w, h = size
        for _ in range(n_false):
            if len(sizes):
                wh = sizes[rng.integers(len(sizes))] * rng.uniform(0.7, 1.3, size=2)
            else:
                wh = np.full(2, 0.1 * min(w, h))
            c = rng.uniform([-0.5, -0.5], [w - 0.5, h - 0.5])
            box = clip_boxes(np.concatenate([c - wh / 2, c + wh / 2])[None], size)[0]
            if np.all(np.isfinite(box)):
                dets.append(
                    Detection(box, int(class_id), float(rng.uniform(*cfg.false_score_range)), None)
                )
        order = np.argsort([-d.score for d in dets], kind="stable")
        return [dets[i] for i in order]
