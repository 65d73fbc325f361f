"""Solver benchmark: DKPMV vs Min3P (PoseLib), per-view PnP fusion and an oracle.

Simulates ROBI-like multi-view keypoints (dkpmv.pose.simulation), runs every method on
the same cases in one process on ONE CPU thread, prints a table and writes one JSON per
setting to ``output_dir``. Times are per instance: wall clock and process CPU time (the
latter is robust to other processes sharing the machine).

    python scripts/bench_solver.py               # full (make bench)
    python scripts/bench_solver.py quick=true    # quick (make demo)
    python scripts/bench_solver.py fig4=true     # the paper's Fig. 4: recall and time vs
                                                 # N keypoints at 4 and 8 views
                                                 # (fig4.md, fig4.json, fig4.png)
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
    fig4: bool = False
    fig4_num_points: list[int] = field(default_factory=lambda: [32, 64, 128, 256, 512])
    fig4_settings: list[str] = field(default_factory=lambda: ["noisy"])
    fig4_solvers: list[str] = field(default_factory=list)
    fig4_instances: int = 100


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
    errors: dict[str, np.ndarray], times_ms: np.ndarray, cpu_ms: np.ndarray,
    stage_ms: dict[str, list[float]] | None = None,
) -> dict[str, float]:
    """Recalls (%), median errors and time statistics of one method on one setting
    (``stage_ms``: per-stage wall times, their medians are added as ``median_<stage>_ms``)."""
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
        **{f"median_{k}_ms": float(np.median(v)) for k, v in (stage_ms or {}).items() if v},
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
        stages = {"stage1": [], "stage2": [], "stage3": []}
        for case in tqdm(cases, desc=f"{name} {mname}", leave=False, disable=None):
            t0, c0 = time.perf_counter(), time.process_time()
            if isinstance(solver, OracleSolver):
                T, success = solver.estimate_case(case)
            else:
                est = solver.estimate(case.obs, case.model_points, symmetries=case.symmetries)
                T, success = est.T_world_obj, est.success
                for k in stages:
                    stages[k].append(float(est.timings_ms.get(k, 0.0)))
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
        out[mname] = summarize(errors, np.array(ms), np.array(cpu), stages)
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


def _instantiate_solvers(cfg, names=None) -> dict:
    """The configured solvers (only ``names`` when given); a missing optional baseline
    package skips that solver with a note."""
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:
        pass
    solvers = {}
    for name, node in cfg.solvers.items():
        if names is not None and name not in names:
            continue
        try:
            solvers[name] = instantiate(node)
        except BaselineUnavailable as exc:
            print(f"skipping {name}: {exc}", file=sys.stderr)
        except Exception as exc:  # Hydra wraps errors raised by the target
            if isinstance(exc.__cause__, BaselineUnavailable):
                print(f"skipping {name}: {exc.__cause__}", file=sys.stderr)
            else:
                raise
    return solvers


def run_benchmark(cfg: BenchSolverConfig | DictConfig) -> dict[str, dict[str, dict]]:
    """Run every configured setting; write JSON per setting and a summary; return results."""
    solvers = _instantiate_solvers(cfg)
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


def format_fig4_table(results: dict) -> str:
    """Markdown table of the Fig. 4 sweep: one row per (setting, views, method), one column
    group per N."""
    Ns = results["num_points"]
    head = "| setting | views | method | " + " | ".join(
        f"N={n} (5,10) / (2,3) / ms" for n in Ns) + " |"
    lines = [head, "|" + "---|" * (3 + len(Ns))]
    for setting, by_v in results["rows"].items():
        for V, by_m in by_v.items():
            for m, by_n in by_m.items():
                cells = [f"{by_n[str(n)]['recall_5mm_10deg']:.1f} / "
                         f"{by_n[str(n)]['recall_2mm_3deg']:.1f} / "
                         f"{by_n[str(n)]['median_cpu_ms']:.1f}" for n in Ns]
                lines.append(f"| {setting} | {V} | {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot_fig4(results: dict, path: Path) -> Path | None:
    """Fig. 4: (5mm,10°) and (2mm,3°) recall and median CPU time vs N, one column per
    (setting, view count); PNG via matplotlib's Agg backend (None if matplotlib is
    missing)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("fig4: matplotlib not installed, no plot", file=sys.stderr)
        return None
    Ns = results["num_points"]
    panels = [(s, V) for s, by_v in results["rows"].items() for V in by_v]
    fig, axes = plt.subplots(3, len(panels), figsize=(4.2 * len(panels), 9.5), squeeze=False)
    for j, (s, V) in enumerate(panels):
        for m, by_n in results["rows"][s][V].items():
            style = "--" if m == "oracle" else "-"
            for i, key in enumerate(("recall_5mm_10deg", "recall_2mm_3deg", "median_cpu_ms")):
                axes[i, j].plot(Ns, [by_n[str(n)][key] for n in Ns], style, marker="o",
                                label=m)
        axes[0, j].set_title(f"{s}, {V} views")
        for i, lab in enumerate(("(5mm,10°) recall %", "(2mm,3°) recall %",
                                 "median CPU ms / instance")):
            axes[i, j].set_xscale("log", base=2)
            axes[i, j].set_xticks(Ns, [str(n) for n in Ns])
            axes[i, j].set_ylabel(lab)
            axes[i, j].grid(alpha=0.3)
        axes[2, j].set_yscale("log")
        axes[2, j].set_xlabel("keypoints N")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Fig. 4 (simulated): accuracy and run time vs number of keypoints")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_fig4(cfg: BenchSolverConfig | DictConfig) -> tuple[dict, str]:
    """The Fig. 4 sweep: every ``fig4_settings`` x ``views`` x ``fig4_num_points`` on
    ``fig4_instances`` cases (the same cases for every method), for ``fig4_solvers`` and the
    oracle; writes fig4.json, fig4.md and fig4.png to ``output_dir``."""
    names = list(cfg.fig4_solvers) or None
    solvers = _instantiate_solvers(cfg, names)
    rows: dict = {}
    for setting in cfg.fig4_settings:
        if setting not in cfg.settings:
            raise ValueError(
                f"fig4_settings: unknown setting {setting!r}, have {list(cfg.settings)}")
        params = dict(cfg.settings[setting])
        for V in cfg.views:
            by_m: dict = {}
            for N in cfg.fig4_num_points:
                sim = SimulationConfig(num_views=V, num_points=int(N), **params)
                res = run_setting(f"{setting}_V{V}_N{N}", sim, solvers, cfg.oracle,
                                  cfg.fig4_instances, cfg.seed)
                for m, summary in res.items():
                    by_m.setdefault(m, {})[str(N)] = summary
                print(format_table({f"{setting}_V{V}_N{N}": res}).split("\n", 2)[-1],
                      flush=True)
            rows.setdefault(setting, {})[V] = by_m
    results = {"num_points": [int(n) for n in cfg.fig4_num_points], "views": list(cfg.views),
               "instances": int(cfg.fig4_instances), "threads": 1, "rows": rows}
    out_dir = Path(cfg.output_dir)
    table = format_fig4_table(results)
    _write_json(out_dir / "fig4.json", {**results, "rows": {
        s: {str(V): by_m for V, by_m in by_v.items()} for s, by_v in rows.items()}})
    (out_dir / "fig4.md").write_text(
        "Recall (5mm,10°) % / (2mm,3°) % / median CPU ms per instance, one thread, "
        f"{cfg.fig4_instances} instances per cell.\n\n" + table + "\n")
    png = plot_fig4(results, out_dir / "fig4.png")
    if png is not None:
        print(f"fig4: wrote {png}", file=sys.stderr)
    return results, table


@hydra.main(config_path="../configs", config_name="bench_solver", version_base="1.3")
def main(cfg: DictConfig) -> None:
    print(OmegaConf.to_yaml({k: v for k, v in cfg.items() if k != "solvers"}))
    if cfg.fig4:
        _, table = run_fig4(cfg)
    else:
        _, table = run_benchmark(cfg)
    print()
    print(table)


if __name__ == "__main__":
    main()
