"""The training loop both networks share: :class:`Trainer` (setup / step / validate /
checkpoint) and what a run returns (:class:`TrainResult`).

A subclass says what is trained (:meth:`Trainer.build`, :meth:`Trainer.make_model`), how
a batch becomes losses (:meth:`Trainer.losses`), how it is validated
(:meth:`Trainer.evaluate`, :meth:`Trainer.selection_score`) and what the model part of a
checkpoint is (:meth:`Trainer.checkpoint_entries`); the loop owns the rest, once:

- AdamW, linear warm-up + cosine (:mod:`dkpmv.training.schedule`); with
  ``trainer.max_time_min`` the LR follows the elapsed budget fraction and the run
  validates, checkpoints and stops when the budget is spent;
- gradient clipping, mixed precision on CUDA (a GradScaler for float16);
- exact resume: batch ``b`` is a function of ``(seed, b)``, and ``last.pt`` / ``best.pt``
  hold model, optimiser, scheduler, scaler, step, best score and every rank's RNG state
  (:mod:`dkpmv.training.state`); ``stop_at_step`` ends an invocation early;
- DDP under ``torchrun`` when the subclass allows it (:mod:`dkpmv.training.distributed`):
  batches are sharded over ranks and only rank 0 logs, validates and writes;
- TensorBoard scalars (``train/*``, ``val/*``), a progress bar and ``metrics.json``.
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from dkpmv.configs import typed_config
from dkpmv.io import to_container
from dkpmv.training.config import TrainerConfig
from dkpmv.training.distributed import (
    Dist,
    any_rank,
    barrier,
    gather_objects,
    init_distributed,
    max_over_ranks,
    shutdown,
    wrap_ddp,
)
from dkpmv.training.schedule import (
    EpochItems,
    ResumableBatchSampler,
    budget_step,
    warmup_cosine_factor,
)
from dkpmv.training.state import (
    load_resume_checkpoint,
    log_scalars,
    resolve_run_dir,
    rng_state,
    rng_states_of,
    save_checkpoint,
    seed_everything,
    set_rng_state,
    write_metrics_json,
)

__all__ = ["TrainResult", "Trainer", "check_compiler"]

log = logging.getLogger(__name__)

#: per-rank seed stride (dropout and the like differ between ranks)
_RANK_SEED_STRIDE = 1_000_003


@dataclass
class TrainResult:
    """What a training run produced.

    Attributes:
        run_dir: output folder (checkpoints, ``tb/`` TensorBoard events, ``metrics.json``).
        last_checkpoint: ``run_dir/last.pt``.
        best_checkpoint: ``run_dir/best.pt`` (best validation score), None if never
            validated.
        step: optimiser steps taken in total (including those before a resume).
        start_step: the step this invocation started from (0 unless resumed).
        stopped_early: True when max_time_min or stop_at_step ended the run before
            max_steps.
        best: validation score of best.pt (:meth:`Trainer.selection_score`: the keypoint
            error in crop px for the keypoint network, lower is better; AP50 for the
            detector, higher is better).
        final_metrics: validation metrics at the last step (rank 0; None elsewhere).
        last_loss: training loss of the last step.
        items_per_second: mean training throughput of this invocation (crops or canvases
            per second), all ranks.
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
    best: float | None
    final_metrics: Any
    last_loss: float
    items_per_second: float
    wall_time_s: float
    last_lr: float = float("nan")


def check_compiler(device: torch.device) -> None:
    """Raise a clear error when ``trainer.compile`` cannot work: on the CPU torch.compile's
    inductor builds C++ kernels, which needs a compiler (``$CXX`` or ``g++``)."""
    if device.type != "cpu":
        return
    cxx = os.environ.get("CXX") or "g++"
    if shutil.which(cxx) is None:
        raise RuntimeError(
            f"trainer.compile=true: torch.compile on the CPU needs a C++ compiler and "
            f"{cxx!r} is not on PATH; install it (Debian: apt-get install g++; `make venv` "
            f"does as root) or set trainer.compile=false")


class Trainer:
    """One training run of ``cfg`` (a composed Hydra config or a mapping of its shape).

    Class attributes a subclass sets:
        trainer_config: the dataclass of ``cfg.trainer``.
        distributed: join a ``torchrun`` process group (False: always one process).
        best_key: checkpoint / ``metrics.json`` key of the best validation score.
        higher_is_better: direction of :meth:`selection_score`.
        progress_label: progress-bar prefix.
        throughput_key: TensorBoard tag of the training throughput.
    """

    trainer_config: type[TrainerConfig] = TrainerConfig
    distributed: bool = True
    best_key: str = "best"
    higher_is_better: bool = False
    progress_label: str = "train"
    throughput_key: str = "train/items_per_s"

    def __init__(self, cfg: Any, run_dir: str | os.PathLike | None = None) -> None:
        from omegaconf import OmegaConf

        self.cfg = cfg if OmegaConf.is_config(cfg) else OmegaConf.create(cfg)
        self.run_path = resolve_run_dir(self.cfg, run_dir)
        self.tcfg = typed_config(self.trainer_config, self.cfg.get("trainer"), "trainer")
        self.d = Dist()
        self.device = torch.device("cpu")
        self.step = self.start_step = 0
        self.best: float | None = None
        self.metrics: Any = None
        self.writer: Any = None

    # ------------------------------------------------------------------ subclass hooks

    #: set by :meth:`build`: the training dataset (``set_epoch`` + items with "image"),
    #: the frame split stored in checkpoints and the object's short name
    train_set: Any
    split: dict[str, list[str]]
    object_name: str

    def build(self, ckpt: dict | None) -> None:
        """Typed configs and datasets (``ckpt``: the checkpoint resumed from, or None)."""
        raise NotImplementedError

    def make_model(self) -> nn.Module:
        """The freshly initialised network (moved to the device by the loop)."""
        raise NotImplementedError

    def model_config_dict(self) -> dict:
        """The network config as the checkpoint stores it (resume must match it)."""
        raise NotImplementedError

    def stored_model_config(self, ckpt: dict) -> Any:
        """A checkpoint's network config in the form of :meth:`model_config_dict` (what a
        resume compares); the stored dict as it is unless a subclass fills in fields
        added since the checkpoint was written."""
        return ckpt.get("model_config")

    def losses(self, batch: dict[str, torch.Tensor]) -> Any:
        """Forward + loss of a batch on the device (``.total``, ``.as_dict(prefix)``);
        run the forward inside :meth:`autocast`."""
        raise NotImplementedError

    def step_scalars(self, losses: Any, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """Further ``train/*`` scalars of a logged step."""
        return {}

    def evaluate(self, at_step: int) -> Any:
        """Validation metrics (with ``scalars()``) on rank 0; draw panels to ``writer``."""
        raise NotImplementedError

    def selection_score(self, metrics: Any) -> float:
        """The score best.pt optimises (direction: :attr:`higher_is_better`)."""
        raise NotImplementedError

    def checkpoint_entries(self) -> dict[str, Any]:
        """The model part of a checkpoint (the loop adds optimiser, step, RNGs, ...)."""
        raise NotImplementedError

    def describe(self) -> str:
        """What is being trained, for the start-of-run log line."""
        return self.object_name

    def describe_validation(self, metrics: Any) -> str:
        """The log line of a validation."""
        return f"step {self.step}: {metrics.scalars()}"

    def amp_dtype(self) -> torch.dtype | None:
        """Autocast dtype on this device (None: float32); float16 adds a GradScaler."""
        if self.tcfg.amp and self.device.type == "cuda" and torch.cuda.is_bf16_supported():
            return torch.bfloat16
        return None

    def autocast(self) -> Any:
        """The mixed-precision context of the forward pass."""
        dtype = self._amp_dtype
        return torch.autocast(device_type=self.device.type, dtype=dtype or torch.bfloat16,
                              enabled=dtype is not None)

    # ------------------------------------------------------------------ the run

    def run(self) -> TrainResult:
        """Set up (resuming when asked), train to the end or the budget, return the result."""
        self.d, self.device = init_distributed(self.tcfg.device, self.distributed)
        t_start = time.monotonic()
        try:
            self.setup()
            stopped_early, loop_time, seen = self._loop()
            return self._finish(stopped_early, loop_time, seen, t_start)
        finally:
            shutdown(self.d)

    def setup(self) -> None:
        """Seeds, data, model, optimiser, schedule, resumed state, loader and writer."""
        from omegaconf import OmegaConf

        tcfg, d = self.tcfg, self.d
        if tcfg.num_threads is not None:
            torch.set_num_threads(int(tcfg.num_threads))
        if tcfg.deterministic:
            torch.use_deterministic_algorithms(True, warn_only=True)
        seed_everything(tcfg.seed)
        resume_from, ckpt = load_resume_checkpoint(self.cfg.get("resume"), self.run_path)
        self.build(ckpt)
        self.cfg_dict = to_container(self.cfg)

        self.model = self.make_model().to(self.device)
        self.optimizer = torch.optim.AdamW(self.model.parameters(), lr=tcfg.lr,
                                           betas=tuple(tcfg.betas),
                                           weight_decay=tcfg.weight_decay)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, lambda s: warmup_cosine_factor(s, tcfg.max_steps, tcfg.warmup_steps,
                                                           tcfg.min_lr_ratio))
        self._amp_dtype = self.amp_dtype()
        self.scaler = torch.amp.GradScaler("cuda", enabled=self._amp_dtype == torch.float16)
        # Per-rank streams for dropout etc.; model init above used the common seed.
        torch.manual_seed(tcfg.seed + _RANK_SEED_STRIDE * d.rank)
        if ckpt is not None:
            self._restore(ckpt, resume_from)
        self.start_step = self.step
        self.net = wrap_ddp(self.model, d, self.device)
        if tcfg.compile:
            check_compiler(self.device)
        # What the training forward calls; the plain ``net`` validates and checkpoints.
        self.train_net = torch.compile(self.net) if tcfg.compile else self.net

        sampler = ResumableBatchSampler(len(self.train_set), tcfg.batch_size, tcfg.seed,
                                        d.rank, d.world_size, start_batch=self.step,
                                        with_epoch=True)
        self.loader = torch.utils.data.DataLoader(
            EpochItems(self.train_set), batch_sampler=sampler, num_workers=tcfg.num_workers,
            pin_memory=self.device.type == "cuda",
            generator=torch.Generator().manual_seed(tcfg.seed),  # the global RNG untouched
            persistent_workers=False, prefetch_factor=2 if tcfg.num_workers > 0 else None)
        if d.is_main:
            from torch.utils.tensorboard import SummaryWriter

            self.run_path.mkdir(parents=True, exist_ok=True)
            self.writer = SummaryWriter(str(self.run_path / "tb"),
                                        purge_step=self.step + 1 if self.step else None)
            if self.step == 0:
                self.writer.add_text("config", "```\n" + OmegaConf.to_yaml(self.cfg_dict)
                                     + "\n```", 0)
            log.info("training %s, device %s x%d -> %s", self.describe(), self.device,
                     d.world_size, self.run_path)

    def _restore(self, ckpt: dict, path: Path | None) -> None:
        if self.stored_model_config(ckpt) != self.model_config_dict():
            raise ValueError(
                f"resume={path}: the checkpoint's model_config {ckpt.get('model_config')} "
                f"differs from this run's {self.model_config_dict()}")
        self.model.load_state_dict(ckpt["model"])
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.scheduler.load_state_dict(ckpt["scheduler"])
        if ckpt.get("scaler"):  # empty when written without fp16 loss scaling
            self.scaler.load_state_dict(ckpt["scaler"])
        self.step, self.best = int(ckpt["step"]), ckpt.get(self.best_key)
        rngs = rng_states_of(ckpt)
        if self.d.rank < len(rngs) and len(rngs) == self.d.world_size:
            set_rng_state(rngs[self.d.rank])
        else:  # resumed on another number of ranks: fresh, still seeded, streams
            seed_everything(self.tcfg.seed + _RANK_SEED_STRIDE * self.d.rank + self.step)
        if self.d.is_main:
            log.info("resumed from %s at step %d", path, self.step)

    def train_step(self, batch: dict[str, torch.Tensor], t_loop: float
                   ) -> tuple[Any, torch.Tensor, float]:
        """One optimiser step; returns (losses, gradient norm, the step's LR)."""
        tcfg, opt, scaler = self.tcfg, self.optimizer, self.scaler
        losses = self.losses(batch)
        if not torch.isfinite(losses.total) and not scaler.is_enabled():
            raise FloatingPointError(
                f"non-finite training loss at step {self.step + 1}: {losses.as_dict()}")
        opt.zero_grad(set_to_none=True)
        scaler.scale(losses.total).backward()
        scaler.unscale_(opt)
        params = self.net.parameters()
        if tcfg.grad_clip > 0:
            grad_norm = torch.nn.utils.clip_grad_norm_(params, tcfg.grad_clip)
        else:
            grad_norm = torch.linalg.vector_norm(torch.stack(
                [p.grad.detach().norm() for p in params if p.grad is not None]))
        if tcfg.max_time_min is not None and tcfg.time_schedule:
            # The LR follows the larger of the step and the elapsed budget fraction
            # (one value for every rank), so a run stopped by time ends annealed.
            elapsed = max_over_ranks(time.monotonic() - t_loop, self.d, self.device)
            pos = budget_step(self.step, elapsed, tcfg.max_steps, tcfg.max_time_min)
            factor = warmup_cosine_factor(pos, tcfg.max_steps, tcfg.warmup_steps,
                                          tcfg.min_lr_ratio)
            for group in opt.param_groups:
                group["lr"] = tcfg.lr * factor
        lr = opt.param_groups[0]["lr"]
        scaler.step(opt)
        scaler.update()
        self.scheduler.step()
        self.step += 1
        return losses, grad_norm, lr

    def _loop(self) -> tuple[bool, float, int]:
        from tqdm.auto import tqdm

        tcfg, d = self.tcfg, self.d
        stop_at = min(tcfg.max_steps, tcfg.stop_at_step or tcfg.max_steps)
        bar = tqdm(total=tcfg.max_steps, initial=self.step, disable=not d.is_main,
                   desc=f"{self.progress_label} {self.object_name}", dynamic_ncols=True,
                   unit="step")
        self.net.train()
        it = iter(self.loader)
        self.last_loss = self.last_lr = float("nan")
        stopped_early = False
        seen = seen_since_log = 0
        t_loop = t_log = time.monotonic()
        while self.step < stop_at:
            batch = {k: v.to(self.device, non_blocking=True) for k, v in next(it).items()
                     if isinstance(v, torch.Tensor)}
            losses, grad_norm, self.last_lr = self.train_step(batch, t_loop)
            n = batch["image"].shape[0] * d.world_size
            seen += n
            seen_since_log += n
            bar.update(1)
            if self.step % max(tcfg.log_every, 1) == 0 or self.step == stop_at:
                self.last_loss = float(losses.total.detach())
                if d.is_main:
                    now = time.monotonic()
                    rate = seen_since_log / max(now - t_log, 1e-9)
                    self._log_step(losses, batch, grad_norm, rate, bar)
                    t_log, seen_since_log = now, 0

            out_of_time = any_rank(tcfg.max_time_min is not None and
                                   time.monotonic() - t_loop > 60.0 * tcfg.max_time_min,
                                   d, self.device)
            final = self.step == stop_at or out_of_time
            if final or (tcfg.val_every and self.step % tcfg.val_every == 0):
                self.validate()
            if final or (tcfg.ckpt_every and self.step % tcfg.ckpt_every == 0):
                self.checkpoint("last.pt")
            if out_of_time and self.step < stop_at:
                stopped_early = True
                if d.is_main:
                    log.info("max_time_min=%s reached at step %d; last.pt written",
                             tcfg.max_time_min, self.step)
                break
        bar.close()
        return stopped_early or self.step < tcfg.max_steps, time.monotonic() - t_loop, seen

    def _log_step(self, losses: Any, batch: dict[str, torch.Tensor], grad_norm: torch.Tensor,
                  rate: float, bar: Any) -> None:
        scalars = losses.as_dict("train/")
        scalars.update({"train/lr": self.last_lr, "train/grad_norm": float(grad_norm),
                        self.throughput_key: rate, **self.step_scalars(losses, batch)})
        if self.scaler.is_enabled():
            scalars["train/amp_scale"] = float(self.scaler.get_scale())
        log_scalars(self.writer, scalars, self.step)
        bar.set_postfix(loss=f"{self.last_loss:.4f}", lr=f"{self.last_lr:.2e}",
                        per_s=f"{rate:.1f}")

    def _evaluate_and_log(self) -> Any:
        metrics = self.evaluate(self.step)
        log_scalars(self.writer, {f"val/{k}": v for k, v in metrics.scalars().items()},
                    self.step)
        return metrics

    def validate(self) -> None:
        """Validate on rank 0, keep the best score and write best.pt when it improved."""
        improved = False
        if self.d.is_main:  # validation on rank 0 only (no collectives inside)
            self.metrics = self._evaluate_and_log()
            score = self.selection_score(self.metrics)
            improved = self.best is None or (score > self.best if self.higher_is_better
                                             else score < self.best)
            self.best = score if improved else self.best
            self.writer.flush()
            log.info("%s", self.describe_validation(self.metrics))
        if self.d.enabled:
            self.best, improved = gather_objects((self.best, improved), self.d)[0]
        if improved:
            self.checkpoint("best.pt")

    def checkpoint(self, name: str) -> Path:
        """Write ``run_dir/name`` (rank 0; every rank contributes its RNG state)."""
        rng = gather_objects(rng_state(), self.d)
        path = self.run_path / name
        if self.d.is_main:
            save_checkpoint({
                **self.checkpoint_entries(),
                "data_split": self.split,
                "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(),
                "scaler": self.scaler.state_dict(),
                "step": int(self.step),
                self.best_key: self.best,
                "rng": rng,
                "config": self.cfg_dict,
                "world_size": self.d.world_size,
            }, path)
        return path

    def _finish(self, stopped_early: bool, loop_time: float, seen: int, t_start: float
                ) -> TrainResult:
        if self.step == self.start_step:  # nothing to do (already finished): still a last.pt
            self.checkpoint("last.pt")
        if self.d.is_main:
            if self.metrics is None:
                self.metrics = self._evaluate_and_log()
            self.writer.close()
            write_metrics_json(self.run_path / "metrics.json", self.step, self.best_key,
                               self.best, self.metrics)
        # no rank tears the process group down while another still uses it (a rank that
        # left early made gloo abort the other at exit: SIGABRT, "terminate called")
        barrier(self.d)
        best_path = self.run_path / "best.pt"
        return TrainResult(
            run_dir=self.run_path, last_checkpoint=self.run_path / "last.pt",
            best_checkpoint=best_path if best_path.is_file() else None, step=self.step,
            start_step=self.start_step, stopped_early=stopped_early, best=self.best,
            final_metrics=self.metrics if self.d.is_main else None,
            last_loss=self.last_loss, items_per_second=seen / max(loop_time, 1e-9),
            wall_time_s=time.monotonic() - t_start, last_lr=self.last_lr)

