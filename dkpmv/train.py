"""Training KeypointNet-SAT on synthetic crops: the loop that ``scripts/train.py`` runs.

One model per object, trained on crops of the synthetic training set
(``<data.root>/<Obj>_synthetic``, DESIGN.md §5) with the contract-5 loss, AdamW, linear
warm-up + cosine decay, gradient clipping and mixed precision on CUDA. Validation on
held-out synthetic *scenes* measures keypoint error in crop and image pixels, the fraction
within one and two grid cells, ROI-bit accuracy, and the same errors against the
symmetry-aware minimum over all equivalent label sets, so ``sat=true`` and ``sat=false``
runs of a symmetric object are comparable.

Exact resumption: batch ``b`` of a run is a pure function of ``(seed, b)``
(:class:`ResumableBatchSampler`), and a checkpoint holds the model, optimiser, scheduler,
grad scaler, step, best metric and every RNG state, so a run stopped at step k and resumed
ends, on CPU, with the same weights as one that never stopped (``tests/test_train.py``).

Distributed: under ``torchrun`` (``WORLD_SIZE`` > 1) the same function joins the process
group (gloo on CPU, NCCL on CUDA), shards every global batch over the ranks, and only rank
0 logs, validates and writes checkpoints.

Only this module (and ``scripts/``) sees the Hydra cfg: it converts it into the typed
configs the components take (:class:`TrainerConfig`, :class:`DataConfig`, the model's
``KeypointNetConfig`` and the dataset's ``CropConfig``).
"""

from __future__ import annotations

import dataclasses
import datetime
import logging
import math
import os
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from dkpmv.models.calibration import ConfidenceCalibration, fit_confidence_calibration
from dkpmv.models.config import LossConfig
from dkpmv.train_utils import (
    EpochItems,
    ResumableBatchSampler,
    budget_step,
    log_scalars,
    make_dataclass,
    resolve_device,
    resolve_run_dir,
    resume_path,
    rng_state,
    save_checkpoint_atomic,
    seed_everything,
    set_rng_state,
    to_container,
    warmup_cosine_factor,
)

__all__ = [
    "TrainerConfig",
    "DataConfig",
    "TrainConfig",
    "TrainResult",
    "KeypointMetrics",
    "ResumableBatchSampler",
    "warmup_cosine_factor",
    "budget_step",
    "evaluate_keypoints",
    "draw_keypoint_panels",
    "save_checkpoint_atomic",
    "ensure_training_set",
    "training_set_dir",
    "train",
    "register_configs",
]

log = logging.getLogger(__name__)


# --------------------------------------------------------------------------------------
# Typed configs (they back configs/train.yaml through the ConfigStore)
# --------------------------------------------------------------------------------------


@dataclass
class TrainerConfig:
    """Optimisation, logging and checkpointing of one training run.

    Attributes:
        max_steps: optimiser steps of the whole run (defines the LR schedule).
        batch_size: crops per step *per process* (global batch = batch_size x world size).
        lr: peak learning rate of AdamW.
        weight_decay: AdamW decoupled weight decay.
        warmup_steps: linear warm-up from 0 to ``lr``.
        min_lr_ratio: the cosine decays from ``lr`` to ``min_lr_ratio * lr`` at max_steps.
        betas: AdamW betas.
        grad_clip: max global L2 norm of the gradients; <= 0 disables clipping.
        amp: mixed precision on CUDA (ignored on CPU, where training is float32).
        amp_dtype: "bfloat16" (no loss scaling) or "float16" (with a GradScaler); bfloat16
            falls back to float16 on GPUs without bf16 support.
        num_workers: DataLoader worker processes (0 = load in the main process).
        num_threads: intra-op CPU threads of torch (``torch.set_num_threads``); None =
            torch's default. On a loaded machine 1 can be 10-100x faster than spinning
            OpenMP threads that compete for the same cores.
        log_every: steps between scalar logs (loss per level, LR, throughput).
        val_every: steps between validations (and best.pt updates); 0 = only at the end.
        ckpt_every: steps between last.pt writes; 0 = only at the end.
        max_time_min: wall-clock budget of this invocation's training loop in minutes
            (data rendering and setup not counted); training validates, checkpoints and
            stops when it is spent. None = no limit.
        time_schedule: with ``max_time_min``, the LR schedule follows the larger of the
            step and the elapsed fraction of the budget (:func:`budget_step`), so a run
            stopped by time ends at the annealed LR; False = by step only (the run stops
            wherever the schedule is when the time runs out). Runs with a budget are then
            not bit-exact on resume (the schedule depends on wall time).
        stop_at_step: end this invocation after this step, checkpointing, without changing
            the schedule (chunked training on preemptible machines; continue with
            ``resume=true``). None = run to max_steps.
        seed: seeds model init, data order, augmentation and dropout.
        device: "auto" (cuda when present, else cpu), "cpu", "cuda" or "cuda:<i>".
        num_panels: validation crops drawn to TensorBoard with true vs predicted keypoints.
        val_batch_size: crops per validation batch (None = batch_size).
        val_max_crops: cap on validation crops (None = the whole validation split).
        deterministic: ask torch for deterministic kernels (slower on GPU).
    """

    max_steps: int = 20000
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 500
    min_lr_ratio: float = 0.01
    betas: tuple[float, float] = (0.9, 0.999)
    grad_clip: float = 5.0
    amp: bool = True
    amp_dtype: str = "bfloat16"
    num_workers: int = 2
    num_threads: int | None = None
    log_every: int = 20
    val_every: int = 500
    ckpt_every: int = 500
    max_time_min: float | None = None
    time_schedule: bool = True
    stop_at_step: int | None = None
    seed: int = 0
    device: str = "auto"
    num_panels: int = 8
    val_batch_size: int | None = None
    val_max_crops: int | None = None
    deterministic: bool = False

    def __post_init__(self) -> None:
        for name in ("max_steps", "batch_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"trainer.{name}: expected >= 1, got {getattr(self, name)}")
        for name in ("warmup_steps", "num_workers", "log_every", "val_every", "ckpt_every"):
            if int(getattr(self, name)) < 0:
                raise ValueError(f"trainer.{name}: expected >= 0, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"trainer.lr: expected > 0, got {self.lr}")
        if not 0.0 <= self.min_lr_ratio <= 1.0:
            raise ValueError(f"trainer.min_lr_ratio: expected in [0, 1], got {self.min_lr_ratio}")
        if self.amp_dtype not in ("bfloat16", "float16"):
            raise ValueError(
                f"trainer.amp_dtype: expected 'bfloat16' or 'float16', got {self.amp_dtype!r}")
        if self.device != "auto" and not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ValueError("trainer.device: expected 'auto', 'cpu', 'cuda' or 'cuda:<i>', "
                             f"got {self.device!r}")
        if self.stop_at_step is not None and int(self.stop_at_step) < 1:
            raise ValueError(
                f"trainer.stop_at_step: expected >= 1 or null, got {self.stop_at_step}")


@dataclass
class DataConfig:
    """Where the training crops come from and how they are made.

    Attributes:
        root: folder holding the ``<Obj>_synthetic`` training sets (relative to the CWD;
            ``<Obj>_synthetic_<sensor>`` for a sensor other than the Ensenso).
        models_root: folder with real ``<Obj>.stl`` meshes; None = procedural CAD models.
        num_keypoints: N, the FPS model keypoints the network predicts; None = the model
            config's value.
        crop_size: crop side in pixels; None = the model config's value.
        levels: bit levels L of the 2^L grid; None = the model config's value.
        val_fraction: fraction of the *scenes* held out for validation (at least one).
        enlarge: crop side / box side.
        jitter: box jitter magnitude of training crops (centre shift and side scale, see
            ``CropConfig.jitter``); validation crops are never jittered.
        augment: photometric augmentation of training crops; validation crops never.
        min_visibility: instances less visible than this are not used.
        n_continuous: steps per continuous symmetry axis for SAT labels and the
            symmetry-aware validation error.
        render_if_missing: render a small training set when the object's training folder
            has no complete frame.
        render_scenes: scenes of that small set.
        render_views: views per scene of that small set.
        render_scale: image resolution scale of that small set (CPU-friendly).
        render_workers: renderer processes for that small set.
        render_engine: further ``dkpmv.data.synthetic.config.EngineConfig`` fields for that
            small set (nested, e.g. ``{scene: {max_instances: 8}}``).
        crop_overrides: further ``dkpmv.data.crops.CropConfig`` fields (e.g.
            ``jitter_scale``, ``augmentation``), passed through verbatim.
    """

    root: str = "data/synthetic"
    models_root: str | None = None
    num_keypoints: int | None = None
    crop_size: int | None = None
    levels: int | None = None
    val_fraction: float = 0.1
    enlarge: float = 1.5
    jitter: float = 0.1
    augment: bool = True
    min_visibility: float = 0.2
    n_continuous: int = 360
    render_if_missing: bool = True
    render_scenes: int = 20
    render_views: int = 4
    render_scale: float = 0.5
    render_workers: int = 2
    render_engine: dict[str, Any] = field(default_factory=dict)
    crop_overrides: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"data.val_fraction: expected in (0, 1), got {self.val_fraction}")
        if self.num_keypoints is not None and int(self.num_keypoints) < 1:
            raise ValueError(f"data.num_keypoints: expected >= 1 or null, got {self.num_keypoints}")


@dataclass
class TrainConfig:
    """Schema of configs/train.yaml (object/model/sensor are their groups' own nodes).

    Attributes:
        object: the ``configs/object`` node (``name`` = short object name).
        model: the ``configs/model`` node (fields of ``KeypointNetConfig``).
        sensor: the ``configs/sensor`` node.
        sat: symmetry-aware training labels (canonical pose) for symmetric objects.
        gnn: node update of the keypoint graph, "attention" or "edgeconv"; overrides the
            model node's choice.
        resume: false, true (``<run_dir>/last.pt``) or a checkpoint path.
        run_dir: stable output folder; None = the Hydra run dir.
        loss: the loss weights (``dkpmv.models.LossConfig``).
    """

    object: Any = None
    model: Any = None
    sensor: Any = None
    sat: bool = True
    gnn: str = "attention"
    resume: Any = False
    run_dir: str | None = None
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    data: DataConfig = field(default_factory=DataConfig)
    loss: LossConfig = field(default_factory=LossConfig)


def register_configs() -> None:
    """Register :class:`TrainConfig` as ``train_schema`` so typos fail at composition."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.data.sensors import register_configs as register_sensors

    ConfigStore.instance().store(name="train_schema", node=TrainConfig)
    register_sensors()


# --------------------------------------------------------------------------------------
# Data order and learning-rate schedule
# --------------------------------------------------------------------------------------






# --------------------------------------------------------------------------------------
# Validation metrics
# --------------------------------------------------------------------------------------


@dataclass
class KeypointMetrics:
    """Keypoint accuracy of a model on a set of crops.

    Errors are Euclidean distances between the predicted keypoint (the decoded cell
    centre) and its label, over the keypoints whose label lies inside the crop (ROI bit
    1). ``*_img_px`` are the same errors in image pixels (crop px x side / size). "Within
    k cells" counts errors <= k x cell, with cell = crop_size / 2^L the finest grid cell.

    The ``sym_*`` fields measure the same errors against the symmetry-aware labels: for
    each crop the keypoints are re-projected under ``T_cam_obj_raw @ S`` for every
    symmetry S of the object (and the training labels themselves, one such set), and the
    label set with the smallest mean error is kept. They equal
    the plain fields for an object without symmetries trained with the raw pose, and
    are what makes a ``sat=false`` and a ``sat=true`` run comparable (their training
    labels differ, the symmetric minimum does not). None when no symmetries were given.

    Attributes:
        num_crops: crops evaluated.
        num_keypoints: keypoints with label inside the crop (error denominators).
        err_px_mean, err_px_median: crop-pixel error vs the training labels.
        err_img_px_mean, err_img_px_median: image-pixel error vs the training labels.
        within_1_cell, within_2_cells: fraction of errors <= 1 and <= 2 cells.
        roi_accuracy: fraction of all (crop, keypoint) ROI bits predicted correctly.
        bit_accuracy: per level, fraction of x and y bits correct (ROI keypoints only).
        sym_err_px_mean, sym_err_px_median, sym_err_img_px_mean, sym_err_img_px_median,
        sym_within_1_cell, sym_within_2_cells: as above, vs the symmetry-aware minimum.
        sym_roi_accuracy: ROI accuracy against the chosen symmetric label set.
        calibration: noise scale vs the network's confidence, fitted on the keypoints
            labelled and predicted inside the crop (symmetry-aware errors where available;
            :mod:`dkpmv.models.calibration`); not part of :meth:`scalars`.
        panels: when asked for, the first crops' "image" (P,3,S,S), "true" / "pred"
            (P,N,2) crop px, "roi_true" / "roi_pred" (P,N) bool, for
            :func:`draw_keypoint_panels`; None otherwise (not part of :meth:`scalars`).
    """

    num_crops: int
    num_keypoints: int
    err_px_mean: float
    err_px_median: float
    err_img_px_mean: float
    err_img_px_median: float
    within_1_cell: float
    within_2_cells: float
    roi_accuracy: float
    bit_accuracy: list[float]
    sym_err_px_mean: float | None = None
    sym_err_px_median: float | None = None
    sym_err_img_px_mean: float | None = None
    sym_err_img_px_median: float | None = None
    sym_within_1_cell: float | None = None
    sym_within_2_cells: float | None = None
    sym_roi_accuracy: float | None = None
    panels: dict[str, np.ndarray] | None = field(default=None, repr=False, compare=False)
    calibration: ConfidenceCalibration | None = field(default=None, repr=False, compare=False)

    def scalars(self) -> dict[str, float]:
        """Flat name -> float (levels as ``bit_accuracy/l<i>``), Nones left out."""
        out: dict[str, float] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None or f.name in ("panels", "calibration"):
                continue
            if isinstance(v, list):
                out.update({f"{f.name}/l{i}": float(x) for i, x in enumerate(v)})
            else:
                out[f.name] = float(v)
        return out

    @property
    def selection_error(self) -> float:
        """The error best.pt minimises: symmetry-aware when available, else plain."""
        return self.sym_err_px_mean if self.sym_err_px_mean is not None else self.err_px_mean


def _project_to_crop(points_obj: torch.Tensor, T_cam_obj: torch.Tensor, K: torch.Tensor,
                     crop: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Project (N,3) object points under (B,M,4,4) poses into crop pixels (B,M,N,2).

    Returns the crop pixels and a (B,M,N) mask of points in front of the camera and
    inside the crop's extent [-0.5, size - 0.5).
    """
    R, t = T_cam_obj[..., :3, :3], T_cam_obj[..., :3, 3]
    x_cam = torch.einsum("bmij,nj->bmni", R, points_obj) + t[:, :, None, :]
    z = x_cam[..., 2]
    x_img = torch.einsum("bij,bmnj->bmni", K, x_cam)
    uv = x_img[..., :2] / z.clamp_min(1e-9)[..., None]
    cx, cy, side, size = (crop[:, i][:, None, None] for i in range(4))
    scale = size / side
    u = (uv[..., 0] + 0.5 - (cx - side / 2)) * scale - 0.5
    v = (uv[..., 1] + 0.5 - (cy - side / 2)) * scale - 0.5
    uv_crop = torch.stack([u, v], dim=-1)
    inside = (z > 0) & (uv_crop >= -0.5).all(-1) & (uv_crop < (size - 0.5)[..., None]).all(-1)
    return uv_crop, inside


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


@torch.no_grad()
def evaluate_keypoints(
    model: nn.Module,
    loader: Any,
    *,
    keypoints_3d: np.ndarray | torch.Tensor | None = None,
    symmetries: np.ndarray | torch.Tensor | None = None,
    device: torch.device | str | None = None,
    max_crops: int | None = None,
    panels: int = 0,
) -> KeypointMetrics:
    """Keypoint accuracy of ``model`` over the contract-4 batches of ``loader``.

    Args:
        model: a contract-5 network (``KeypointNetSAT`` or DDP around it); run in eval
            mode and restored to its previous mode afterwards.
        loader: iterable of dicts with "image" (B,3,S,S), "keypoints" (B,N,2), "roi"
            (B,N), "codes" (B,N,2,L), "crop" (B,4), "K" (B,3,3), "T_cam_obj_raw" (B,4,4).
        keypoints_3d: (N, 3) mm model keypoints; with ``symmetries`` enables ``sym_*``.
        symmetries: (M, 4, 4) the object's symmetry group (identity included).
        device: where to run; None = the model's device.
        max_crops: stop after this many crops (None = all).
        panels: also keep the first ``panels`` crops' images, labels and predictions in
            ``KeypointMetrics.panels`` (for :func:`draw_keypoint_panels`).
    """
    net = _unwrap(model)
    was_training = net.training
    net.eval()
    if device is None:
        device = next(net.parameters()).device
    device = torch.device(device)
    use_sym = keypoints_3d is not None and symmetries is not None
    if use_sym:
        kp3 = torch.as_tensor(np.asarray(keypoints_3d), dtype=torch.float64)
        sym = torch.as_tensor(np.asarray(symmetries), dtype=torch.float64)
        if kp3.ndim != 2 or kp3.shape[1] != 3:
            raise ValueError(f"keypoints_3d: expected shape (N, 3), got {tuple(kp3.shape)}")
        if sym.ndim != 3 or sym.shape[1:] != (4, 4):
            raise ValueError(f"symmetries: expected shape (M, 4, 4), got {tuple(sym.shape)}")

    errs, errs_img, sym_errs, sym_errs_img = [], [], [], []
    cal_conf, cal_err, cal_sym_conf, cal_sym_err = [], [], [], []
    roi_hits = roi_total = sym_roi_hits = 0
    bit_hits: torch.Tensor | None = None
    bit_total = 0
    cell = None
    n_crops = 0
    panel_parts: dict[str, list[np.ndarray]] = {k: [] for k in
                                                ("image", "true", "pred", "roi_true", "roi_pred")}
    try:
        for batch in loader:
            if max_crops is not None and n_crops >= max_crops:
                break
            images = batch["image"].to(device)
            out = net(images, None)
            pred = out.keypoints_crop.detach().double().cpu()            # (B,N,2)
            roi_pred = (out.roi_logits.detach().float().cpu() > 0)        # (B,N)
            conf = out.confidence.detach().float().cpu()                  # (B,N)
            bits_pred = (out.bit_logits.detach().float().cpu() > 0)       # (B,N,2,L')
            true = batch["keypoints"].double()
            roi_true = batch["roi"] > 0.5
            codes = batch["codes"] > 0.5                                   # (B,N,2,L)
            crop = batch["crop"].double()
            B, N, _, L = codes.shape
            size, side = crop[:, 3], crop[:, 2]
            if cell is None:
                cell = float(size[0]) / 2**L
            img_per_crop = (side / size)[:, None]                          # (B,1)

            err = torch.linalg.norm(pred - true, dim=-1)                   # (B,N)
            errs.append(err[roi_true])
            errs_img.append((err * img_per_crop)[roi_true])
            cal_conf.append(conf[roi_true & roi_pred])
            cal_err.append(err[roi_true & roi_pred])
            roi_hits += int((roi_pred == roi_true).sum())
            roi_total += roi_true.numel()
            Lp = min(L, bits_pred.shape[-1])
            hit = (bits_pred[..., :Lp] == codes[..., :Lp]) & roi_true[..., None, None]
            hits_l = hit.sum(dim=(0, 1, 2))
            bit_hits = hits_l if bit_hits is None else bit_hits + hits_l
            bit_total += int(roi_true.sum()) * 2

            if use_sym:
                T_raw = batch["T_cam_obj_raw"].double()
                poses = T_raw[:, None] @ sym[None]                          # (B,M,4,4)
                uv_s, in_s = _project_to_crop(kp3, poses, batch["K"].double(), crop)
                # The training labels are one of the equivalent label sets (exactly, also
                # for a continuous axis solved in closed form): include them.
                uv_s = torch.cat([true[:, None], uv_s], dim=1)              # (B,1+M,N,2)
                in_s = torch.cat([roi_true[:, None], in_s], dim=1)
                e_s = torch.linalg.norm(pred[:, None] - uv_s, dim=-1)       # (B,M,N)
                cnt = in_s.sum(-1)
                mean_s = torch.where(cnt > 0, (e_s * in_s).sum(-1) / cnt.clamp_min(1),
                                     torch.full_like(e_s[..., 0], math.inf))
                best = mean_s.argmin(dim=1)                                 # (B,)
                ar = torch.arange(B)
                e_b, in_b = e_s[ar, best], in_s[ar, best]                   # (B,N)
                sym_errs.append(e_b[in_b])
                sym_errs_img.append((e_b * img_per_crop)[in_b])
                cal_sym_conf.append(conf[in_b & roi_pred])
                cal_sym_err.append(e_b[in_b & roi_pred])
                sym_roi_hits += int((roi_pred == in_b).sum())

            if panels and sum(len(p) for p in panel_parts["image"]) < panels:
                k = panels - sum(len(p) for p in panel_parts["image"])
                panel_parts["image"].append(batch["image"][:k].float().numpy())
                panel_parts["true"].append(true[:k].numpy())
                panel_parts["pred"].append(pred[:k].numpy())
                panel_parts["roi_true"].append(roi_true[:k].numpy())
                panel_parts["roi_pred"].append(roi_pred[:k].numpy())
            n_crops += B
    finally:
        net.train(was_training)

    if n_crops == 0:
        raise ValueError("loader: yielded no batches to evaluate")

    def _stats(e: list[torch.Tensor], e_img: list[torch.Tensor]) -> dict[str, float]:
        a = torch.cat(e).numpy() if e else np.zeros(0)
        b = torch.cat(e_img).numpy() if e_img else np.zeros(0)
        if a.size == 0:
            nan = float("nan")
            return dict(mean=nan, median=nan, mean_img=nan, median_img=nan, w1=nan, w2=nan,
                        n=0)
        return dict(mean=float(a.mean()), median=float(np.median(a)),
                    mean_img=float(b.mean()), median_img=float(np.median(b)),
                    w1=float((a <= cell).mean()), w2=float((a <= 2 * cell).mean()), n=a.size)

    s = _stats(errs, errs_img)
    metrics = KeypointMetrics(
        num_crops=n_crops, num_keypoints=int(s["n"]),
        err_px_mean=s["mean"], err_px_median=s["median"],
        err_img_px_mean=s["mean_img"], err_img_px_median=s["median_img"],
        within_1_cell=s["w1"], within_2_cells=s["w2"],
        roi_accuracy=roi_hits / max(roi_total, 1),
        bit_accuracy=(bit_hits.double() / max(bit_total, 1)).tolist(),
    )
    if use_sym:
        ss = _stats(sym_errs, sym_errs_img)
        metrics = dataclasses.replace(
            metrics, sym_err_px_mean=ss["mean"], sym_err_px_median=ss["median"],
            sym_err_img_px_mean=ss["mean_img"], sym_err_img_px_median=ss["median_img"],
            sym_within_1_cell=ss["w1"], sym_within_2_cells=ss["w2"],
            sym_roi_accuracy=sym_roi_hits / max(roi_total, 1))
    c, e = (cal_sym_conf, cal_sym_err) if use_sym else (cal_conf, cal_err)
    if c:
        metrics.calibration = fit_confidence_calibration(torch.cat(c).numpy(),
                                                         torch.cat(e).numpy())
    if panels and panel_parts["image"]:
        metrics.panels = {k: np.concatenate(v)[:panels] for k, v in panel_parts.items()}
    return metrics


def draw_keypoint_panels(image: np.ndarray, true: np.ndarray, pred: np.ndarray,
                         roi_true: np.ndarray, roi_pred: np.ndarray, upscale: int = 2
                         ) -> np.ndarray:
    """Crops with labels and error-coloured predictions, drawn by
    :func:`dkpmv.visualize.draw_keypoint_errors` (as ``scripts/show_keypoints.py`` does).

    Labels are cyan rings, predictions dots joined to their labels, coloured by the error
    on the fixed scale of :data:`dkpmv.visualize.ERROR_BOUNDS_CELLS` (<= 1 grid cell green,
    <= 2 yellow, < 4 orange, >= 4 red); each panel's caption is its median error. The cell
    (S / 2^L) is read off the predictions, which are decoded cell centres
    (:func:`dkpmv.visualize.decoded_cell_px`); S / 32 when they are not.

    Args:
        image: (P, 3, S, S) network input (normalised as ``to_network_input``).
        true, pred: (P, N, 2) crop pixels. roi_true, roi_pred: (P, N) bool; a keypoint is
            drawn where its label (ring) or prediction (dot) is inside the crop, and
            scored where both are.
        upscale: integer zoom of the drawn panels.

    Returns:
        (P, S*upscale, S*upscale, 3) uint8 RGB.
    """
    from dkpmv.data.image_ops import INPUT_MEAN, INPUT_STD
    from dkpmv.visualize import decoded_cell_px, draw_keypoint_errors

    if image.ndim != 4 or image.shape[1] != 3:
        raise ValueError(f"image: expected shape (P, 3, S, S), got {image.shape}")
    rgb = np.clip(np.rint((image * INPUT_STD + INPUT_MEAN) * 255.0), 0, 255).astype(np.uint8)
    rgb = np.ascontiguousarray(rgb.transpose(0, 2, 3, 1))
    size = rgb.shape[1]
    cell = decoded_cell_px(pred, size) or size / 32
    return np.stack([draw_keypoint_errors(rgb[p], true[p], pred[p], roi_true[p], roi_pred[p],
                                          cell, upscale) for p in range(rgb.shape[0])])


# --------------------------------------------------------------------------------------
# Checkpoints and RNG state
# --------------------------------------------------------------------------------------










# --------------------------------------------------------------------------------------
# Distributed helpers
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Dist:
    rank: int
    world_size: int
    local_rank: int
    initialised_here: bool

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0




def _init_distributed(device_name: str) -> tuple[_Dist, torch.device]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", str(rank)))
    device = resolve_device(device_name, local)
    here = False
    if world > 1 and not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        dist.init_process_group(backend=backend, init_method="env://", rank=rank,
                                world_size=world, timeout=datetime.timedelta(minutes=30))
        here = True
    return _Dist(rank, world, local, here), device


def _any_rank(flag: bool, d: _Dist, device: torch.device) -> bool:
    """True on every rank when ``flag`` is true on any rank."""
    if not d.enabled:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item() > 0)


def _max_over_ranks(value: float, d: _Dist, device: torch.device) -> float:
    """The largest ``value`` over the ranks (the value itself without DDP)."""
    if not d.enabled:
        return value
    t = torch.tensor([float(value)], device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return float(t.item())




def _gather_objects(obj: Any, d: _Dist) -> list[Any]:
    if not d.enabled:
        return [obj]
    out: list[Any] = [None] * d.world_size
    dist.all_gather_object(out, obj)
    return out


# --------------------------------------------------------------------------------------
# From the Hydra cfg to the components
# --------------------------------------------------------------------------------------






def training_set_dir(data: DataConfig, obj: Any, sensor: str) -> Path:
    """``<data.root>/<Obj>_synthetic`` (``<Obj>_synthetic_<sensor>`` for a non-default sensor)."""
    from dkpmv.data.sensors import get_sensor
    from dkpmv.data.synthetic.writers import synthetic_dir_name

    return Path(data.root) / synthetic_dir_name(obj.robi_name, get_sensor(sensor))


# --------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------


@dataclass
class TrainResult:
    """What a training run produced.

    Attributes:
        run_dir: output folder (checkpoints, ``tb/`` TensorBoard events, ``metrics.json``).
        last_checkpoint: ``run_dir/last.pt``.
        best_checkpoint: ``run_dir/best.pt`` (lowest validation error), None if never
            validated.
        step: optimiser steps taken in total (including those before a resume).
        start_step: the step this invocation started from (0 unless resumed).
        stopped_early: True when max_time_min or stop_at_step ended the run before
            max_steps.
        best_error_px: validation error of best.pt (``KeypointMetrics.selection_error``).
        final_metrics: validation metrics at the last step (rank 0; None elsewhere).
        last_loss: training loss of the last step.
        crops_per_second: mean training throughput of this invocation, all ranks.
        wall_time_s: wall time of this invocation.
        last_lr: the learning rate of the last optimiser step (the annealed minimum when
            a time budget ended the run with ``time_schedule``).
    """

    run_dir: Path
    last_checkpoint: Path
    best_checkpoint: Path | None
    step: int
    start_step: int
    stopped_early: bool
    best_error_px: float | None
    final_metrics: KeypointMetrics | None
    last_loss: float
    crops_per_second: float
    wall_time_s: float
    last_lr: float = float("nan")


@dataclass
class _Built:
    """Everything :func:`train` derives from the cfg before the loop."""

    trainer: TrainerConfig
    data: DataConfig
    obj: Any
    model_config: Any
    loss_config: Any
    crop_config: Any
    keypoints_3d: np.ndarray
    train_set: Any
    val_set: Any
    split: dict[str, list[str]]






def _checkpoint_payload(model: nn.Module, optimizer: torch.optim.Optimizer, scheduler: Any,
                        scaler: Any, step: int, best: float | None, b: _Built,
                        cfg_dict: dict, rng: list[dict]) -> dict[str, Any]:
    from dkpmv.models import model_checkpoint_entries

    return {
        **model_checkpoint_entries(model, b.obj.name, b.crop_config),
        "loss_config": asdict(b.loss_config),
        "data_split": b.split,
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "scaler": scaler.state_dict(),
        "step": int(step),
        "best_error_px": best,
        "rng": rng,
        "config": cfg_dict,
    }




def train(cfg: Any, *, run_dir: str | os.PathLike | None = None) -> TrainResult:
    """Train KeypointNet-SAT for one object as configured by ``configs/train.yaml``.

    Args:
        cfg: the composed Hydra config (DictConfig or a plain mapping of the same shape).
        run_dir: output folder; default ``cfg.run_dir``, else the Hydra run dir.

    Writes under the run dir (rank 0): ``last.pt`` / ``best.pt`` (contract-5 checkpoints,
    plus optimizer, scheduler, grad scaler, step, best error, per-rank RNG states, the
    resolved config, the world size and the train/val frame split), ``tb/`` TensorBoard
    events and ``metrics.json`` (final and best validation metrics).
    """
    from omegaconf import OmegaConf
    from torch.utils.tensorboard import SummaryWriter
    from tqdm.auto import tqdm

    from dkpmv.models import keypoint_loss

    if not OmegaConf.is_config(cfg):
        cfg = OmegaConf.create(cfg)
    run_path = resolve_run_dir(cfg, run_dir)
    tcfg = make_dataclass(TrainerConfig, cfg.get("trainer"), "trainer")
    d, device = _init_distributed(tcfg.device)
    t_start = time.monotonic()
    try:
        if tcfg.num_threads is not None:
            torch.set_num_threads(int(tcfg.num_threads))
        if tcfg.deterministic:
            torch.use_deterministic_algorithms(True, warn_only=True)
        seed_everything(tcfg.seed)
        resume_from = resume_path(cfg.get("resume"), run_path)
        ckpt = (torch.load(resume_from, map_location="cpu", weights_only=True)
                if resume_from is not None else None)
        b = _build(cfg, tcfg, d, split=ckpt.get("data_split") if ckpt else None,
                   keypoints_3d=ckpt.get("keypoints_3d") if ckpt else None)
        cfg_dict = OmegaConf.to_container(cfg, resolve=True)

        from dkpmv.models import KeypointNetSAT

        model = KeypointNetSAT(b.model_config, b.keypoints_3d).to(device)
        optimizer = torch.optim.AdamW(model.parameters(), lr=tcfg.lr, betas=tuple(tcfg.betas),
                                      weight_decay=tcfg.weight_decay)
        scheduler = torch.optim.lr_scheduler.LambdaLR(
            optimizer, lambda s: warmup_cosine_factor(s, tcfg.max_steps, tcfg.warmup_steps,
                                                      tcfg.min_lr_ratio))
        use_amp = bool(tcfg.amp) and device.type == "cuda"
        amp_dtype = torch.bfloat16 if tcfg.amp_dtype == "bfloat16" else torch.float16
        if use_amp and amp_dtype == torch.bfloat16 and not torch.cuda.is_bf16_supported():
            amp_dtype = torch.float16
        scaler = torch.amp.GradScaler("cuda", enabled=use_amp and amp_dtype == torch.float16)

        step, best = 0, None
        # Per-rank streams for dropout etc.; model init above used the common seed.
        torch.manual_seed(tcfg.seed + 1_000_003 * d.rank)
        if ckpt is not None:
            if ckpt.get("model_config") != asdict(b.model_config):
                raise ValueError(
                    f"resume={resume_from}: the checkpoint's model_config "
                    f"{ckpt.get('model_config')} differs from this run's "
                    f"{asdict(b.model_config)}")
            model.load_state_dict(ckpt["model"])
            optimizer.load_state_dict(ckpt["optimizer"])
            scheduler.load_state_dict(ckpt["scheduler"])
            if ckpt.get("scaler"):  # empty when written without fp16 loss scaling
                scaler.load_state_dict(ckpt["scaler"])
            step, best = int(ckpt["step"]), ckpt.get("best_error_px")
            rngs = ckpt.get("rng") or []
            if d.rank < len(rngs) and len(rngs) == d.world_size:
                set_rng_state(rngs[d.rank])
            else:
                seed_everything(tcfg.seed + 1_000_003 * d.rank + step)
            if d.is_main:
                log.info("resumed from %s at step %d", resume_from, step)
        start_step = step

        net = model
        if d.enabled:
            net = nn.parallel.DistributedDataParallel(
                model, device_ids=[device.index] if device.type == "cuda" else None)

        sampler = ResumableBatchSampler(len(b.train_set), tcfg.batch_size, tcfg.seed,
                                        d.rank, d.world_size, start_batch=step,
                                        with_epoch=True)
        loader_gen = torch.Generator().manual_seed(tcfg.seed)  # keeps the global RNG untouched
        loader = torch.utils.data.DataLoader(
            EpochItems(b.train_set), batch_sampler=sampler, num_workers=tcfg.num_workers,
            pin_memory=device.type == "cuda", generator=loader_gen,
            persistent_workers=False, prefetch_factor=2 if tcfg.num_workers > 0 else None)
        val_loader = torch.utils.data.DataLoader(
            b.val_set, batch_size=tcfg.val_batch_size or tcfg.batch_size, shuffle=False,
            num_workers=tcfg.num_workers, generator=torch.Generator().manual_seed(tcfg.seed))
        symmetries = b.obj.symmetry_transforms(n_continuous=b.data.n_continuous)

        writer = None
        if d.is_main:
            run_path.mkdir(parents=True, exist_ok=True)
            writer = SummaryWriter(str(run_path / "tb"), purge_step=step + 1 if step else None)
            if step == 0:
                writer.add_text("config", "```\n" + OmegaConf.to_yaml(cfg_dict) + "\n```", 0)
            log.info("training %s: %d train / %d val crops, %s, N=%d, S=%d, device %s x%d -> %s",
                     b.obj.name, len(b.train_set), len(b.val_set), b.model_config.gnn,
                     b.model_config.num_keypoints, b.model_config.crop_size, device,
                     d.world_size, run_path)

        def validate(at_step: int) -> KeypointMetrics:
            metrics = evaluate_keypoints(
                net, val_loader, keypoints_3d=b.keypoints_3d, symmetries=symmetries,
                device=device, max_crops=tcfg.val_max_crops, panels=tcfg.num_panels)
            log_scalars(writer, {f"val/{k}": v for k, v in metrics.scalars().items()}, at_step)
            if metrics.panels is not None:
                writer.add_images("val/keypoints_error_coloured",
                                  draw_keypoint_panels(**metrics.panels), at_step,
                                  dataformats="NHWC")
                metrics.panels = None  # keep results and metrics.json small
            return metrics

        def checkpoint(at_step: int, name: str) -> Path:
            rng = _gather_objects(rng_state(), d)
            path = run_path / name
            if d.is_main:
                payload = _checkpoint_payload(net, optimizer, scheduler, scaler, at_step, best,
                                              b, cfg_dict, rng)
                payload["world_size"] = d.world_size
                if metrics is not None and metrics.calibration is not None:
                    # the latest validation's: the solver weights of this network
                    payload["confidence_calibration"] = metrics.calibration.to_dict()
                save_checkpoint_atomic(payload, path)
            return path

        stop_at = min(tcfg.max_steps, tcfg.stop_at_step or tcfg.max_steps)
        bar = tqdm(total=tcfg.max_steps, initial=step, disable=not d.is_main,
                   desc=f"train {b.obj.name}", dynamic_ncols=True, unit="step")
        net.train()
        it = iter(loader)
        last_loss = last_lr = float("nan")
        metrics = None
        stopped_early = False
        crops_seen = 0
        t_loop = t_log = time.monotonic()
        crops_since_log = 0
        time_schedule = tcfg.max_time_min is not None and tcfg.time_schedule
        while step < stop_at:
            batch = next(it)
            batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()
                     if isinstance(v, torch.Tensor)}
            with torch.autocast(device_type=device.type, dtype=amp_dtype, enabled=use_amp):
                out = net(batch["image"], batch["codes"])
                losses = keypoint_loss(out, batch, b.loss_config)
            if not torch.isfinite(losses.total) and not scaler.is_enabled():
                raise FloatingPointError(
                    f"non-finite training loss at step {step + 1}: {losses.as_dict()}")
            optimizer.zero_grad(set_to_none=True)
            scaler.scale(losses.total).backward()
            scaler.unscale_(optimizer)
            if tcfg.grad_clip > 0:
                grad_norm = torch.nn.utils.clip_grad_norm_(net.parameters(), tcfg.grad_clip)
            else:
                grad_norm = torch.linalg.vector_norm(torch.stack(
                    [p.grad.detach().norm() for p in net.parameters() if p.grad is not None]))
            if time_schedule:
                # The LR follows the larger of the step and the elapsed budget fraction
                # (one value for every rank), so a run stopped by time ends annealed.
                elapsed = _max_over_ranks(time.monotonic() - t_loop, d, device)
                pos = budget_step(step, elapsed, tcfg.max_steps, tcfg.max_time_min)
                factor = warmup_cosine_factor(pos, tcfg.max_steps, tcfg.warmup_steps,
                                              tcfg.min_lr_ratio)
                for group in optimizer.param_groups:
                    group["lr"] = tcfg.lr * factor
            lr = last_lr = optimizer.param_groups[0]["lr"]
            scaler.step(optimizer)
            scaler.update()
            scheduler.step()
            step += 1
            n_crops = batch["image"].shape[0] * d.world_size
            crops_seen += n_crops
            crops_since_log += n_crops
            bar.update(1)

            if step % max(tcfg.log_every, 1) == 0 or step == stop_at:
                last_loss = float(losses.total.detach())
            if d.is_main and (step % max(tcfg.log_every, 1) == 0 or step == stop_at):
                now = time.monotonic()
                scalars = losses.as_dict("train/")
                scalars.update({"train/lr": lr, "train/grad_norm": float(grad_norm),
                                "train/crops_per_s": crops_since_log / max(now - t_log, 1e-9)})
                if scaler.is_enabled():
                    scalars["train/amp_scale"] = float(scaler.get_scale())
                log_scalars(writer, scalars, step)
                bar.set_postfix(loss=f"{last_loss:.4f}", lr=f"{lr:.2e}",
                                crops_s=f"{scalars['train/crops_per_s']:.1f}")
                t_log, crops_since_log = now, 0

            out_of_time = (tcfg.max_time_min is not None
                           and time.monotonic() - t_loop > 60.0 * tcfg.max_time_min)
            out_of_time = _any_rank(out_of_time, d, device)
            final = step == stop_at or out_of_time
            if final or (tcfg.val_every and step % tcfg.val_every == 0):
                improved = False
                if d.is_main:  # validation on rank 0 only (no collectives inside)
                    metrics = validate(step)
                    improved = best is None or metrics.selection_error < best
                    best = metrics.selection_error if improved else best
                    writer.flush()
                    log.info("step %d: val err %.3f px (symmetry-aware %.3f), best %.3f", step,
                             metrics.err_px_mean, metrics.selection_error, best)
                if d.enabled:
                    best, improved = _gather_objects((best, improved), d)[0]
                if improved:
                    checkpoint(step, "best.pt")
            if final or (tcfg.ckpt_every and step % tcfg.ckpt_every == 0):
                checkpoint(step, "last.pt")
            if out_of_time and step < stop_at:
                stopped_early = True
                if d.is_main:
                    log.info("max_time_min=%s reached at step %d; last.pt written",
                             tcfg.max_time_min, step)
                break
        stopped_early = stopped_early or step < tcfg.max_steps
        bar.close()
        loop_time = time.monotonic() - t_loop
        if step == start_step:  # nothing to do (already finished): still leave a checkpoint
            checkpoint(step, "last.pt")
        if d.is_main:
            if metrics is None:
                metrics = validate(step)
            writer.close()
            _write_metrics_json(run_path / "metrics.json", step, best, metrics)
        if d.enabled:
            # no rank tears the process group down while another still uses it (a rank
            # that left early made gloo abort the other at exit: SIGABRT, "terminate called")
            dist.barrier()
        best_path = run_path / "best.pt"
        return TrainResult(
            run_dir=run_path, last_checkpoint=run_path / "last.pt",
            best_checkpoint=best_path if best_path.is_file() else None, step=step,
            start_step=start_step, stopped_early=stopped_early, best_error_px=best,
            final_metrics=metrics if d.is_main else None, last_loss=last_loss,
            crops_per_second=crops_seen / max(loop_time, 1e-9),
            wall_time_s=time.monotonic() - t_start, last_lr=last_lr)
    finally:
        if d.initialised_here and dist.is_initialized():
            dist.destroy_process_group()


def _write_metrics_json(path: Path, step: int, best: float | None,
                        metrics: KeypointMetrics | None) -> None:
    import json

    payload = {"step": step, "best_error_px": best,
               "final": metrics.scalars() if metrics is not None else None}
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(payload, indent=2, allow_nan=True))
    os.replace(tmp, path)


def ensure_training_set(data: DataConfig, obj: Any, sensor: str, data_seed: int = 0) -> Path:
    """The object's synthetic training folder, rendering a small set first when it has no
    complete frame (``data.render_if_missing``) -- with a message saying so."""
    from dkpmv.data.robi import list_synthetic_frames

    obj_dir = training_set_dir(data, obj, sensor)
    if obj_dir.is_dir() and list_synthetic_frames(obj_dir):
        return obj_dir
    command = (f"python scripts/render_synthetic.py object={obj.name} split=train "
               f"num_scenes=200 output_root={data.root}")
    if not data.render_if_missing:
        raise FileNotFoundError(
            f"{obj_dir}: no synthetic training frames; render them with `{command}` "
            "or set data.render_if_missing=true")
    msg = (f"{obj_dir} has no synthetic training frames: rendering a small set first "
           f"({data.render_scenes} scenes x {data.render_views} views, resolution scale "
           f"{data.render_scale}). For a full training set run `{command}`.")
    log.warning(msg)
    print(f"[dkpmv.train] {msg}", flush=True)
    from omegaconf import OmegaConf

    from dkpmv.data.synthetic.config import EngineConfig
    from dkpmv.data.synthetic.engine import DatasetConfig, render_dataset

    engine = OmegaConf.merge(
        OmegaConf.structured(EngineConfig),
        {"sensor": sensor, "views": data.render_views, "render": {"scale": data.render_scale}},
        to_container(data.render_engine) or {})
    render_dataset(DatasetConfig(
        object=obj.name, split="train", num_scenes=data.render_scenes, base_seed=data_seed,
        output_root=str(data.root), workers=data.render_workers, models_root=data.models_root,
        engine=OmegaConf.to_object(engine)))
    if not (obj_dir.is_dir() and list_synthetic_frames(obj_dir)):
        raise RuntimeError(f"{obj_dir}: rendering finished but wrote no complete frame")
    return obj_dir




def _build(cfg: Any, tcfg: TrainerConfig, d: _Dist,
           split: Mapping[str, list[str]] | None = None,
           keypoints_3d: Any = None) -> _Built:
    """Typed configs, object, keypoints and the train/val crop datasets of a run.

    ``split`` (a resumed checkpoint's ``data_split``: frame stems) pins the scene split,
    so frames rendered after the run began do not move scenes between train and val;
    ``keypoints_3d`` (its (N, 3) keypoints) pins the labels to the network's keypoints.
    """
    from dkpmv.data.crops import CropConfig, KeypointCropDataset, load_frames, split_frames
    from dkpmv.models import KeypointNetConfig
    from dkpmv.objects import get_object

    data = make_dataclass(DataConfig, cfg.get("data"), "data")
    obj_node = cfg.get("object")
    obj_name = obj_node.get("name") if hasattr(obj_node, "get") else obj_node
    if not obj_name:
        raise ValueError("object: expected an object config with a 'name' (e.g. object=gear)")
    models_root = data.models_root
    if models_root is None and hasattr(obj_node, "get"):
        models_root = obj_node.get("models_root")
    obj = get_object(str(obj_name), models_root)

    model_values = dict(to_container(cfg.get("model")) or {})
    if data.num_keypoints is not None:
        model_values["num_keypoints"] = int(data.num_keypoints)
    if data.crop_size is not None:
        model_values["crop_size"] = int(data.crop_size)
    if data.levels is not None:
        model_values["levels"] = int(data.levels)
    model_config = make_dataclass(KeypointNetConfig, model_values, "model")
    loss_config = make_dataclass(LossConfig, cfg.get("loss"), "loss")
    keypoints_3d = np.asarray(obj.keypoints(model_config.num_keypoints) if keypoints_3d is None
                              else keypoints_3d, dtype=np.float64)

    sensor_node = cfg.get("sensor")
    sensor = str(sensor_node.get("name", "ensenso")) if hasattr(sensor_node, "get") else "ensenso"
    if d.is_main:
        ensure_training_set(data, obj, sensor, data_seed=tcfg.seed)
    if d.enabled:
        dist.barrier()
    obj_dir = training_set_dir(data, obj, sensor)
    frames = load_frames(obj_dir, sensor)
    if split is None:
        train_frames, val_frames = split_frames(frames, data.val_fraction, seed=tcfg.seed)
    else:
        by_stem = {f.stem: (o, f) for o, f in frames}
        missing = sorted((set(split["train"]) | set(split["val"])) - set(by_stem))
        if missing:
            raise FileNotFoundError(
                f"{obj_dir}: frames of the resumed run's data split are missing: "
                f"{missing[:5]}{' ...' if len(missing) > 5 else ''}")
        train_frames = [by_stem[s] for s in split["train"]]
        val_frames = [by_stem[s] for s in split["val"]]

    crop_values = dict(
        crop_size=model_config.crop_size, num_keypoints=model_config.num_keypoints,
        levels=model_config.levels, enlarge=data.enlarge, jitter=data.jitter,
        sat=bool(cfg.get("sat", True)), augment=data.augment,
        min_visibility=data.min_visibility, n_continuous=data.n_continuous, sensor=sensor,
        seed=tcfg.seed)
    crop_values.update(dict(data.crop_overrides))
    crop_config = make_dataclass(CropConfig, crop_values, "data (crop config)")
    val_config = dataclasses.replace(crop_config, augment=False, jitter=0.0)
    train_set = KeypointCropDataset(train_frames, obj, crop_config, keypoints_3d)
    val_set = KeypointCropDataset(val_frames, obj, val_config, keypoints_3d) if val_frames else []
    if len(train_set) == 0 or len(val_set) == 0:
        raise ValueError(
            f"{obj_dir}: {len(train_set)} training / {len(val_set)} validation crops from "
            f"{len(train_frames)} / {len(val_frames)} frames (whole scenes are held out, "
            f"data.val_fraction={data.val_fraction}; instances below data.min_visibility="
            f"{data.min_visibility} are skipped); render more scenes")
    return _Built(tcfg, data, obj, model_config, loss_config, crop_config, keypoints_3d,
                  train_set, val_set, {"train": [f.stem for _, f in train_frames],
                                       "val": [f.stem for _, f in val_frames]})
