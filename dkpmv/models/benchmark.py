"""Forward-pass timing of KeypointNet-SAT (used by ``scripts/bench_model.py``)."""

from __future__ import annotations

import statistics
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from dkpmv.models.config import KeypointNetConfig
from dkpmv.models.keypoint_net import KeypointNetSAT

__all__ = ["ForwardTiming", "count_parameters", "time_forward"]


@dataclass
class ForwardTiming:
    """Inference timing of one model at one batch size on one device.

    Attributes:
        batch_size: crops per forward pass.
        device: e.g. ``cpu`` or ``cuda``, with the CPU thread count or the GPU name.
        latency_ms: median wall time of a forward pass, milliseconds.
        latency_min_ms: fastest forward pass, milliseconds.
        throughput: crops per second at the median latency.
        iterations: timed forward passes.
    """

    batch_size: int
    device: str
    latency_ms: float
    latency_min_ms: float
    throughput: float
    iterations: int

    def as_dict(self) -> dict:
        return asdict(self)


def count_parameters(model: torch.nn.Module) -> int:
    """Trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_forward(config: KeypointNetConfig, batch_size: int, device: str | torch.device,
                 warmup: int = 2, min_iters: int = 3, min_seconds: float = 3.0,
                 max_iters: int = 200, seed: int = 0) -> ForwardTiming:
    """Time ``KeypointNetSAT(config)`` forward passes (eval, inference mode) on random crops.

    Runs ``warmup`` untimed passes, then timed passes until both ``min_iters`` and
    ``min_seconds`` are reached (or ``max_iters``). CUDA is synchronised around each pass.
    """
    device = torch.device(device)
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    keypoints = rng.normal(size=(config.num_keypoints, 3)) * 50.0
    model = KeypointNetSAT(config, keypoints).to(device).eval()
    s = config.crop_size
    images = torch.from_numpy(
        rng.standard_normal((batch_size, config.in_channels, s, s), dtype=np.float32)
    ).to(device)
    times = []
    with torch.inference_mode():
        for _ in range(warmup):
            model(images)
        _sync(device)
        start = time.perf_counter()
        while len(times) < max_iters and (
            len(times) < min_iters or time.perf_counter() - start < min_seconds
        ):
            t0 = time.perf_counter()
            model(images)
            _sync(device)
            times.append(time.perf_counter() - t0)
    median = statistics.median(times)
    if device.type == "cuda":
        name = f"cuda ({torch.cuda.get_device_name(device)})"
    else:
        name = f"cpu ({torch.get_num_threads()} threads)"
    return ForwardTiming(
        batch_size=batch_size, device=name, latency_ms=1e3 * median,
        latency_min_ms=1e3 * min(times), throughput=batch_size / median, iterations=len(times),
    )
