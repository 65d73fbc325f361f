"""What a run needs to stop and continue exactly: RNG states, checkpoints, the run folder.

A training checkpoint (``last.pt`` / ``best.pt``) is a ``torch.save``d dict written
atomically (:func:`dkpmv.io.atomic_torch_save`) holding the model part of the network's
checkpoint format plus ``optimizer``, ``scheduler``, ``scaler``, ``step``, the best
validation score, ``rng`` (one :func:`rng_state` per rank), ``data_split``, ``config``
(the resolved Hydra config) and ``world_size``. Everything is tensors, lists and plain
values, so ``torch.load(..., weights_only=True)`` reads it.
"""

from __future__ import annotations

import math
import os
import random
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dkpmv.io import atomic_torch_save, atomic_write_json

__all__ = [
    "load_resume_checkpoint",
    "log_scalars",
    "resolve_run_dir",
    "resume_path",
    "rng_state",
    "rng_states_of",
    "save_checkpoint",
    "seed_everything",
    "set_rng_state",
    "write_metrics_json",
]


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
    """Restore every RNG from a :func:`rng_state` dict."""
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


def rng_states_of(ckpt: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    """The per-rank RNG states of a checkpoint (a single-process detector checkpoint
    written before both loops shared this module holds one dict, not a list)."""
    rng = ckpt.get("rng") or []
    return [rng] if isinstance(rng, Mapping) else list(rng)


def seed_everything(seed: int) -> None:
    """Seed Python's, NumPy's legacy and torch's global generators."""
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002
    torch.manual_seed(seed)


def save_checkpoint(payload: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """``torch.save(dict(payload), path)`` atomically (never a half-written checkpoint)."""
    return atomic_torch_save(dict(payload), path)


def resume_path(resume: Any, run_dir: Path) -> Path | None:
    """The checkpoint ``resume`` names: None for false, ``<run_dir>/last.pt`` for true,
    else the path itself; FileNotFoundError naming ``resume`` when it does not exist."""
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


def load_resume_checkpoint(resume: Any, run_dir: Path) -> tuple[Path | None, dict | None]:
    """``(path, checkpoint dict)`` of :func:`resume_path`, or ``(None, None)``."""
    path = resume_path(resume, run_dir)
    if path is None:
        return None, None
    return path, torch.load(path, map_location="cpu", weights_only=True)


def resolve_run_dir(cfg: Any, run_dir: str | os.PathLike | None) -> Path:
    """``run_dir``, else ``cfg.run_dir``, else the active Hydra run's output folder."""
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


def write_metrics_json(path: Path, step: int, best_key: str, best: float | None,
                       metrics: Any) -> None:
    """``metrics.json``: ``{"step", best_key: best, "final": metrics.scalars()}``."""
    atomic_write_json(path, {"step": step, best_key: best,
                             "final": metrics.scalars() if metrics is not None else None})


def log_scalars(writer: Any, values: Mapping[str, float], step: int) -> None:
    """Add the finite values to a TensorBoard ``SummaryWriter`` (None / NaN left out)."""
    for k, v in values.items():
        if v is not None and math.isfinite(v):
            writer.add_scalar(k, v, step)
