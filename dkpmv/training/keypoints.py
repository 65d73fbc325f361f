"""Training KeypointNet-SAT on synthetic crops: what ``scripts/train.py`` runs.

One model per object, trained on crops of the synthetic training set
(``<data.root>/<Obj>_synthetic``, DESIGN.md §5) with the contract-5 loss. Validation on
held-out synthetic *scenes* measures keypoint error in crop and image pixels, the fraction
within one and two grid cells, ROI-bit accuracy, and the same errors against the
symmetry-aware minimum over all equivalent label sets (:mod:`dkpmv.training.metrics`);
``best.pt`` minimises the symmetry-aware mean error.

The loop, schedule, time budget, exact resume and DDP are :class:`~dkpmv.training.loop.
Trainer`'s: a run stopped at step k and resumed ends, on CPU, with the same weights as one
that never stopped. Only this module (and ``scripts/``) sees the Hydra cfg: it converts
it into the typed configs the components take (``KeypointNetConfig``, ``LossConfig``,
the dataset's ``CropConfig``).

A checkpoint holds the contract-5 model keys (:func:`dkpmv.models.model_checkpoint_entries`),
``loss_config``, the latest validation's ``confidence_calibration`` and the loop's state.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from typing import Any

import numpy as np
import torch
from torch import nn

from dkpmv.configs import typed_config
from dkpmv.io import to_container
from dkpmv.models.config import LossConfig
from dkpmv.training.config import DataConfig, KeypointTrainerConfig
from dkpmv.training.data import (
    ensure_training_set,
    run_object,
    run_sensor,
    split_training_frames,
    training_set_dir,
)
from dkpmv.training.distributed import barrier
from dkpmv.training.loop import Trainer, TrainResult
from dkpmv.training.metrics import KeypointMetrics, draw_keypoint_panels, evaluate_keypoints

__all__ = ["KeypointTrainer", "train"]

log = logging.getLogger(__name__)


class KeypointTrainer(Trainer):
    """The keypoint network's :class:`~dkpmv.training.loop.Trainer` (configs/train.yaml)."""

    trainer_config = KeypointTrainerConfig
    distributed = True
    best_key = "best_error_px"
    higher_is_better = False
    progress_label = "train"
    throughput_key = "train/crops_per_s"

    def build(self, ckpt: dict | None) -> None:
        """Typed configs, object, keypoints and the train/val crop datasets.

        A resumed checkpoint's ``data_split`` pins the scene split and its
        ``keypoints_3d`` the labels (the network's keypoints, not a fresh FPS).
        """
        from dkpmv.data.crops import CropConfig, KeypointCropDataset
        from dkpmv.models import KeypointNetConfig

        cfg, tcfg = self.cfg, self.tcfg
        self.data = data = typed_config(DataConfig, cfg.get("data"), "data")
        self.obj, models_root = run_object(cfg)
        obj = self.obj
        self.object_name = obj.name
        model_values = dict(to_container(cfg.get("model")) or {})
        for name in ("num_keypoints", "crop_size", "levels"):
            if getattr(data, name) is not None:
                model_values[name] = int(getattr(data, name))
        self.model_config = typed_config(KeypointNetConfig, model_values, "model")
        self.loss_config = typed_config(LossConfig, cfg.get("loss"), "loss")
        keypoints = ckpt.get("keypoints_3d") if ckpt else None
        self.keypoints_3d = np.asarray(
            obj.keypoints(self.model_config.num_keypoints) if keypoints is None else keypoints,
            dtype=np.float64)

        sensor = run_sensor(cfg)
        if self.d.is_main:
            ensure_training_set(data, obj, sensor, data_seed=tcfg.seed, models_root=models_root)
        barrier(self.d)
        obj_dir = training_set_dir(data, obj, sensor)
        train_frames, val_frames, self.split = split_training_frames(
            obj_dir, sensor, data.val_fraction, tcfg.seed, ckpt.get("data_split") if ckpt else None)
        mc = self.model_config
        crop_values = dict(
            crop_size=mc.crop_size, num_keypoints=mc.num_keypoints, levels=mc.levels,
            enlarge=data.enlarge, jitter=data.jitter, sat=bool(cfg.get("sat", True)),
            augment=data.augment, min_visibility=data.min_visibility,
            n_continuous=data.n_continuous, sensor=sensor, seed=tcfg.seed)
        crop_values.update(dict(data.crop_overrides))
        self.crop_config = typed_config(CropConfig, crop_values, "data (crop config)")
        val_config = dataclasses.replace(self.crop_config, augment=False, jitter=0.0)
        cache = float(data.frame_cache_mb)
        n_val = len(val_frames) / max(len(train_frames) + len(val_frames), 1)
        self.train_set = KeypointCropDataset(train_frames, obj, self.crop_config,
                                             self.keypoints_3d, frame_cache_mb=cache * (1 - n_val))
        self.val_set = (KeypointCropDataset(val_frames, obj, val_config, self.keypoints_3d,
                                            frame_cache_mb=cache * n_val)
                        if val_frames else [])
        if len(self.train_set) == 0 or len(self.val_set) == 0:
            raise ValueError(
                f"{obj_dir}: {len(self.train_set)} training / {len(self.val_set)} validation "
                f"crops from {len(train_frames)} / {len(val_frames)} frames (whole scenes are "
                f"held out, data.val_fraction={data.val_fraction}; instances below "
                f"data.min_visibility={data.min_visibility} are skipped); render more scenes")
        self.symmetries = obj.symmetry_transforms(n_continuous=data.n_continuous)
        self.relabelings = None
        if self.loss_config.symmetry == "min" and obj.symmetric:
            from dkpmv.matching import keypoint_relabelings

            perm = keypoint_relabelings(self.keypoints_3d, self.symmetries)
            if perm is not None:  # a keypoint without an exact partner keeps its own labels
                perm = np.where(perm >= 0, perm, np.arange(perm.shape[1])[None])
                self.relabelings = torch.as_tensor(perm, dtype=torch.long)
        self.val_loader = torch.utils.data.DataLoader(
            self.val_set, batch_size=tcfg.val_batch_size or tcfg.batch_size, shuffle=False,
            num_workers=tcfg.num_workers, generator=torch.Generator().manual_seed(tcfg.seed))

    def make_model(self) -> nn.Module:
        from dkpmv.models import KeypointNetSAT

        return KeypointNetSAT(self.model_config, self.keypoints_3d)

    def model_config_dict(self) -> dict:
        return dataclasses.asdict(self.model_config)

    def stored_model_config(self, ckpt: dict) -> dict:
        """The checkpoint's model config with the fields it predates at their defaults
        (``decoding``: checkpoints before it were read with hard bits, the default)."""
        from dkpmv.models import KeypointNetConfig

        stored = ckpt.get("model_config")
        if not isinstance(stored, dict):
            return stored
        return dataclasses.asdict(typed_config(KeypointNetConfig, stored,
                                               "checkpoint model_config"))

    def amp_dtype(self) -> torch.dtype | None:
        """``trainer.amp_dtype`` on CUDA (bfloat16 falls back to float16 without bf16)."""
        if not (self.tcfg.amp and self.device.type == "cuda"):
            return None
        if self.tcfg.amp_dtype == "bfloat16" and torch.cuda.is_bf16_supported():
            return torch.bfloat16
        return torch.float16

    def losses(self, batch: dict[str, torch.Tensor]) -> Any:
        from dkpmv.models import keypoint_loss

        with self.autocast():
            out = self.train_net(batch["image"], batch["codes"])
            perm = None if self.relabelings is None else self.relabelings.to(out.roi_logits.device)
            return keypoint_loss(out, batch, self.loss_config, perm)

    def evaluate(self, at_step: int) -> KeypointMetrics:
        tcfg = self.tcfg
        metrics = evaluate_keypoints(
            self.net, self.val_loader, keypoints_3d=self.keypoints_3d,
            symmetries=self.symmetries, device=self.device, max_crops=tcfg.val_max_crops,
            panels=tcfg.num_panels)
        if metrics.panels is not None:
            self.writer.add_images("val/keypoints_error_coloured",
                                   draw_keypoint_panels(**metrics.panels), at_step,
                                   dataformats="NHWC")
            metrics.panels = None  # keep results and metrics.json small
        return metrics

    def selection_score(self, metrics: KeypointMetrics) -> float:
        return metrics.selection_error

    def checkpoint_entries(self) -> dict[str, Any]:
        from dkpmv.models import model_checkpoint_entries

        entries = {**model_checkpoint_entries(self.model, self.obj.name, self.crop_config),
                   "loss_config": dataclasses.asdict(self.loss_config)}
        if self.metrics is not None and self.metrics.calibration is not None:
            # the latest validation's: the solver weights of this network
            entries["confidence_calibration"] = self.metrics.calibration.to_dict()
        return entries

    def describe(self) -> str:
        mc = self.model_config
        return (f"{self.obj.name}: {len(self.train_set)} train / {len(self.val_set)} val "
                f"crops, {mc.gnn}, N={mc.num_keypoints}, S={mc.crop_size}")

    def describe_validation(self, m: KeypointMetrics) -> str:
        return (f"step {self.step}: val err {m.err_px_mean:.3f} px (symmetry-aware "
                f"{m.selection_error:.3f}), best {self.best:.3f}")


def train(cfg: Any, *, run_dir: str | os.PathLike | None = None) -> TrainResult:
    """Train KeypointNet-SAT for one object as configured by ``configs/train.yaml``.

    Args:
        cfg: the composed Hydra config (DictConfig or a plain mapping of the same shape).
        run_dir: output folder; default ``cfg.run_dir``, else the Hydra run dir.

    Writes under the run dir (rank 0): ``last.pt`` / ``best.pt`` (contract-5 checkpoints,
    plus optimizer, scheduler, grad scaler, step, best error, per-rank RNG states, the
    resolved config, the world size and the train/val frame split), ``tb/`` TensorBoard
    events and ``metrics.json`` (final and best validation metrics). ``best`` of the
    result is the symmetry-aware mean error of best.pt, crop px.
    """
    return KeypointTrainer(cfg, run_dir).run()
