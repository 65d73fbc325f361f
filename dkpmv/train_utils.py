"""What every training loop here shares (``dkpmv.train`` for the keypoint network,
``dkpmv.train_detector`` for the detector), written once: the warm-up + cosine LR schedule
and its time budget, a resumable (and DDP-sharded) batch sampler with per-epoch items,
seeding and the full RNG state for exact resume, the device, the run folder and the
checkpoint to resume from, atomic checkpoints, typed config nodes and TensorBoard scalars.
"""

from __future__ import annotations

import math
import os
import random
from collections.abc import Iterator, Mapping
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = [
    "EpochItems",
    "ResumableBatchSampler",
    "budget_step",
    "log_scalars",
    "make_dataclass",
    "resolve_device",
    "resolve_run_dir",
    "resume_path",
    "rng_state",
    "save_checkpoint_atomic",
    "seed_everything",
    "set_rng_state",
    "to_container",
    "warmup_cosine_factor",
]


class ResumableBatchSampler(torch.utils.data.Sampler):
    """Endless seeded batches, sharded over ranks, that can start at any global step.

    Epoch ``e`` is the permutation ``default_rng([seed, e]).permutation(num_samples)``;
    it is cut into ``num_samples // (batch_size * world_size)`` global batches (the
    remainder is dropped; a dataset smaller than one global batch is tiled). Global batch
    ``b`` (counted over epochs from 0) is therefore a pure function of ``(seed, b)`` and
    its union over the ranks does not depend on how many ranks share it; rank ``r``
    receives its ``r``-th slice of ``batch_size`` indices. Iteration starts at global
    batch ``start_batch`` (the resumed step) and never ends. With ``with_epoch`` each
    index is yielded as ``(epoch, index)`` (for datasets whose augmentation is per epoch).
    """

    def __init__(self, num_samples: int, batch_size: int, seed: int, rank: int = 0,
                 world_size: int = 1, start_batch: int = 0, with_epoch: bool = False) -> None:
        if num_samples < 1:
            raise ValueError(f"num_samples: expected >= 1, got {num_samples}")
        if batch_size < 1 or world_size < 1 or not 0 <= rank < world_size:
            raise ValueError(
                f"expected batch_size >= 1, world_size >= 1, 0 <= rank < world_size; got "
                f"batch_size={batch_size}, world_size={world_size}, rank={rank}")
        if start_batch < 0:
            raise ValueError(f"start_batch: expected >= 0, got {start_batch}")
        self.num_samples = int(num_samples)
        self.batch_size = int(batch_size)
        self.seed = int(seed)
        self.rank = int(rank)
        self.world_size = int(world_size)
        self.start_batch = int(start_batch)
        self.with_epoch = bool(with_epoch)
        global_batch = self.batch_size * self.world_size
        self.batches_per_epoch = max(self.num_samples // global_batch, 1)

    def epoch_order(self, epoch: int) -> np.ndarray:
        """(batches_per_epoch, world_size, batch_size) dataset indices of one epoch."""
        perm = np.random.default_rng([self.seed, int(epoch)]).permutation(self.num_samples)
        need = self.batches_per_epoch * self.batch_size * self.world_size
        if perm.size < need:
            perm = np.resize(perm, need)
        return perm[:need].reshape(self.batches_per_epoch, self.world_size, self.batch_size)

    def global_batch(self, b: int) -> np.ndarray:
        """(world_size, batch_size) indices of global batch ``b``."""
        return self.epoch_order(b // self.batches_per_epoch)[b % self.batches_per_epoch]

    def __iter__(self) -> Iterator[list[int]]:
        b = self.start_batch
        while True:
            epoch, offset = divmod(b, self.batches_per_epoch)
            order = self.epoch_order(epoch)
            for j in range(offset, self.batches_per_epoch):
                if self.with_epoch:
                    yield [(epoch, i) for i in order[j, self.rank].tolist()]
                else:
                    yield order[j, self.rank].tolist()
            b = (epoch + 1) * self.batches_per_epoch


def warmup_cosine_factor(step: int, max_steps: int, warmup_steps: int,
                         min_lr_ratio: float) -> float:
    """LR multiplier at ``step`` (0-based count of optimiser steps already taken).

    Linear warm-up ``(step + 1) / warmup_steps`` for the first ``warmup_steps`` steps, then
    a half cosine from 1 to ``min_lr_ratio`` at ``max_steps``.
    """
    if warmup_steps > 0 and step < warmup_steps:
        return (step + 1) / warmup_steps
    span = max(max_steps - warmup_steps, 1)
    t = min(max(step - warmup_steps, 0) / span, 1.0)
    return min_lr_ratio + (1.0 - min_lr_ratio) * 0.5 * (1.0 + math.cos(math.pi * t))


def save_checkpoint_atomic(payload: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """``torch.save`` to a temporary file next to ``path``, then ``os.replace`` it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        torch.save(dict(payload), tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def rng_state() -> dict[str, Any]:
    """Python, NumPy, torch and CUDA RNG states as tensors/lists (``weights_only`` safe)."""
    version, internal, gauss = random.getstate()
    # The project draws from explicit Generators; the legacy global state is saved anyway
    # because third-party code (augmentation libraries, cv2 users) may use it.
    np_state = np.random.get_state(legacy=False)  # noqa: NPY002
    return {
        "python": [version, list(internal), gauss],
        "numpy": {"bit_generator": np_state["bit_generator"],
                  "key": torch.from_numpy(np.asarray(np_state["state"]["key"], np.int64)),
                  "pos": int(np_state["state"]["pos"]),
                  "has_gauss": int(np_state["has_gauss"]),
                  "gauss": float(np_state["gauss"])},
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
    }


def set_rng_state(state: Mapping[str, Any]) -> None:
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    n = state["numpy"]
    np_state = {"bit_generator": n["bit_generator"],
                "state": {"key": n["key"].numpy().astype(np.uint32), "pos": n["pos"]},
                "has_gauss": n["has_gauss"], "gauss": n["gauss"]}
    np.random.set_state(np_state)  # noqa: NPY002
    torch.set_rng_state(state["torch"])
    if torch.cuda.is_available() and state.get("cuda"):
        torch.cuda.set_rng_state_all(state["cuda"])


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002
    torch.manual_seed(seed)


def resolve_device(name: str, local_rank: int) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError(f"trainer.device={name!r} but CUDA is not available")
        if name == "cuda":
            name = f"cuda:{local_rank % torch.cuda.device_count()}"
        torch.cuda.set_device(torch.device(name))
    return torch.device(name)


def budget_step(step: int, elapsed_s: float, max_steps: int, max_time_min: float | None
                ) -> int:
    """The schedule position of a time-budgeted run: the larger of the optimiser step and
    the elapsed fraction of the budget times ``max_steps``, so that the warm-up + cosine
    schedule reaches its end (min LR) when either the steps or the time run out."""
    if max_time_min is None or max_time_min <= 0:
        return step
    frac = min(max(elapsed_s / (60.0 * max_time_min), 0.0), 1.0)
    return max(step, int(round(frac * max_steps)))


def to_container(node: Any) -> Any:
    from omegaconf import DictConfig, ListConfig, OmegaConf

    if isinstance(node, DictConfig | ListConfig):
        return OmegaConf.to_container(node, resolve=True)
    return node


def make_dataclass(cls: type, values: Mapping[str, Any] | None, where: str) -> Any:
    """``cls(**values)`` with unknown keys reported by their config path."""
    values = dict(to_container(values) or {})
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; valid keys: {sorted(names)}")
    for f in fields(cls):
        if f.name in values and isinstance(values[f.name], list) and "tuple" in str(f.type):
            values[f.name] = tuple(values[f.name])
    return cls(**values)


def resume_path(resume: Any, run_dir: Path) -> Path | None:
    if resume is None or resume is False or (isinstance(resume, str)
                                             and resume.lower() in ("", "false", "no")):
        return None
    if resume is True or (isinstance(resume, str) and resume.lower() in ("true", "yes")):
        path = run_dir / "last.pt"
        if not path.is_file():
            raise FileNotFoundError(
                f"resume=true: no checkpoint {path}; pass run_dir=<the run to continue> or "
                "resume=<path to a .pt>")
        return path
    path = Path(str(resume))
    if not path.is_file():
        raise FileNotFoundError(f"resume={resume!r}: checkpoint file not found")
    return path


def resolve_run_dir(cfg: Any, run_dir: str | os.PathLike | None) -> Path:
    if run_dir is None:
        run_dir = cfg.get("run_dir") if hasattr(cfg, "get") else None
    if run_dir is None:
        try:
            from hydra.core.hydra_config import HydraConfig

            run_dir = HydraConfig.get().runtime.output_dir
        except (ImportError, ValueError) as err:
            raise ValueError(
                "run_dir: not set and no Hydra run is active; pass run_dir=<folder>") from err
    return Path(run_dir)


def log_scalars(writer: Any, values: Mapping[str, float], step: int) -> None:
    for k, v in values.items():
        if v is not None and math.isfinite(v):
            writer.add_scalar(k, v, step)


class EpochItems(torch.utils.data.Dataset):
    """A crops dataset addressed by ``(epoch, index)``: sets the dataset's augmentation
    epoch per item, so workers (each with its own copy) draw the same item as the main
    process would, and a resumed run sees the same augmentations."""

    def __init__(self, dataset: Any) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: tuple[int, int]) -> dict[str, torch.Tensor]:
        epoch, index = key
        self.dataset.set_epoch(epoch)
        return self.dataset[index]
