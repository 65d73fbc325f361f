"""dkpmv.bench.solver / dkpmv.bench.fig4: composes configs/bench_solver.yaml and runs a few
cases; the benchmark's errors are the evaluation's."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from config_helpers import compose_config

from dkpmv.bench import solver as bench
from dkpmv.bench.fig4 import run_fig4
from dkpmv.pose.simulation import SimulationConfig, simulate_case

ROOT = Path(__file__).resolve().parents[2]
bench.register_configs()


def _compose(overrides: list[str] | None = None):
    """configs/bench_solver.yaml composed with ``overrides``."""
    return compose_config("bench_solver", overrides or [])


def test_bench_solver_quick_runs(tmp_path):
    cfg = _compose([
        "quick=true", "quick_instances=2", "quick_settings=[outliers]", "views=[3]",
        "num_points=48", f"output_dir={tmp_path}",
    ])
    results, table = bench.run_benchmark(cfg)
    key = "outliers_V3_N48"
    assert set(results) == {key}
    assert {"dkpmv", "dkpmv_no_refine", "oracle"} <= set(results[key])
    row = results[key]["dkpmv"]
    assert 0 <= row["recall_2mm_3deg"] <= 100 and row["median_ms"] > 0
    saved = json.loads((tmp_path / f"{key}.json").read_text())
    assert saved["results"]["dkpmv"] == row and saved["threads"] == 1
    assert "| outliers_V3_N48 | dkpmv |" in table
    with pytest.raises(Exception, match="typo_field"):
        _compose(["typo_field=1"])


def test_bench_solver_symmetric_setting(tmp_path):
    cfg = _compose([
        "quick=true", "quick_instances=3", "quick_settings=[symmetric]", "views=[6]",
        "num_points=64", f"output_dir={tmp_path}",
    ])
    results, table = bench.run_benchmark(cfg)
    rows = results["symmetric_V6_N64"]
    assert {"dkpmv", "dkpmv_nosym", "min3p_refine", "oracle"} <= set(rows)
    assert "min3p_nosym" not in rows  # only the configured symmetry_unaware solvers
    # Errors are up to symmetry: the oracle (true per-view labels) is exact within noise.
    assert rows["oracle"]["recall_5mm_10deg"] == 100.0
    assert rows["dkpmv"]["recall_5mm_10deg"] >= rows["dkpmv_nosym"]["recall_5mm_10deg"]


def test_bench_solver_fig4_writes_table_json_and_plot(tmp_path):
    cfg = _compose([
        "fig4=true", "fig4_instances=2", "fig4_num_points=[24,48]", "views=[3]",
        "fig4_solvers=[dkpmv,dkpmv_no_refine]", f"output_dir={tmp_path}",
    ])
    results, table = run_fig4(cfg)
    rows = results["rows"]["noisy"][3]
    assert set(rows) == {"dkpmv", "dkpmv_no_refine", "oracle"}
    assert set(rows["dkpmv"]) == {"24", "48"} and rows["dkpmv"]["48"]["median_cpu_ms"] > 0
    assert "| noisy | 3 | dkpmv |" in table
    saved = json.loads((tmp_path / "fig4.json").read_text())
    assert saved["num_points"] == [24, 48] and "dkpmv" in saved["rows"]["noisy"]["3"]
    assert "N=48" in (tmp_path / "fig4.md").read_text()
    if importlib.util.find_spec("matplotlib") is not None:
        assert (tmp_path / "fig4.png").stat().st_size > 1000


def test_bench_solver_harsh_settings_exist():
    cfg = _compose()
    harsh = cfg.settings.harsh
    assert (harsh.noise_px, harsh.outlier_ratio, harsh.structured_rot_deg,
            harsh.structured_trans_mm) == (4.0, 0.3, 5.0, 5.0)
    noisy = cfg.settings.noisy
    assert (noisy.noise_px, noisy.outlier_ratio, noisy.structured_rot_deg) == (3.0, 0.2, 3.0)
    assert {"clean", "outliers", "structured", "symmetric", "hard"} <= set(cfg.settings)
    assert {"min3p_plain", "dkpmv_fixed", "dkpmv_coord", "dkpmv_scipy"} <= set(cfg.solvers)


def test_errors_are_the_evaluations_up_to_symmetry():
    """A symmetry-equivalent pose is exact under every criterion (ADD over the equivalent
    ground truths, (mm, deg) jointly per element), and a failure counts as wrong."""
    case = simulate_case(SimulationConfig(num_views=3, num_points=32, symmetry_order=6),
                         np.random.default_rng(0))
    T = case.T_world_obj @ case.symmetries[2]
    e = bench._case_errors([case, case], [T, None])
    assert e["rt_2_3"].tolist() == [True, False] and e["add_01d"].tolist() == [True, False]
    assert e["rot"][0] < 1e-6 and e["success"].tolist() == [True, False]


def test_a_list_valued_setting_becomes_a_tuple_and_stays_json():
    cfg = compose_config("bench_solver", ["+settings.custom.occlusion_offset_px=[5.0,20.0]",
                                          "+settings.custom.occlusion_prob=0.5"])
    sim, params = bench.simulation(cfg, "custom", 4, 64, "settings")
    assert sim.occlusion_offset_px == (5.0, 20.0) and sim.num_points == 64
    assert json.loads(json.dumps(params)) == {"occlusion_offset_px": [5.0, 20.0],
                                              "occlusion_prob": 0.5}
    with pytest.raises(ValueError, match="settings: unknown setting 'nope'"):
        bench.simulation(cfg, "nope", 4, 64, "settings")
