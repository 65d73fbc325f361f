"""Solver benchmark: DKPMV vs Min3P (PoseLib), per-view PnP fusion and an oracle on
simulated ROBI-like multi-view keypoints (:mod:`dkpmv.pose.simulation`).

Every method runs on the same cases; errors, recalls and ADD are those of the evaluation
(:func:`dkpmv.eval.metrics.pose_errors`: minimum over the symmetry-equivalent ground truths,
(mm, deg) criteria jointly per symmetry element). Times are per instance: wall clock and
process CPU time (the latter is robust to other processes sharing the machine). Schema:
:class:`BenchSolverConfig` (``configs/bench_solver.yaml``); the Fig. 4 sweep is
:mod:`dkpmv.bench.fig4`.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from dkpmv.eval.metrics import pose_errors
from dkpmv.io import atomic_write_json
from dkpmv.paths import PathsConfig
from dkpmv.pose import BaselineUnavailable, SolverConfig, refine_pose
from dkpmv.pose.simulation import SimulationConfig, simulate_case

__all__ = [
    "BenchSolverConfig",
    "OracleSolver",
    "SymmetryUnaware",
    "format_table",
    "instantiate_solvers",
    "register_configs",
    "run_benchmark",
    "run_setting",
    "summarize",
]


@dataclass
class BenchSolverConfig:
    """Schema of configs/bench_solver.yaml (typos fail at composition; the YAML sets only
    what differs from these defaults).

    Attributes:
        quick: the quick setting (``make demo``): ``quick_instances`` per setting and only
            ``quick_settings``.
        instances: simulated instances per setting (full); quick_instances: (quick).
        seed: simulation seed.
        views: view counts run.
        num_points: N keypoints per instance.
        extra_num_points: also run these N for the settings in ``extra_settings``.
        quick_settings: the settings of the quick run.
        oracle: also run the oracle (least squares on the true inliers from the true pose).
        symmetry_unaware: in symmetric settings also run these solvers without the group
            (``<name>_nosym``).
        output_dir: results folder (default ``<paths.outputs_root>/bench_solver``).
        settings: setting name -> fields of :class:`SimulationConfig`.
        solvers: method name -> a composed ``configs/solver`` node.
        fig4: Fig. 4 of the paper: recall and time vs the number of keypoints, per view
            count, for ``fig4_settings`` x ``fig4_solvers`` (+ the oracle) at
            ``fig4_num_points``, ``fig4_instances`` each; ``fig4.{md,json,png}`` in
            ``output_dir``.
        paths: the ``configs/paths`` node.
    """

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
    output_dir: str = "${paths.outputs_root}/bench_solver"
    settings: dict[str, Any] = field(default_factory=dict)
    solvers: dict[str, Any] = field(default_factory=dict)
    fig4: bool = False
    fig4_num_points: list[int] = field(default_factory=lambda: [32, 64, 128, 256, 512])
    fig4_settings: list[str] = field(default_factory=lambda: ["noisy"])
    fig4_solvers: list[str] = field(default_factory=list)
    fig4_instances: int = 100
    paths: PathsConfig = field(default_factory=PathsConfig)


def register_configs() -> None:
    """Register ``bench_solver_schema`` and the solver schemas its defaults compose."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.paths import register_configs as register_paths
    from dkpmv.pose.schemas import register_solver_schemas

    ConfigStore.instance().store(name="bench_solver_schema", node=BenchSolverConfig)
    register_solver_schemas()
    register_paths()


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


def summarize(
    errors: dict[str, np.ndarray], times_ms: np.ndarray, cpu_ms: np.ndarray,
    stage_ms: dict[str, list[float]] | None = None,
) -> dict[str, float]:
    """Recalls (%), median errors and time statistics of one method on one setting.

    ``errors``: per case (n,) arrays ``rot`` (deg), ``trans`` (mm) (inf for failures),
    bools ``rt_5_10``, ``rt_2_3``, ``add_01d`` and ``success``; ``stage_ms``: per-stage
    wall times, their medians are added as ``median_<stage>_ms``.
    """
    return {
        "recall_5mm_10deg": float(100 * np.mean(errors["rt_5_10"])),
        "recall_2mm_3deg": float(100 * np.mean(errors["rt_2_3"])),
        "recall_add_0.1d": float(100 * np.mean(errors["add_01d"])),
        "median_rot_deg": float(np.median(errors["rot"])),
        "median_trans_mm": float(np.median(errors["trans"])),
        "failures": int(np.sum(~errors["success"])),
        "median_ms": float(np.median(times_ms)),
        "p90_ms": float(np.percentile(times_ms, 90)),
        "median_cpu_ms": float(np.median(cpu_ms)),
        "p90_cpu_ms": float(np.percentile(cpu_ms, 90)),
        **{f"median_{k}_ms": float(np.median(v)) for k, v in (stage_ms or {}).items() if v},
    }


def _case_errors(cases, poses: list[np.ndarray | None]) -> dict[str, np.ndarray]:
    """The evaluation's errors of each case's pose (None: a failure, counted wrong)."""
    keys = ("rot", "trans", "rt_5_10", "rt_2_3", "add_01d")
    out = {k: [] for k in keys}
    for case, T in zip(cases, poses):
        if T is None:
            for k, v in zip(keys, (np.inf, np.inf, False, False, False)):
                out[k].append(v)
            continue
        e = pose_errors(T, case.T_world_obj, case.model_points, case.diameter, case.symmetries)
        for k, v in zip(keys, (e.rotation_deg, e.translation_mm, e.rt_5_10, e.rt_2_3,
                               e.add_01d)):
            out[k].append(v[()] if isinstance(v, np.ndarray) else v)
    arrays = {k: np.asarray(v, dtype=bool if k not in ("rot", "trans") else float)
              for k, v in out.items()}
    arrays["success"] = np.array([T is not None for T in poses])
    return arrays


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
        poses, ms, cpu = [], [], []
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
            poses.append(T if success else None)
        out[mname] = summarize(_case_errors(cases, poses), np.array(ms), np.array(cpu), stages)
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


def instantiate_solvers(cfg, names=None) -> dict:
    """The configured solvers (only ``names`` when given); a missing optional baseline
    package skips that solver with a note."""
    from hydra.utils import instantiate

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


def simulation(cfg, setting: str, num_views: int, num_points: int, field_name: str
               ) -> tuple[SimulationConfig, dict]:
    """The :class:`SimulationConfig` of ``cfg.settings[setting]`` at V views, N points, and
    the setting's raw parameters; an unknown setting raises naming ``field_name``."""
    if setting not in cfg.settings:
        raise ValueError(f"{field_name}: unknown setting {setting!r}, have {list(cfg.settings)}")
    from omegaconf import OmegaConf

    node = cfg.settings[setting]
    params = OmegaConf.to_container(node) if OmegaConf.is_config(node) else dict(node)
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}
    return SimulationConfig(num_views=num_views, num_points=int(num_points), **fields), params


def run_benchmark(cfg) -> tuple[dict[str, dict[str, dict]], str]:
    """Run every configured setting; write JSON per setting and a summary to
    ``cfg.output_dir``; return (results, Markdown table)."""
    solvers = instantiate_solvers(cfg)
    n = cfg.quick_instances if cfg.quick else cfg.instances
    names = list(cfg.quick_settings) if cfg.quick else list(cfg.settings)
    jobs = [(s, v, cfg.num_points) for s in names for v in cfg.views]
    if not cfg.quick:
        jobs += [(s, v, p) for s in cfg.extra_settings for v in cfg.views
                 for p in cfg.extra_num_points]
    out_dir = Path(cfg.output_dir)
    results = {}
    for setting, V, N in jobs:
        sim, params = simulation(cfg, setting, V, N, "settings")
        key = f"{setting}_V{V}_N{N}"
        res = run_setting(key, sim, solvers, cfg.oracle, n, cfg.seed,
                          tuple(getattr(cfg, "symmetry_unaware", ())))
        results[key] = res
        atomic_write_json(out_dir / f"{key}.json", {
            "setting": setting, "num_views": V, "num_points": N, "instances": n,
            "simulation": params, "threads": 1, "results": res,
        })
        print(format_table({key: res}).split("\n", 2)[-1], flush=True)
    table = format_table(results)
    atomic_write_json(out_dir / "summary.json", {"quick": bool(cfg.quick), "instances": n,
                                                 "results": results})
    return results, table


def main(cfg) -> str:
    """``scripts/bench_solver.py``: print the config, run the benchmark (or the Fig. 4
    sweep with ``fig4=true``) and print the table; returns it."""
    from omegaconf import OmegaConf

    from dkpmv.bench.fig4 import run_fig4

    print(OmegaConf.to_yaml({k: v for k, v in cfg.items() if k != "solvers"}))
    _, table = run_fig4(cfg) if cfg.fig4 else run_benchmark(cfg)
    print()
    print(table)
    return table
