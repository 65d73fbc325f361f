"""Ablation runner: variant expansion, table assembly, and a tiny-budget run (slow)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from config_helpers import compose_config

from dkpmv.ablation import (
    assemble_rows,
    expand_variants,
    register_configs,
    run_ablation,
    write_table,
)
from dkpmv.configs import CONFIG_DIR
from dkpmv.eval.tables import ResultTable


def compose_runner(overrides):
    return compose_config("ablations", overrides, register=register_configs)


def test_every_shipped_ablation_composes_and_expands(tmp_path):
    expected = {"sat": 6, "gnn": 2, "solver": 1, "views": 2}
    for name, n in expected.items():
        cfg = compose_runner([f"ablation={name}", "budget.max_steps=7", "dry_run=true",
                              f"out_root={tmp_path}"])
        res = run_ablation(cfg, progress=False)
        assert len(res.variants) == n, name
        for v in res.variants:
            assert v.train[0] == f"object={cfg.ablation.object}"
            assert v.train[-1] == "trainer.max_steps=7"
            assert v.eval[0] == f"object={cfg.ablation.object}"
        assert not (tmp_path / name).exists()  # dry run writes nothing


def test_grid_expansion_and_shared_trainings():
    sat = compose_runner(["ablation=sat"]).ablation
    vs = expand_variants(sat, extra_train=["data.root=/d"], budget=["trainer.max_steps=5"])
    assert [v.name for v in vs] == ["no_sat-N64", "no_sat-N128", "no_sat-N256",
                                    "sat-N64", "sat-N128", "sat-N256"]
    assert vs[0].train == ("object=tube_fitting", "data.root=/d", "sat=false",
                           "data.num_keypoints=64", "trainer.max_steps=5")
    assert vs[0].label == "w/o SAT N64"
    assert len({v.train_key for v in vs}) == 6
    views = expand_variants(compose_runner(["ablation=views"]).ablation)
    assert len({v.train_key for v in views}) == 1  # one model, two evaluations
    assert [v.eval[-1] for v in views] == ["views=4", "views=8"]
    # a budget change is a different training
    other = expand_variants(compose_runner(["ablation=views"]).ablation,
                            budget=["trainer.max_steps=9"])
    assert other[0].train_key != views[0].train_key

    spec = {"name": "x", "object": "gear", "variants": [{"name": "a", "eval": ["views=4"]}],
            "grid": [{"name": "V", "key": "views", "values": [4, 8], "target": "eval"},
                     {"name": "sat", "key": "sat", "values": [True], "target": "train"}]}
    vs = expand_variants(spec)
    assert [v.name for v in vs] == ["a-V4-sattrue", "a-V8-sattrue"]
    assert vs[1].eval == ("object=gear", "views=4", "views=8")
    assert vs[0].train == ("object=gear", "sat=true") and vs[0].train_key == vs[1].train_key


@pytest.mark.parametrize("spec, match", [
    ({"name": "x", "object": "gear", "variants": []}, "variants"),
    ({"name": "x", "object": "gear", "variants": [{"name": "a b"}]}, "name"),
    ({"name": "x", "object": "gear", "variants": [{"name": "a"}, {"name": "a"}]}, "duplicate"),
    ({"name": "x", "object": "", "variants": [{"name": "a"}]}, "object"),
    ({"name": "x", "object": "gear", "variants": [{"name": "a"}],
      "grid": [{"name": "g", "key": "k", "values": [1], "target": "both"}]}, "target"),
])
def test_bad_specs_raise(spec, match):
    with pytest.raises(ValueError, match=match):
        expand_variants(spec)


def test_table_assembly(tmp_path):
    """Rows come from each variant's solvers.json and its training's metrics.json."""
    spec = {"name": "t", "object": "gear",
            "variants": [{"name": "a", "label": "A"}, {"name": "b", "train": ["sat=false"]},
                         {"name": "c", "train": ["gnn=edgeconv"]}]}
    vs = expand_variants(spec)
    for v, solvers in zip(vs[:2], (["dkpmv", "min3p"], ["dkpmv"])):
        rows = {s: {"add": 90.0 + i, "rt_5_10": 80.0, "rt_2_3": float("nan"), "match_p": 100.0,
                    "match_r": 99.0} for i, s in enumerate(solvers)}
        ResultTable("x", ["add", "rt_5_10", "rt_2_3", "match_p", "match_r"], rows).write(
            tmp_path / "eval" / v.name, stem="solvers")
    train_dir = tmp_path / "train" / vs[0].train_key
    train_dir.mkdir(parents=True)
    (train_dir / "metrics.json").write_text(json.dumps(
        {"step": 40, "best_error_px": 2.0,
         "final": {"err_px_mean": 3.5, "err_px_median": 2.0, "sym_err_px_mean": None,
                   "within_1_cell": 0.25}}))
    rows = assemble_rows(vs, tmp_path)  # variant c has no evaluation yet: left out
    assert [(r.variant, r.solver) for r in rows] == [("a", "dkpmv"), ("a", "min3p"),
                                                     ("b", "dkpmv")]
    assert rows[1].metrics["add"] == 91.0 and np.isnan(rows[0].metrics["rt_2_3"])
    assert rows[0].metrics["err_px_mean"] == 3.5 and rows[0].metrics["step"] == 40
    assert np.isnan(rows[0].metrics["sym_err_px_mean"]) and np.isnan(rows[2].metrics["step"])
    files = write_table(rows, tmp_path, "T", {"paper": "p"})
    md = files["markdown"].read_text()
    assert md.startswith("**T**") and "| A | min3p | 91.0 | 80.0 | — |" in md
    assert "Paper: p" in md
    table = list(csv.reader(files["csv"].read_text().splitlines()))
    assert table[0][:4] == ["variant", "label", "solver", "add"] and len(table) == 4
    data = json.loads(files["json"].read_text())
    assert data["rows"][0]["metrics"]["rt_2_3"] is None and len(data["rows"]) == 3


def test_oracle_keypoints_skip_training(tmp_path):
    """``ablation=solver keypoints=oracle``: nothing is trained, every solver is evaluated
    on the oracle's keypoints, a rerun re-evaluates nothing."""
    from integration_helpers import make_scene, write_robi_scene

    robi = tmp_path / "robi"
    write_robi_scene(robi, "Gear", make_scene(3, 5, np.random.default_rng(2), scene_number=1))
    overrides = ["ablation=solver", "keypoints=oracle", "keypoints.sigma_px=0.3",
                 "keypoints.num_keypoints=64", f"out_root={tmp_path / 'out'}",
                 f"extra_eval=['data.robi_root={robi}','workers=1']"]
    dry = run_ablation(compose_runner(overrides + ["dry_run=true"]), progress=False)
    v, = dry.variants
    k = v.eval.index("keypoints=oracle")
    assert v.eval[k + 1] == "keypoints.sat=true" and "keypoints.sigma_px=0.3" in v.eval
    res = run_ablation(compose_runner(overrides), progress=False)
    out = tmp_path / "out" / "solver"
    assert not (out / "train").exists()
    assert [r.solver for r in res.rows] == ["dkpmv", "dkpmv_no_refine", "min3p_plain",
                                            "min3p_plain_refine", "min3p", "min3p_refine",
                                            "pnp_fusion", "pnp_fusion_refine"]
    md = res.files["markdown"].read_text()
    # The legend says which paper variant each row is.
    assert "- `min3p_plain`: Min3P w/o NO" in md and "- `dkpmv_no_refine`: Ours w/o NO" in md
    assert json.loads(res.files["json"].read_text())["meta"]["solver_notes"]["min3p"]
    assert res.rows[0].metrics["rt_5_10"] == 100.0 and np.isnan(res.rows[0].metrics["step"])
    assert res.rows[0].metrics["est_per_gt"] == 1.0
    assert "keypoints=oracle σ0.3px" in res.files["markdown"].read_text().splitlines()[0]
    solvers = json.loads((out / "eval" / "all_solvers" / "solvers.json").read_text())
    assert solvers["meta"]["keypoints"] == "oracle σ0.3px"
    stamp = out / "eval" / "all_solvers" / "solvers.json"
    before = stamp.stat().st_mtime_ns
    run_ablation(compose_runner(overrides), progress=False)
    assert stamp.stat().st_mtime_ns == before


@pytest.mark.slow
def test_tiny_budget_run_trains_evaluates_and_resumes(tmp_path):
    """ablation=views with 2 training steps: one shared training, two evaluations, a table;
    a second invocation retrains and re-evaluates nothing."""
    from integration_helpers import make_scene, write_robi_scene

    rng = np.random.default_rng(0)
    robi = tmp_path / "robi"
    write_robi_scene(robi, "Gear", make_scene(3, 8, rng, scene_number=1))
    data = tmp_path / "synth"
    overrides = [
        "ablation=views", f"out_root={tmp_path / 'out'}", "budget.max_steps=2",
        "budget.batch_size=4",
        "extra_train=[" + ",".join(f"'{o}'" for o in [
            f"data.root={data}", "data.render_scenes=3", "data.render_views=2",
            "data.render_scale=0.25", "data.render_workers=1",
            "+data.render_engine.scene={min_instances:2,max_instances:3,decomposition:hull}",
            "data.num_keypoints=32", "data.crop_size=64", "data.levels=4", "model.knn=8",
            "trainer.num_workers=0", "trainer.val_max_crops=8", "trainer.num_panels=2",
            "trainer.device=cpu", "trainer.warmup_steps=1"]) + "]",
        f"extra_eval=['data.robi_root={robi}','workers=1','device=cpu']",
    ]
    res = run_ablation(compose_runner(overrides), progress=False)
    out = tmp_path / "out" / "views"
    assert [(r.variant, r.solver) for r in res.rows] == [("views4", "dkpmv"),
                                                         ("views8", "dkpmv")]
    assert res.rows[0].train_dir == res.rows[1].train_dir
    train_dir = Path(res.rows[0].train_dir)
    assert (train_dir / "metrics.json").is_file() and (train_dir / "last.pt").is_file()
    for r in res.rows:
        assert r.metrics["step"] == 2 and np.isfinite(r.metrics["err_px_mean"])
        for m in ("add", "rt_5_10", "rt_2_3"):
            assert 0.0 <= r.metrics[m] <= 100.0
    for ext in ("md", "json", "csv"):
        assert (out / f"results.{ext}").is_file()
    assert json.loads((out / "eval" / "views8" / "solvers.json").read_text())["meta"][
        "views"] == 8

    stamps = {p: p.stat().st_mtime_ns for p in [train_dir / "last.pt",
                                                out / "eval" / "views4" / "solvers.json"]}
    again = run_ablation(compose_runner(overrides), progress=False)
    assert [r.metrics for r in again.rows] == [r.metrics for r in res.rows]
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps


@pytest.mark.slow
def test_ablation_script_dry_run(tmp_path):
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "scripts/ablation.py", "ablation=sat", "dry_run=true",
         "budget.max_steps=10", f"out_root={tmp_path}", f"hydra.run.dir={tmp_path / 'h'}"],
        cwd=CONFIG_DIR.parent, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("train ->") == 6 and "sat=false data.num_keypoints=64" in proc.stdout
