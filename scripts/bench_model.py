"""KeypointNet-SAT benchmark: parameters, forward latency and throughput (crops/s).

For each shipped model config (``configs/model/<name>.yaml``, composed with Hydra exactly
as training does) and batch size, times inference on the CPU (``--threads`` torch
threads) and, when CUDA is available, on the GPU. Prints a table and writes JSON.

    python scripts/bench_model.py                       # tiny + full, batch 1 and 32
    python scripts/bench_model.py --models tiny --batch-sizes 1 8 --gnn edgeconv
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from dkpmv.models import KeypointNetConfig, KeypointNetSAT, register_model_schema
from dkpmv.models.benchmark import count_parameters, time_forward

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"


def load_model_config(name: str, gnn: str) -> KeypointNetConfig:
    """``configs/model/<name>.yaml`` with the top-level ``gnn`` switch, as a dataclass."""
    register_model_schema()
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(overrides=[f"+model={name}", f"+gnn={gnn}"])
    return OmegaConf.to_object(cfg.model)


def run(models: list[str], batch_sizes: list[int], gnn: str, threads: int,
        min_seconds: float, devices: list[str]) -> dict:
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
        # Other work on the machine skews CPU figures: record the load around the run.
        "loadavg_1min_before_after": [load_before, os.getloadavg()[0]],
        "results": rows,
    }


def format_table(report: dict) -> str:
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
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile("w", dir=args.out.parent, suffix=".tmp",
                                     delete=False) as f:
        json.dump(report, f, indent=2)
    os.replace(f.name, args.out)
    print(f"wrote {args.out}", file=sys.stderr)
    return report


if __name__ == "__main__":
    main()
