"""KeypointNet-SAT benchmark: parameters, forward latency and throughput (crops/s).

For each shipped model config (``configs/model/<name>.yaml``, composed with Hydra exactly
as training does) and batch size, times inference on the CPU (``--threads`` torch threads)
and, when CUDA is available, on the GPU; :func:`main` is ``scripts/bench_model.py``
(argparse CLI, Markdown table, JSON report).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from dkpmv.models.config import KeypointNetConfig, load_model_config
from dkpmv.models.keypoint_net import KeypointNetSAT

__all__ = ["ForwardTiming", "count_parameters", "format_table", "main", "run", "time_forward"]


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


def main(argv: list[str] | None = None) -> dict:
    """``scripts/bench_model.py [--models tiny full] [--batch-sizes 1 32] ...``: run, print
    the table and the JSON, write the JSON to ``--out`` (atomically); returns the report."""
    from dkpmv.io import atomic_write_json

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", nargs="+", default=["tiny", "full"])
    p.add_argument("--batch-sizes", nargs="+", type=int, default=[1, 32])
    p.add_argument("--gnn", default="attention", choices=["attention", "edgeconv"])
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument("--min-seconds", type=float, default=3.0,
                   help="time at least this long per setting (and >= 3 passes)")
    p.add_argument("--no-cpu", action="store_true", help="skip the CPU (GPU only)")
    p.add_argument("--out", type=Path, default=Path("outputs/bench_model.json"))
    args = p.parse_args(argv)
    devices = [] if args.no_cpu else ["cpu"]
    if torch.cuda.is_available():
        devices.append("cuda")
    if not devices:
        p.error("--no-cpu given and no CUDA device available")
    report = run(args.models, args.batch_sizes, args.gnn, args.threads, args.min_seconds,
                 devices)
    print(format_table(report))
    print(json.dumps(report, indent=2))
    atomic_write_json(args.out, report, indent=2)
    print(f"wrote {args.out}", file=sys.stderr)
    return report
