"""scripts/bench_model.py: a Hydra app over dkpmv.bench.model (composed as the script does)."""

import json

import pytest
from config_helpers import compose_config

from dkpmv.bench import model as bench_model


def test_bench_model_times_tiny_and_writes_the_report(tmp_path):
    out = tmp_path / "bench_model.json"
    cfg = compose_config("bench_model", ["models=[tiny]", "batch_sizes=[1]", "threads=1",
                                         "min_seconds=0.0", f"out={out}"],
                         register=bench_model.register_configs)
    report = bench_model.main(cfg)
    (row,) = report["results"]
    assert row["model"] == "tiny" and row["batch_size"] == 1 and row["throughput"] > 0
    assert json.loads(out.read_text())["results"] == report["results"]


def test_bench_model_rejects_typos_and_unknown_gnn():
    with pytest.raises(Exception, match="thread"):
        compose_config("bench_model", ["thread=1"], register=bench_model.register_configs)
    cfg = compose_config("bench_model", ["gnn=mlp"], register=bench_model.register_configs)
    with pytest.raises(ValueError, match="gnn"):
        bench_model.main(cfg)


def test_bench_model_times_training_steps_and_compares_them_to_eager(tmp_path, capsys):
    out = tmp_path / "bench_model.json"
    cfg = compose_config("bench_model", [
        "models=[tiny]", "batch_sizes=[1]", "threads=1", "min_seconds=0.0", f"out={out}",
        "train_modes=[eager,channels_last]", "train_batch_size=2"],
        register=bench_model.register_configs)
    report = bench_model.main(cfg)
    rows = report["train_steps"]
    assert [r["mode"] for r in rows] == ["eager", "channels_last"]
    assert all(r["batch_size"] == 2 and r["step_ms"] > 0 and r["iterations"] >= 5
               for r in rows)
    table = capsys.readouterr().out
    assert "| tiny | cpu (1 threads) | eager | 2 |" in table and "1.00x" in table
    bad = compose_config("bench_model", ["train_modes=[jit]"],
                         register=bench_model.register_configs)
    with pytest.raises(ValueError, match="train_modes"):
        bench_model.main(bad)
