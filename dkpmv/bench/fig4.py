"""The paper's Fig. 4 on simulated keypoints: recall and run time vs the number of
keypoints N, per view count (``scripts/bench_solver.py fig4=true``).

Writes ``fig4.json``, ``fig4.md`` and ``fig4.png`` (matplotlib Agg; skipped with a note
when matplotlib is missing) to ``cfg.output_dir``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from dkpmv.bench.solver import format_table, instantiate_solvers, run_setting, simulation
from dkpmv.io import atomic_path, atomic_write_json, atomic_write_text

__all__ = ["format_fig4_table", "plot_fig4", "run_fig4"]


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
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def run_fig4(cfg) -> tuple[dict, str]:
    """The Fig. 4 sweep: every ``fig4_settings`` x ``views`` x ``fig4_num_points`` on
    ``fig4_instances`` cases (the same cases for every method), for ``fig4_solvers`` and the
    oracle; writes fig4.json, fig4.md and fig4.png to ``output_dir``."""
    solvers = instantiate_solvers(cfg, list(cfg.fig4_solvers) or None)
    rows: dict = {}
    for setting in cfg.fig4_settings:
        for V in cfg.views:
            by_m: dict = {}
            for N in cfg.fig4_num_points:
                sim, _ = simulation(cfg, setting, V, N, "fig4_settings")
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
    atomic_write_json(out_dir / "fig4.json", {**results, "rows": {
        s: {str(V): by_m for V, by_m in by_v.items()} for s, by_v in rows.items()}})
    atomic_write_text(out_dir / "fig4.md",
                      "Recall (5mm,10°) % / (2mm,3°) % / median CPU ms per instance, one "
                      f"thread, {cfg.fig4_instances} instances per cell.\n\n" + table + "\n")
    png = plot_fig4(results, out_dir / "fig4.png")
    if png is not None:
        print(f"fig4: wrote {png}", file=sys.stderr)
    return results, table
