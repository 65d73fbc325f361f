"""DDP set-up and teardown, and the few collectives the training loop uses.

Under ``torchrun`` (``WORLD_SIZE`` > 1 in the environment) :func:`init_distributed` joins
the process group from the environment (gloo on CPU, NCCL on CUDA); a single process gets
a :class:`Dist` with ``world_size`` 1 and every collective here is then the identity.
"""

from __future__ import annotations

import datetime
import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import nn

__all__ = ["Dist", "any_rank", "barrier", "gather_objects", "init_distributed",
           "max_over_ranks", "resolve_device", "shutdown", "unwrap_ddp", "wrap_ddp"]


@dataclass(frozen=True)
class Dist:
    """This process's place in the run.

    Attributes:
        rank, world_size, local_rank: from ``RANK`` / ``WORLD_SIZE`` / ``LOCAL_RANK``.
        initialised_here: this process created the process group (and destroys it).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    initialised_here: bool = False

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``trainer.device`` as a torch device ("auto": cuda when present; "cuda": the local
    rank's GPU), made current on CUDA; ValueError when CUDA is asked for but absent."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError(f"trainer.device={name!r} but CUDA is not available")
        if name == "cuda":
            name = f"cuda:{local_rank % torch.cuda.device_count()}"
        torch.cuda.set_device(torch.device(name))
    return torch.device(name)


def init_distributed(device_name: str, enable: bool = True) -> tuple[Dist, torch.device]:
    """Join the ``torchrun`` process group when there is one (and ``enable``)."""
    if not enable:
        return Dist(), resolve_device(device_name, 0)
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
    return Dist(rank, world, local, here), device


def shutdown(d: Dist) -> None:
    """Destroy the process group if this process created it."""
    if d.initialised_here and dist.is_initialized():
        dist.destroy_process_group()


def barrier(d: Dist) -> None:
    """Wait for every rank (no-op without DDP)."""
    if d.enabled:
        dist.barrier()


def any_rank(flag: bool, d: Dist, device: torch.device) -> bool:
    """True on every rank when ``flag`` is true on any rank."""
    if not d.enabled:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item() > 0)


def max_over_ranks(value: float, d: Dist, device: torch.device) -> float:
    """The largest ``value`` over the ranks (the value itself without DDP)."""
    if not d.enabled:
        return value
    t = torch.tensor([float(value)], device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return float(t.item())


def gather_objects(obj: Any, d: Dist) -> list[Any]:
    """``[obj of rank 0, obj of rank 1, ...]`` on every rank (``[obj]`` without DDP)."""
    if not d.enabled:
        return [obj]
    out: list[Any] = [None] * d.world_size
    dist.all_gather_object(out, obj)
    return out


def wrap_ddp(model: nn.Module, d: Dist, device: torch.device) -> nn.Module:
    """``model`` in DistributedDataParallel under DDP, else ``model`` itself."""
    if not d.enabled:
        return model
    return nn.parallel.DistributedDataParallel(
        model, device_ids=[device.index] if device.type == "cuda" else None)


def unwrap_ddp(model: nn.Module) -> nn.Module:
    """The module inside a DistributedDataParallel wrapper (or ``model`` itself)."""
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model
