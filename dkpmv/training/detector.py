"""Training the built-in CenterNet detector on synthetic renders (scripts/train_detector.py).

One detector per object (one heatmap class), trained on the object's synthetic training set
(``<data.root>/<Obj>_synthetic``, DESIGN.md §5, rendered first when missing, as for the
keypoint network: :func:`dkpmv.training.data.ensure_training_set`). Whole scenes (piles)
are held out for validation. Training samples are augmented canvases of single frames
(:mod:`dkpmv.training.detector_samples`); validation runs the detector on the full held-out
views at their native resolution and scores pooled AP50, recall and precision of the valid
objects (:mod:`dkpmv.training.detector_eval`); ``best.pt`` maximises AP50.

Loop, schedule, time budget (the LR follows the elapsed budget fraction, so a time-stopped
run ends annealed), checkpoints and exact resume are the shared
:class:`~dkpmv.training.loop.Trainer`'s. A checkpoint holds ``kind``, ``model``,
``model_config``, ``preprocess``, ``object``, ``class_id`` (what
:class:`dkpmv.detection.learned.LearnedDetector` needs) plus the loop's state. Single
process (no DDP).
"""

from __future__ import annotations

import math
import os
from typing import Any

import torch
from torch import nn

from dkpmv.configs import typed_config
from dkpmv.detection.centernet import (
    CenterNet,
    CenterNetConfig,
    PreprocessConfig,
    centernet_loss,
    checkpoint_entries,
    config_dict,
)
from dkpmv.eval.detection_metrics import DetectionSummary
from dkpmv.training.data import (
    ensure_training_set,
    run_object,
    run_sensor,
    split_training_frames,
    training_set_dir,
)
from dkpmv.training.detector_config import DetectorDataConfig, DetectorTrainerConfig
from dkpmv.training.detector_eval import evaluate_detector
from dkpmv.training.detector_samples import DetectionFrameDataset
from dkpmv.training.loop import Trainer, TrainResult

__all__ = ["DetectorTrainer", "train_detector"]

_TARGETS = ("heatmap", "weight", "size", "offset", "reg_mask")


class DetectorTrainer(Trainer):
    """The detector's :class:`~dkpmv.training.loop.Trainer` (configs/train_detector.yaml)."""

    trainer_config = DetectorTrainerConfig
    distributed = False
    best_key = "best_ap50"
    higher_is_better = True
    progress_label = "detector"
    throughput_key = "train/images_per_s"

    def build(self, ckpt: dict | None) -> None:
        cfg, tcfg = self.cfg, self.tcfg
        self.data = data = typed_config(DetectorDataConfig, cfg.get("data"), "data")
        self.model_config = typed_config(CenterNetConfig, cfg.get("model"), "model")
        self.obj, models_root = run_object(cfg)
        obj = self.obj
        self.object_name = obj.name
        sensor = run_sensor(cfg)
        ensure_training_set(data, obj, sensor, data_seed=tcfg.seed, models_root=models_root)
        obj_dir = training_set_dir(data, obj, sensor)
        train_frames, self.val_frames, self.split = split_training_frames(
            obj_dir, sensor, data.val_fraction, tcfg.seed, ckpt.get("data_split") if ckpt else None)
        if not train_frames or not self.val_frames:
            raise ValueError(f"{obj_dir}: {len(train_frames)} training / {len(self.val_frames)} "
                             f"validation frames (whole scenes are held out, data.val_fraction="
                             f"{data.val_fraction}); render more scenes")
        width = int(train_frames[0][1].load_image().shape[1])
        self.preprocess = PreprocessConfig(grayscale=self.model_config.in_channels == 1,
                                           size_divisor=self.model_config.size_divisor,
                                           train_width=width)
        self.train_set = DetectionFrameDataset(train_frames, data, self.model_config,
                                               self.preprocess, tcfg.seed,
                                               frame_cache_mb=float(data.frame_cache_mb))

    def make_model(self) -> nn.Module:
        return CenterNet(self.model_config)

    def model_config_dict(self) -> dict:
        return config_dict(self.model_config)

    def losses(self, batch: dict[str, torch.Tensor]) -> Any:
        with self.autocast():
            out = self.train_net(batch["image"])
        return centernet_loss(out, {k: batch[k] for k in _TARGETS + ("shift",) if k in batch},
                              self.model_config)

    def step_scalars(self, losses: Any, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        return {"train/objects_per_image": losses.num_objects / batch["image"].shape[0]}

    def evaluate(self, at_step: int) -> DetectionSummary:
        t = self.tcfg
        summary, panels = evaluate_detector(
            self.model, self.val_frames, self.preprocess,
            valid_visibility=self.data.valid_visibility, score_threshold=t.val_score_threshold,
            min_score=t.val_min_score, nms_iou=t.val_nms_iou, max_views=t.val_max_views,
            panels=t.num_panels, device=self.device)
        if panels is not None:
            self.writer.add_images("val/detections_gt_green_pred_red", panels, at_step,
                                   dataformats="NHWC")
        return summary

    def selection_score(self, metrics: DetectionSummary) -> float:
        return metrics.ap50 if math.isfinite(metrics.ap50) else -1.0  # no valid objects

    def checkpoint_entries(self) -> dict[str, Any]:
        return checkpoint_entries(self.model, self.preprocess, self.obj.name,
                                  self.obj.obj_id - 1)

    def describe(self) -> str:
        return (f"the {self.obj.name} detector: {len(self.train_set)} train / "
                f"{len(self.val_frames)} val views, canvas {self.data.train_size}")

    def describe_validation(self, m: DetectionSummary) -> str:
        return (f"step {self.step}: val AP50 {m.ap50:.3f}, recall {m.recall:.3f}, precision "
                f"{m.precision:.3f} (best AP50 {self.best:.3f})")


def train_detector(cfg: Any, *, run_dir: str | os.PathLike | None = None) -> TrainResult:
    """Train the CenterNet detector for one object as configured by configs/train_detector.yaml.

    Args:
        cfg: the composed Hydra config (or a plain mapping of the same shape).
        run_dir: output folder; default ``cfg.run_dir``, else the Hydra run dir.

    Writes ``last.pt`` / ``best.pt`` (see the module docstring), ``tb/`` TensorBoard
    events (train/loss terms, lr, val/ap50, val/recall, ..., val/detections images) and
    ``metrics.json``. ``best`` of the result is the validation AP50 of best.pt.
    """
    return DetectorTrainer(cfg, run_dir).run()
