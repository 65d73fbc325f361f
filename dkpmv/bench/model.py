"""KeypointNet-SAT benchmark: parameters, forward latency and throughput (crops/s), and
the cost of a training step under each way of running it.

For each shipped model config (``configs/model/<name>.yaml``, composed with Hydra exactly
as training does) and batch size, times inference on the CPU (``--threads`` torch threads)
and, when CUDA is available, on the GPU; with ``train_modes`` also one optimiser step
(forward, loss, backward, AdamW) eager, ``channels_last``, under bfloat16 autocast or
through ``torch.compile`` (:data:`TRAIN_MODES`), the choices ``trainer.compile`` and the
training recipe rest on. :func:`main` is ``scripts/bench_model.py`` (Hydra app,
configs/bench_model.yaml: Markdown tables, JSON report).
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

__all__ = ["TRAIN_MODES", "BenchModelConfig", "ForwardTiming", "TrainStepTiming",
           "count_parameters", "format_table", "format_train_table", "main", "register_configs",
           "run", "time_forward", "time_train_step"]

#: Ways of running a training step that :func:`time_train_step` compares.
TRAIN_MODES = ("eager", "channels_last", "bf16_autocast", "compile")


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


@dataclass
class TrainStepTiming:
    """One optimiser step of one model at one batch size, run one way.

    Attributes:
        mode: one of :data:`TRAIN_MODES`.
        batch_size: crops per step.
        device: as in :class:`ForwardTiming`.
        warmup_s: wall time of the two untimed first steps (``compile``: the compilation).
        step_ms: median wall time of a timed step, milliseconds.
        step_min_ms: fastest timed step, milliseconds.
        iterations: timed steps.
    """

    mode: str
    batch_size: int
    device: str
    warmup_s: float
    step_ms: float
    step_min_ms: float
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
    return ForwardTiming(
        batch_size=batch_size, device=_device_name(device), latency_ms=1e3 * median,
        latency_min_ms=1e3 * min(times), throughput=batch_size / median, iterations=len(times),
    )


def _device_name(device: torch.device) -> str:
    if device.type == "cuda":
        return f"cuda ({torch.cuda.get_device_name(device)})"
    return f"cpu ({torch.get_num_threads()} threads)"


def time_train_step(config: KeypointNetConfig, batch_size: int, device: str | torch.device,
                    mode: str = "eager", min_iters: int = 5, min_seconds: float = 3.0,
                    max_iters: int = 100, seed: int = 0) -> TrainStepTiming:
    """Time optimiser steps of ``KeypointNetSAT(config)`` in training mode on random crops
    and labels (the keypoint loss, AdamW), run as ``mode`` says (:data:`TRAIN_MODES`).

    Two untimed steps first (they hold ``torch.compile``'s compilation), then timed steps
    until both ``min_iters`` and ``min_seconds`` are reached (or ``max_iters``).
    """
    from dkpmv.models.losses import keypoint_loss

    if mode not in TRAIN_MODES:
        raise ValueError(f"mode: expected one of {TRAIN_MODES}, got {mode!r}")
    device = torch.device(device)
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    model = KeypointNetSAT(config, rng.normal(size=(config.num_keypoints, 3)) * 50.0)
    model = model.to(device).train()
    s, n, levels = config.crop_size, config.num_keypoints, config.levels

    def tensor(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(a.astype(np.float32)).to(device)

    batch = {"roi": tensor(rng.random((batch_size, n)) > 0.3),
             "codes": tensor(rng.random((batch_size, n, 2, levels)) > 0.5),
             "mask_visible": tensor(rng.random((batch_size, s // 4, s // 4))),
             "mask_full": tensor(rng.random((batch_size, s // 4, s // 4)))}
    images = tensor(rng.standard_normal((batch_size, config.in_channels, s, s)))
    if mode == "channels_last":
        model = model.to(memory_format=torch.channels_last)
        images = images.contiguous(memory_format=torch.channels_last)
    forward = torch.compile(model) if mode == "compile" else model
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3)

    def step() -> None:
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=mode == "bf16_autocast"):
            loss = keypoint_loss(forward(images, None), batch).total
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        _sync(device)

    t0 = time.perf_counter()
    step()
    step()
    warmup = time.perf_counter() - t0
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < max_iters and (
        len(times) < min_iters or time.perf_counter() - start < min_seconds
    ):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    return TrainStepTiming(mode=mode, batch_size=batch_size, device=_device_name(device),
                           warmup_s=warmup, step_ms=1e3 * statistics.median(times),
                           step_min_ms=1e3 * min(times), iterations=len(times))


def run(models: list[str], batch_sizes: list[int], gnn: str, threads: int,
        min_seconds: float, devices: list[str], train_modes: list[str] = (),
        train_batch_size: int = 16) -> dict:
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
    train_rows = []
    for name in models:
        config = load_model_config(name, gnn)
        for device in devices:
            for mode in train_modes:
                if mode == "bf16_autocast" and device == "cuda" and not \
                        torch.cuda.is_bf16_supported():
                    continue
                t = time_train_step(config, train_batch_size, device, mode,
                                    min_seconds=min_seconds)
                train_rows.append({"model": name, "gnn": gnn, **t.as_dict()})
                print(f"  train step {name:5s} {t.device:28s} {mode:13s}: {t.step_ms:9.1f} ms "
                      f"(warm-up {t.warmup_s:.1f} s)", file=sys.stderr, flush=True)
    return {
        "torch": torch.__version__,
        "python": platform.python_version(),
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "threads": threads,
        "loadavg_1min_before_after": [load_before, os.getloadavg()[0]],
        "results": rows,
        "train_steps": train_rows,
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


def format_train_table(report: dict) -> str:
    """Markdown table of the training steps: one row per (model, device, mode), with the
    speed-up over the eager step of the same model and device."""
    rows = report.get("train_steps") or []
    eager = {(r["model"], r["device"]): r["step_ms"] for r in rows if r["mode"] == "eager"}
    lines = ["| model | device | mode | batch | step ms (median) | vs eager | warm-up s |",
             "|" + "---|" * 7]
    for r in rows:
        base = eager.get((r["model"], r["device"]))
        ratio = f"{base / r['step_ms']:.2f}x" if base else "-"
        lines.append(f"| {r['model']} | {r['device']} | {r['mode']} | {r['batch_size']} | "
                     f"{r['step_ms']:.0f} | {ratio} | {r['warmup_s']:.1f} |")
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
        train_modes: also time a training step run each of these ways
            (:data:`TRAIN_MODES`; empty = inference only).
        train_batch_size: crops per timed training step.
        out: the JSON report (default ``<paths.outputs_root>/bench_model.json``).
        paths: the ``paths`` group.
    """

    models: list[str] = field(default_factory=lambda: ["tiny", "full"])
    batch_sizes: list[int] = field(default_factory=lambda: [1, 32])
    gnn: str = "attention"
    threads: int = 2
    min_seconds: float = 3.0
    cpu: bool = True
    train_modes: list[str] = field(default_factory=list)
    train_batch_size: int = 16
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
    modes = [str(m) for m in cfg.train_modes]
    for m in modes:
        if m not in TRAIN_MODES:
            raise ValueError(f"train_modes: expected entries of {TRAIN_MODES}, got {m!r}")
    report = run(list(cfg.models), [int(b) for b in cfg.batch_sizes], str(cfg.gnn),
                 int(cfg.threads), float(cfg.min_seconds), devices, modes,
                 int(cfg.train_batch_size))
    print(format_table(report))
    if modes:
        print(format_train_table(report))
    print(json.dumps(report, indent=2))
    atomic_write_json(Path(str(cfg.out)), report, indent=2)
    print(f"wrote {cfg.out}", file=sys.stderr)
    return report
