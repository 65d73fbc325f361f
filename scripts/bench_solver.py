"""Solver benchmark: DKPMV vs Min3P (PoseLib), per-view PnP fusion and an oracle.

Simulates ROBI-like multi-view keypoints (dkpmv.pose.simulation), runs every method on
the same cases in one process on ONE CPU thread, prints a table and writes one JSON per
setting to ``output_dir``. Times are per instance: wall clock and process CPU time (the
latter is robust to other processes sharing the machine).

    python scripts/bench_solver.py               # full (make bench)
    python scripts/bench_solver.py quick=true    # quick (make demo)
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # one thread, set before NumPy is imported

import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import hydra  # noqa: E402
import numpy as np  # noqa: E402
from hydra.core.config_store import ConfigStore  # noqa: E402
from hydra.utils import instantiate  # noqa: E402
from omegaconf import DictConfig, OmegaConf  # noqa: E402
from tqdm import tqdm  # noqa: E402

from dkpmv.eval.metrics import add_error, rotation_error_deg, translation_error_mm  # noqa: E402
from dkpmv.pose import BaselineUnavailable, SolverConfig, refine_pose  # noqa: E402
from dkpmv.pose.simulation import SimulationConfig, simulate_case  # noqa: E402


@dataclass
class BenchSolverConfig:
    """Schema of configs/bench_solver.yaml (typos fail at composition)."""

    quick: bool = False
    instances: int = 200
    quick_instances: int = 20
    seed: int = 0
    views: list[int] = field(default_factory=lambda: [4, 8])
    num_points: int = 256
    extra_num_points: list[int] = field(default_factory=list)
    extra_settings: list[str] = field(default_factory=list)
    quick_settings: list[str] = field(default_factory=list)
    oracle: bool = True
    symmetry_unaware: list[str] = field(default_factory=list)
    output_dir: str = "outputs/bench_solver"
    settings: dict[str, Any] = field(default_factory=dict)
    solvers: dict[str, Any] = field(default_factory=dict)


ConfigStore.instance().store(name="bench_solver_schema", node=BenchSolverConfig)


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=2)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


class OracleSolver:
    """Least squares (linear loss) on the true inlier observations from the true pose."""

    def __init__(self):
        self.config = SolverConfig(loss="linear", max_nfev=50)

    def estimate_case(self, case):
        # Per-view model points: with per-view SAT labels, each view's own S_v p.
        P = case.model_points if case.symmetries is None else case.view_model_points
        res = refine_pose(case.obs, P, case.T_world_obj, self.config,
                          observations=case.true_inliers)
        return res.T_world_obj, True


class SymmetryUnaware:
    """A solver run without the symmetry group (to show what the group buys)."""

    def __init__(self, solver):
        self.solver = solver

    def estimate(self, obs, model_points, symmetries=None):
        return self.solver.estimate(obs, model_points)


def symmetric_best(T: np.ndarray, T_gt: np.ndarray, symmetries: np.ndarray | None) -> np.ndarray:
    """The equivalent pose T·S closest in rotation to T_gt (T itself without symmetries)."""
    if symmetries is None:
        return T
    cand = T @ symmetries
    return cand[int(np.argmin(rotation_error_deg(cand, T_gt[None])))]


def summarize(
    errors: dict[str, np.ndarray], times_ms: np.ndarray, cpu_ms: np.ndarray
) -> dict[str, float]:
    """Recalls (%), median errors and time statistics of one method on one setting."""
    r, t, add, diam = errors["rot"], errors["trans"], errors["add"], errors["diameter"]
    return {
        "recall_5mm_10deg": float(100 * np.mean((r < 10) & (t < 5))),
        "recall_2mm_3deg": float(100 * np.mean((r < 3) & (t < 2))),
        "recall_add_0.1d": float(100 * np.mean(add < 0.1 * diam)),
        "median_rot_deg": float(np.median(r)),
        "median_trans_mm": float(np.median(t)),
        "failures": int(np.sum(~errors["success"])),
        "median_ms": float(np.median(times_ms)),
        "p90_ms": float(np.percentile(times_ms, 90)),
        "median_cpu_ms": float(np.median(cpu_ms)),
        "p90_cpu_ms": float(np.percentile(cpu_ms, 90)),
    }


def run_setting(name, sim: SimulationConfig, solvers: dict, oracle: bool, n: int, seed: int,
                unaware: tuple = ()):
    """All methods on the same n simulated cases; returns {method: summary}.

    Symmetric settings (``sim.symmetry_order >= 2``) give every solver the group, score
    the errors up to symmetry, and add ``<name>_nosym`` rows for the ``unaware`` solvers.
    """
    rng = np.random.default_rng(seed)
    cases = [simulate_case(sim, rng) for _ in range(n)]
    methods = dict(solvers)
    if sim.symmetry_order >= 2:
        methods.update({f"{m}_nosym": SymmetryUnaware(solvers[m]) for m in unaware
                        if m in solvers})
    if oracle:
        methods["oracle"] = OracleSolver()
    out = {}
    for mname, solver in methods.items():
        rot, trans, add, ok, ms, cpu = [], [], [], [], [], []
        for case in tqdm(cases, desc=f"{name} {mname}", leave=False, disable=None):
            t0, c0 = time.perf_counter(), time.process_time()
            if isinstance(solver, OracleSolver):
                T, success = solver.estimate_case(case)
            else:
                est = solver.estimate(case.obs, case.model_points, symmetries=case.symmetries)
                T, success = est.T_world_obj, est.success
            ms.append(1e3 * (time.perf_counter() - t0))
            cpu.append(1e3 * (time.process_time() - c0))
            ok.append(bool(success))
            if success:
                T = symmetric_best(T, case.T_world_obj, case.symmetries)
                rot.append(float(rotation_error_deg(T, case.T_world_obj)))
                trans.append(float(translation_error_mm(T, case.T_world_obj)))
                add.append(float(add_error(T, case.T_world_obj, case.model_points)))
            else:
                rot.append(np.inf)
                trans.append(np.inf)
                add.append(np.inf)
        errors = {"rot": np.array(rot), "trans": np.array(trans), "add": np.array(add),
                  "success": np.array(ok), "diameter": cases[0].diameter}
        out[mname] = summarize(errors, np.array(ms), np.array(cpu))
    return out


def format_table(results: dict[str, dict[str, dict]]) -> str:
    """Markdown table: one row per (setting, method)."""
    head = ("| setting | method | (5mm,10°) % | (2mm,3°) % | ADD<0.1d % | med rot ° | "
            "med trans mm | med ms | p90 ms | med CPU ms |")
    lines = [head, "|" + "---|" * 10]
    for setting, methods in results.items():
        for m, s in methods.items():
            lines.append(
                f"| {setting} | {m} | {s['recall_5mm_10deg']:.1f} | {s['recall_2mm_3deg']:.1f} | "
                f"{s['recall_add_0.1d']:.1f} | {s['median_rot_deg']:.2f} | "
                f"{s['median_trans_mm']:.2f} | {s['median_ms']:.1f} | {s['p90_ms']:.1f} | "
                f"{s['median_cpu_ms']:.1f} |"
            )
    return "\n".join(lines)


def run_benchmark(cfg: BenchSolverConfig | DictConfig) -> dict[str, dict[str, dict]]:
    """Run every configured setting; write JSON per setting and a summary; return results."""
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:
        pass
    solvers = {}
    for name, node in cfg.solvers.items():
        try:
            solvers[name] = instantiate(node)
        except BaselineUnavailable as exc:
            print(f"skipping {name}: {exc}", file=sys.stderr)
        except Exception as exc:  # Hydra wraps errors raised by the target
            if isinstance(exc.__cause__, BaselineUnavailable):
                print(f"skipping {name}: {exc.__cause__}", file=sys.stderr)
            else:
                raise
    n = cfg.quick_instances if cfg.quick else cfg.instances
    names = list(cfg.quick_settings) if cfg.quick else list(cfg.settings)
    jobs = [(s, v, cfg.num_points) for s in names for v in cfg.views]
    if not cfg.quick:
        jobs += [(s, v, p) for s in cfg.extra_settings for v in cfg.views
                 for p in cfg.extra_num_points]
    out_dir = Path(cfg.output_dir)
    results = {}
    for setting, V, N in jobs:
        if setting not in cfg.settings:
            raise ValueError(f"settings: unknown setting {setting!r}, have {list(cfg.settings)}")
        params = dict(cfg.settings[setting])
        sim = SimulationConfig(num_views=V, num_points=N, **params)
        key = f"{setting}_V{V}_N{N}"
        res = run_setting(key, sim, solvers, cfg.oracle, n, cfg.seed,
                          tuple(getattr(cfg, "symmetry_unaware", ())))
        results[key] = res
        _write_json(out_dir / f"{key}.json", {
            "setting": setting, "num_views": V, "num_points": N, "instances": n,
            "simulation": params, "threads": 1, "results": res,
        })
        print(format_table({key: res}).split("\n", 2)[-1], flush=True)
    table = format_table(results)
    _write_json(out_dir / "summary.json", {"quick": bool(cfg.quick), "instances": n,
                                           "results": results})
    return results, table


@hydra.main(config_path="../configs", config_name="bench_solver", version_base="1.3")
def main(cfg: DictConfig) -> None:
    print(OmegaConf.to_yaml({k: v for k, v in cfg.items() if k != "solvers"}))
    _, table = run_benchmark(cfg)
    print()
    print(table)


if __name__ == "__main__":
    main()
