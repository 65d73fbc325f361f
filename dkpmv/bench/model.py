"""KeypointNet-SAT benchmark: parameters, forward latency and throughput (crops/s).

For each shipped model config (``configs/model/<name>.yaml``, composed with Hydra exactly
as training does) and batch size, times inference on the CPU (``--threads`` torch threads)
and, when CUDA is available, on the GPU; :func:`main` is ``scripts/bench_model.py``
(Hydra app, configs/bench_model.yaml: Markdown table, JSON report).
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dkpmv.models.config import KeypointNetConfig, load_model_config
from dkpmv.models.keypoint_net import KeypointNetSAT

__all__ = ["BenchModelConfig", "ForwardTiming", "count_parameters", "format_table", "main",
           "register_configs", "run", "time_forward"]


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


def run(models: list[str], batch_sizes: list[int], gnn: str, threads: int,
        min_seconds: float, devices: list[str]) -> dict:
    """Time every (model, device, batch size); the JSON-able report (with the machine
    and its load average before/after, since other work skews CPU figures)."""
    torch.set_num_threads(threads)
    load_before = os.getloadavg()[0]
    rows = []
    for name in models:
        config = load_model_config(name, gnn)
        kp = torch.zeros(config.num_keypoints, 3).normal_()
        params = count_parameters(KeypointNetSAT(config, kp))
        for device in devices:
            for b in batch_sizes:
                t = time_forward(config, b, device, min_seconds=min_seconds)
                row = {"model": name, "gnn": gnn, "crop_size": config.crop_size,
                       "levels": config.levels, "num_keypoints": config.num_keypoints,
                       "parameters": params, **t.as_dict()}
                rows.append(row)
                print(f"  {name:5s} {t.device:28s} batch {b:3d}: {t.latency_ms:9.1f} ms, "
                      f"{t.throughput:8.1f} crops/s", file=sys.stderr, flush=True)
    return {
        "torch": torch.__version__,
        "python": platform.python_version(),
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "threads": threads,
        "loadavg_1min_before_after": [load_before, os.getloadavg()[0]],
        "results": rows,
    }


def format_table(report: dict) -> str:
    """Markdown table: one row per (model, device, batch size)."""
    head = ("| model | gnn | crop / L / N | params | device | batch | latency ms (median) "
            "| crops/s |")
    lines = [head, "|" + "---|" * 8]
    for r in report["results"]:
        lines.append(
            f"| {r['model']} | {r['gnn']} | {r['crop_size']} / {r['levels']} / "
            f"{r['num_keypoints']} | {r['parameters'] / 1e6:.2f} M | {r['device']} | "
            f"{r['batch_size']} | {r['latency_ms']:.1f} | {r['throughput']:.1f} |"
        )
    return "\n".join(lines)


@dataclass
class BenchModelConfig:
    """Schema of configs/bench_model.yaml.

    Attributes:
        models: model configs timed (``configs/model/<name>.yaml``).
        batch_sizes: crops per forward pass.
        gnn: node update of the keypoint graph, "attention" or "edgeconv".
        threads: torch CPU threads.
        min_seconds: time at least this long per setting (and at least 3 passes).
        cpu: time the CPU (false: the GPU only, which needs CUDA).
        out: the JSON report (default ``<paths.outputs_root>/bench_model.json``).
        paths: the ``paths`` group.
    """

    models: list[str] = field(default_factory=lambda: ["tiny", "full"])
    batch_sizes: list[int] = field(default_factory=lambda: [1, 32])
    gnn: str = "attention"
    threads: int = 2
    min_seconds: float = 3.0
    cpu: bool = True
    out: str = "${paths.outputs_root}/bench_model.json"
    paths: Any = None


def register_configs() -> None:
    """Register ``bench_model_schema`` and the ``paths`` group's schema."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.paths import register_configs as register_paths

    ConfigStore.instance().store(name="bench_model_schema", node=BenchModelConfig)
    register_paths()


def main(cfg: Any) -> dict:
    """``scripts/bench_model.py [models=[tiny]] [batch_sizes=[1,8]] [threads=1] ...``: run,
    print the table and the JSON, write the JSON to ``cfg.out`` (atomically); returns the
    report."""
    from dkpmv.io import atomic_write_json

    if cfg.gnn not in ("attention", "edgeconv"):
        raise ValueError(f"gnn: expected 'attention' or 'edgeconv', got {cfg.gnn!r}")
    devices = ["cpu"] if cfg.cpu else []
    if torch.cuda.is_available():
        devices.append("cuda")
    if not devices:
        raise ValueError("cpu=false and no CUDA device available: nothing to time")
    report = run(list(cfg.models), [int(b) for b in cfg.batch_sizes], str(cfg.gnn),
                 int(cfg.threads), float(cfg.min_seconds), devices)
    print(format_table(report))
    print(json.dumps(report, indent=2))
    atomic_write_json(Path(str(cfg.out)), report, indent=2)
    print(f"wrote {cfg.out}", file=sys.stderr)
    return report
