"""Smoke test of scripts/bench_solver.py: composes its Hydra config and runs two cases."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_bench_solver_quick_runs(tmp_path):
    pytest.importorskip("hydra")
    spec = importlib.util.spec_from_file_location("bench_solver", ROOT / "scripts/bench_solver.py")
    bench = importlib.util.module_from_spec(spec)
    sys.modules["bench_solver"] = bench  # dataclasses resolve their module by name
    spec.loader.exec_module(bench)
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose(config_name="bench_solver", overrides=[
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
        with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
            compose(config_name="bench_solver", overrides=["typo_field=1"])


def test_bench_solver_symmetric_setting(tmp_path):
    pytest.importorskip("hydra")
    spec = importlib.util.spec_from_file_location("bench_solver", ROOT / "scripts/bench_solver.py")
    bench = importlib.util.module_from_spec(spec)
    sys.modules["bench_solver"] = bench
    spec.loader.exec_module(bench)
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose(config_name="bench_solver", overrides=[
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
