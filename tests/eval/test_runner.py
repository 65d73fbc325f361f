"""ROBI-protocol evaluation (dkpmv.eval.runner, .report) on fixtures in the ROBI test layout.

- With a random-init tiny checkpoint: the whole run (Hydra compose of configs/eval_robi.yaml,
  reading the layout, network, matching, every solver, tables, TensorBoard) is well-formed.
- With an oracle keypoint source injected (``evaluate(..., keypoint_source=)``): a correct
  pipeline scores 100 %, a consistently wrong one 0 %, and the visibility rule decides the
  denominator.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from config_helpers import compose_config
from integration_helpers import (
    OracleKeypoints,
    make_scene,
    pose_error_transform,
    write_robi_scene,
    write_tiny_checkpoint,
)

from dkpmv.build import build_pipeline
from dkpmv.eval import runner as ev
from dkpmv.eval.config import register_configs
from dkpmv.eval.report import summarize
from dkpmv.objects import OBJECT_NAMES, get_object

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
METRICS = ("add", "rt_5_10", "rt_2_3")
N_KP = 32


def compose_eval(overrides: list[str]):
    return compose_config("eval_robi", overrides, register=register_configs)


@pytest.fixture(scope="module")
def robi_fixture(tmp_path_factory):
    """Two Gear scenes x 5 Ensenso views in the ROBI layout; instance 3 of scene 1 is barely
    visible (0.5 in every view: not a valid GT)."""
    root = tmp_path_factory.mktemp("robi")
    rng = np.random.default_rng(11)
    scenes = {1: make_scene(4, 5, rng, scene_number=1, low_visibility=(2,)),
              2: make_scene(3, 5, rng, scene_number=2)}
    for s in scenes.values():
        write_robi_scene(root, "Gear", s)
    ckpt = write_tiny_checkpoint(root / "train" / "gear" / "run0" / "best.pt", "gear", 16)
    return root, scenes, ckpt


def _oracle(scenes, **kw) -> OracleKeypoints:
    gear = get_object("gear")
    return OracleKeypoints(gear.keypoints(N_KP), gear.mesh.vertices, scenes, **kw)


def _built(cfg, keypoint_source=None):
    """The pipeline the run builds for its (one) object's jobs."""
    plan = ev.plan_jobs(cfg)
    return build_pipeline(plan.jobs[0].build, keypoint_source)


def _base(root, ckpt, out_solvers="[dkpmv,pnp_fusion]") -> list[str]:
    return ["object=gear", f"checkpoint={ckpt}", f"data.robi_root={root}", "workers=1",
            f"solvers={out_solvers}", "views=4"]


def _check_table_files(out: Path, stem: str, solvers=None) -> dict:
    """Object tables end in the ALL row; the solver comparison has one row per solver."""
    for ext in ("md", "json", "csv"):
        assert (out / f"{stem}.{ext}").is_file(), f"{stem}.{ext}"
    data = json.loads((out / f"{stem}.json").read_text())
    rows = list(csv.reader((out / f"{stem}.csv").read_text().splitlines()))
    md = (out / f"{stem}.md").read_text()
    assert "ADD" in md
    if solvers is None:
        assert rows[0][0] == "object" and rows[-1][0] == "ALL"
        assert "| **ALL** |" in md
    else:
        assert rows[0][0] == "solver" and [r[0] for r in rows[1:]] == list(solvers)
        assert "| **ALL** |" not in md and data["all"] is None
        assert list(data["rows"]) == list(solvers)
    return data


def test_tiny_checkpoint_run_writes_well_formed_tables(robi_fixture, tmp_path):
    root, _, ckpt = robi_fixture
    cfg = compose_eval(_base(root, ckpt))
    report = ev.evaluate(cfg, tmp_path / "out")
    out = tmp_path / "out"
    assert report.data_source == "robi" and report.out_dir == out
    assert set(report.tables) == {"dkpmv", "pnp_fusion"}
    for s in ("dkpmv", "pnp_fusion"):
        data = _check_table_files(out, f"results_{s}")
        assert list(data["rows"]) == ["gear"]
        assert data["meta"]["views"] == 4 and data["meta"]["detector"] == "gt"
        assert data["meta"]["n_valid"] == {"gear": 6}  # 4 + 3 instances, one invalid
        for m in METRICS:
            v = data["rows"]["gear"][m]
            assert v is not None and 0.0 <= v <= 100.0
        assert data["rows"]["gear"]["match_p"] is not None
    _check_table_files(out, "solvers", ["dkpmv", "pnp_fusion"])
    scenes = json.loads((out / "scenes.json").read_text())
    assert len(scenes) == 2
    for rec in scenes:
        assert len(rec["views"]) == 4 and len(rec["n_detections"]) == 4
        assert {"detection", "keypoints", "matching", "solver/dkpmv",
                "solver/pnp_fusion"} <= set(rec["timings_ms"])
        assert set(rec["solvers"]) == {"dkpmv", "pnp_fusion"}
    assert json.loads((out / "config.json").read_text())["views"] == 4
    assert any((out / "tb").glob("events.out.tfevents.*"))
    assert "ALL" in summarize(report)


def test_oracle_pipeline_scores_100_and_wrong_poses_0(robi_fixture, tmp_path):
    root, scenes, ckpt = robi_fixture
    report = ev.evaluate(compose_eval(_base(root, ckpt)), tmp_path / "good",
                         keypoint_source=_oracle(scenes, noise_px=0.2, seed=0))
    for s in ("dkpmv", "pnp_fusion"):
        row = report.tables[s].rows["gear"]
        assert row["add"] == 100.0 and row["rt_5_10"] == 100.0, (s, row)
        assert row["match_p"] == 100.0 and row["match_r"] == 100.0
    assert report.tables["dkpmv"].rows["gear"]["rt_2_3"] == 100.0
    # the invalid instance is estimated too, but is not in the denominator
    rec = {Path(r.scene_dir).name: r for r in report.records}
    assert rec["Scene_1"].results["dkpmv"].n_valid == 3
    assert rec["Scene_1"].results["dkpmv"].n_estimates == 4
    assert rec["Scene_2"].results["dkpmv"].n_valid == 3

    wrong = _oracle(scenes, noise_px=0.2, seed=0, pose_error=pose_error_transform(25.0, 20.0))
    bad = ev.evaluate(compose_eval(_base(root, ckpt)), tmp_path / "bad", keypoint_source=wrong)
    for s in ("dkpmv", "pnp_fusion"):
        row = bad.tables[s].rows["gear"]
        assert all(row[m] == 0.0 for m in METRICS), (s, row)
        assert row["match_p"] == 100.0  # the tracks are right, only the poses are wrong


def test_completed_views_join_tracks_but_not_the_detection_metrics(robi_fixture, tmp_path):
    """pipeline.complete_views on a detector that misses boxes: the records count the
    completed boxes, the detection metrics are the detector's alone, the completed members
    get ground-truth ids (matching precision stays 100 %) and no score drops."""
    root, scenes, ckpt = robi_fixture
    base = _base(root, ckpt, "[dkpmv]") + ["detector.config.source=projection",
                                           "detector.config.miss_rate=0.3",
                                           "detector.config.seed=2"]
    runs = {}
    for flag in ("false", "true"):
        runs[flag] = ev.evaluate(compose_eval(base + [f"pipeline.complete_views={flag}"]),
                                 tmp_path / flag,
                                 keypoint_source=_oracle(scenes, noise_px=0.2, seed=0))
    plain, completed = runs["false"], runs["true"]
    assert sum(sum(r.n_completed) for r in plain.records) == 0
    assert sum(sum(r.n_completed) for r in completed.records) > 0
    for a, b in zip(plain.records, completed.records):
        assert a.n_detections == b.n_detections
        assert a.detection.summary().scalars() == b.detection.summary().scalars()
    row_a, row_b = plain.tables["dkpmv"].rows["gear"], completed.tables["dkpmv"].rows["gear"]
    assert row_b["match_p"] == 100.0
    assert row_b["match_r"] >= row_a["match_r"]  # (over detections: completions add none)
    assert all(row_b[m] >= row_a[m] for m in METRICS)
    rec = json.loads((tmp_path / "true" / "scenes.json").read_text())
    assert all(len(r["n_completed"]) == 4 and "completion" in r["timings_ms"] for r in rec)


def test_visibility_rule_is_configurable(robi_fixture, tmp_path):
    root, scenes, ckpt = robi_fixture
    cfg = compose_eval(_base(root, ckpt, "[dkpmv]") + ["protocol.visibility_threshold=0.4"])
    report = ev.evaluate(cfg, tmp_path / "out", keypoint_source=_oracle(scenes, noise_px=0.2))
    assert report.tables["dkpmv"].meta["n_valid"] == {"gear": 7}
    assert report.tables["dkpmv"].rows["gear"]["add"] == 100.0


def test_every_object_with_a_checkpoint_and_shards(robi_fixture, tmp_path):
    """object=null evaluates the objects that have <checkpoints_dir>/<obj>/*/best.pt; the
    others are skipped (named in the meta). shard/num_shards split the scenes."""
    root, scenes, _ = robi_fixture
    oracle = _oracle(scenes, noise_px=0.2)
    common = [f"data.robi_root={root}", f"checkpoints_dir={root / 'train'}", "workers=1",
              "solvers=[dkpmv]", "views=4"]
    report = ev.evaluate(compose_eval(common), tmp_path / "all", keypoint_source=oracle)
    table = report.tables["dkpmv"]
    # every object keeps its row; the skipped ones are empty and the ALL row is gear's
    assert list(table.rows) == list(OBJECT_NAMES)
    assert all(np.isnan(v) for v in table.rows["zigzag"].values())
    assert table.all_row()["add"] == table.rows["gear"]["add"]
    assert "Not evaluated: zigzag: no trained run" in summarize(report)
    assert set(table.meta["skipped"]) == {"tube_fitting", "chrome_screw", "eye_bolt", "zigzag",
                                          "din_connector", "dsub_connector"}
    shards = [ev.evaluate(compose_eval(common + [f"shard={i}", "num_shards=2"]),
                          tmp_path / f"shard{i}", keypoint_source=oracle) for i in range(2)]
    assert [len(r.records) for r in shards] == [1, 1]
    assert {Path(r.records[0].scene_dir).name for r in shards} == {"Scene_1", "Scene_2"}


def test_errors_name_the_problem(robi_fixture, tmp_path):
    root, _, ckpt = robi_fixture
    with pytest.raises(FileNotFoundError, match="checkpoint"):
        ev.evaluate(compose_eval(_base(root, tmp_path / "missing.pt")), tmp_path / "a")
    with pytest.raises(ValueError, match="views=9"):
        ev.evaluate(compose_eval(_base(root, ckpt) + ["views=9"]), tmp_path / "b")
    with pytest.raises(RuntimeError, match="zigzag: no ensenso test scenes"):
        ev.evaluate(compose_eval(_base(root, ckpt) + ["object=zigzag"]), tmp_path / "c")
    zigzag = write_tiny_checkpoint(tmp_path / "zigzag.pt", "zigzag", 16)
    with pytest.raises(ValueError, match="trained for object 'zigzag'"):
        ev.evaluate(compose_eval(_base(root, zigzag)), tmp_path / "c")
    with pytest.raises(RuntimeError, match="nothing to evaluate"):
        ev.evaluate(compose_eval([f"data.robi_root={root}", "workers=1",
                                  f"checkpoints_dir={tmp_path / 'none'}"]), tmp_path / "d")


def test_solvers_come_from_the_solver_configs(robi_fixture, tmp_path):
    """``solvers`` picks configs/solver nodes; their overrides reach the solver objects."""
    root, scenes, ckpt = robi_fixture
    oracle = _oracle(scenes, noise_px=0.2)
    cfg = compose_eval(_base(root, ckpt, "[dkpmv,dkpmv_fast]")
                       + ["solver_configs.dkpmv.config.tau1_px=6.5",
                          "+solver@solver_configs.dkpmv_fast=dkpmv_fast"])
    report = ev.evaluate(cfg, tmp_path / "out", keypoint_source=oracle)
    solvers = _built(cfg, oracle).solvers
    assert list(solvers) == ["dkpmv", "dkpmv_fast"]
    assert solvers["dkpmv"].config.tau1_px == 6.5
    assert list(report.solver_table.rows) == ["dkpmv", "dkpmv_fast"]
    assert report.tables["dkpmv_fast"].rows["gear"]["add"] == 100.0
    with pytest.raises(ValueError, match="solvers: \\['nope'\\]"):
        ev.evaluate(compose_eval(_base(root, ckpt, "[dkpmv,nope]")), tmp_path / "bad")


def test_symmetric_fusion_in_the_evaluation(robi_fixture, tmp_path):
    """Perfect SAT keypoints: symmetric_fusion=true gives the solvers the symmetry group and
    every pose is found; false scores lower; auto follows the checkpoint (this one has no
    SAT flag: off); the mode is in the meta."""
    from integration_helpers import SatOracle

    root, scenes, ckpt = robi_fixture
    gear = get_object("gear")
    res = {}
    for mode, value in (("false", "false"), ("true", "true"), ("auto", "null")):
        # a fresh oracle per mode: its noise is drawn as it goes, and auto must see the
        # same keypoints as false to be compared with it
        oracle = SatOracle(gear, gear.keypoints(64), gear.mesh.vertices, scenes, noise_px=0.5)
        cfg = compose_eval(_base(root, ckpt, "[dkpmv]") + [f"symmetric_fusion={value}"])
        report = ev.evaluate(cfg, tmp_path / mode, keypoint_source=oracle)
        estimator = _built(cfg, oracle).estimator
        assert (estimator.symmetries is not None) == (mode == "true")
        assert report.tables["dkpmv"].meta["symmetric_fusion"] == mode
        res[mode] = report.tables["dkpmv"].rows["gear"]
    assert compose_eval(_base(root, ckpt)).symmetric_fusion is None  # auto by default
    assert all(res["true"][m] == 100.0 for m in METRICS)
    assert res["false"]["rt_2_3"] < 100.0
    assert all(res["auto"][m] == res["false"][m] for m in METRICS), res
    with pytest.raises(ValueError, match=r"symmetric_fusion: expected null \(auto\), true or "
                       "false, got 'maybe'"):
        ev.plan_jobs(compose_eval(_base(root, ckpt, "[dkpmv]") + ["symmetric_fusion=maybe"]))


@pytest.mark.parametrize("old, new", [("auto", None), ("true", True), ("False", False)])
def test_old_symmetric_fusion_strings_still_work_with_a_warning(robi_fixture, old, new):
    """``symmetric_fusion=auto`` (the setting before it became bool | null) is None, with a
    FutureWarning that says what to type instead."""
    root, _, ckpt = robi_fixture
    typed = "null" if new is None else str(new).lower()
    cfg = compose_eval(_base(root, ckpt, "[dkpmv]") + [f"symmetric_fusion='{old}'"])
    with pytest.warns(FutureWarning, match=f"type symmetric_fusion={typed} "):
        plan = ev.plan_jobs(cfg)
    assert all(j.build["symmetric_fusion"] is new for j in plan.jobs)


def test_oracle_keypoints_evaluate_every_object_without_a_checkpoint(robi_fixture, tmp_path):
    """keypoints=oracle needs no checkpoint (object=null: every object with scenes), scores
    100 % on exact keypoints, names the source in the title, and reports estimates per
    valid GT; a typo in the oracle's options fails at composition."""
    root, _, _ = robi_fixture
    cfg = compose_eval([f"data.robi_root={root}", "workers=1", "solvers=[dkpmv,pnp_fusion]",
                        "views=4", "keypoints=oracle", "keypoints.sigma_px=0.2",
                        "keypoints.num_keypoints=64", f"checkpoints_dir={tmp_path / 'none'}"])
    report = ev.evaluate(cfg, tmp_path / "out")
    table = report.tables["dkpmv"]
    assert list(table.rows) == list(OBJECT_NAMES) and "zigzag" in table.meta["skipped"]
    assert "no ensenso test scenes" in table.meta["skipped"]["zigzag"]
    assert "keypoints=oracle σ0.2px" in table.title and table.meta["keypoints"] == "oracle σ0.2px"
    assert table.meta["checkpoints"] == {"gear": None}
    assert table.meta["source_fingerprint"] == ev.SOURCE_FINGERPRINT  # provenance
    row = table.rows["gear"]
    assert row["add"] == 100.0 and row["rt_5_10"] == 100.0 and row["match_r"] == 100.0
    # the symmetry-aware keypoint error of σ 0.2 px keypoints (median of a 2D Rayleigh)
    assert 0.1 < row["kp_err"] < 0.4
    assert report.records[0].to_json()["keypoint_error_px"]["count"] > 0
    # ground-truth boxes: every valid object detected, nothing else
    assert row["det_ap50"] == pytest.approx(100.0) and row["det_recall"] == pytest.approx(100.0)
    assert row["ms_det_view"] >= 0
    assert report.records[0].to_json()["detection"]["num_fp"] == 0
    # 7 instances estimated (one of them not a valid GT) over 6 valid ones
    assert row["est_per_gt"] == pytest.approx(7 / 6)
    assert row["dup_per_gt"] == 0.0  # ... and each estimated once
    assert "| est/GT |" in table.to_markdown() and "| 1.17 |" in table.to_markdown()
    estimator = _built(cfg).estimator
    assert estimator.symmetries is not None  # gear is symmetric, the oracle labels with SAT
    assert estimator.keypoint_source.object_name == "gear"
    with pytest.raises(Exception, match="sigma"):
        compose_eval(["keypoints=oracle", "keypoints.sigma=3"])


@pytest.mark.slow
def test_multiprocess_workers_match_in_process(robi_fixture, tmp_path):
    """workers=2 (spawned processes) gives the same records as workers=1."""
    root, _, ckpt = robi_fixture
    one = ev.evaluate(compose_eval(_base(root, ckpt, "[dkpmv]")), tmp_path / "one")
    two = ev.evaluate(compose_eval(_base(root, ckpt, "[dkpmv]") + ["workers=2"]),
                      tmp_path / "two")
    assert [r.scene_dir for r in one.records] == [r.scene_dir for r in two.records]
    for a, b in zip(one.records, two.records):
        assert a.view_stems == b.view_stems and a.n_detections == b.n_detections
        np.testing.assert_allclose(a.poses["dkpmv"], b.poses["dkpmv"], atol=1e-6)


@pytest.mark.slow
def test_eval_robi_script_every_object_and_multirun(robi_fixture, tmp_path):
    """``scripts/eval_robi.py views=4 sensor=ensenso`` (object=null: every object with a
    checkpoint) and the ``-m`` sweep of configs/eval_robi.yaml, as a user runs them."""
    import subprocess
    import sys

    root, _, _ = robi_fixture
    repo = CONFIGS.parent
    common = [f"data.robi_root={root}", f"checkpoints_dir={root / 'train'}", "workers=1",
              "solvers=[dkpmv]"]
    run = subprocess.run(
        [sys.executable, "scripts/eval_robi.py", "views=4", "sensor=ensenso", *common,
         f"hydra.run.dir={tmp_path / 'single'}"], cwd=repo, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "| gear |" in run.stdout and "skipping zigzag" in run.stdout + run.stderr
    assert (tmp_path / "single" / "results_dkpmv.json").is_file()
    sweep = subprocess.run(
        [sys.executable, "scripts/eval_robi.py", "-m", "views=3,4", "sensor=ensenso", *common,
         f"hydra.sweep.dir={tmp_path / 'sweep'}"], cwd=repo, capture_output=True, text=True)
    assert sweep.returncode == 0, sweep.stderr[-3000:]
    for sub in ("ensenso_3views_0", "ensenso_4views_1"):
        data = json.loads((tmp_path / "sweep" / sub / "solvers.json").read_text())
        assert data["meta"]["views"] == int(sub.split("_")[1][0])


def test_sensor_override_reaches_the_jobs_and_the_reader(robi_fixture, tmp_path):
    """``sensor.cx=...`` is in every job's SensorSpec, and a scene read with it (views
    without ``cam_K``, as real ROBI ships them) has that principal point."""
    import shutil

    from dkpmv.data.robi import read_robi_scene

    root, _, ckpt = robi_fixture
    plan = ev.plan_jobs(compose_eval(_base(root, ckpt) + ["sensor.cx=400.25"]))
    assert {j.sensor.cx for j in plan.jobs} == {400.25}
    scene_dir = Path(shutil.copytree(plan.jobs[0].scene_dir, tmp_path / "Gear" / "Scene_1"))
    for f in (scene_dir / "Ensenso" / "Stereo").glob("*.json"):
        lines = f.read_text().splitlines()
        head = json.loads(lines[0])
        head.pop("cam_K", None)
        f.write_text("\n".join([json.dumps(head), *lines[1:]]) + "\n")
    scene = read_robi_scene(scene_dir, plan.jobs[0].sensor)
    assert np.all(scene.K[:, 0, 2] == 400.25)


def test_sensor_override_reaches_the_embedded_test_set(robi_fixture, tmp_path, monkeypatch):
    """The synthetic test set rendered when scenes are missing uses the run's spec
    (``sensor.cx=...`` applied), not the catalogue sensor of that name."""
    import dkpmv.data.synthetic.engine as engine_mod

    root, _, ckpt = robi_fixture
    seen = []
    monkeypatch.setattr(engine_mod, "render_dataset", lambda config: seen.append(config))
    cfg = compose_eval(_base(root, ckpt) + ["sensor.cx=400.25"])
    ev._render_test_set("gear", tmp_path, cfg)
    (config,) = seen
    assert config.split == "test" and config.engine.sensor.cx == 400.25


def test_retired_models_root_key_names_the_new_one(robi_fixture):
    root, _, ckpt = robi_fixture
    with pytest.raises(ValueError, match="paths.models_root"):
        ev.plan_jobs(compose_eval(_base(root, ckpt) + ["data.models_root=/x"]))


def test_workers_refuse_sources_changed_since_the_evaluation_started():
    """A spawned worker that reads other dkpmv sources than its parent imported stops the
    evaluation with an error naming both fingerprints, instead of mixing code versions."""
    assert len(ev.SOURCE_FINGERPRINT) == 12
    with pytest.raises(RuntimeError, match="sources changed.*0123456789ab"):
        ev._run_chunk([], expected_source="0123456789ab")


def test_error_axes_of_a_finished_run(robi_fixture, tmp_path):
    """scripts/error_axes.py's analysis of a run: the oracle's matched valid instances,
    all within a degree about every axis; the JSON is written next to the run."""
    from dkpmv.eval.error_axes import ErrorAxesConfig, error_axes_main

    root, scenes, ckpt = robi_fixture
    ev.evaluate(compose_eval(_base(root, ckpt)), tmp_path / "run",
                keypoint_source=_oracle(scenes, noise_px=0.2, seed=0))
    rows = error_axes_main(ErrorAxesConfig(run_dir=str(tmp_path / "run"),
                                           solvers=["pnp_fusion"]))["pnp_fusion"]
    assert [r.object_name for r in rows] == ["gear"]
    assert rows[0].count == 6 and rows[0].rotation_miss == 0.0
    assert np.all(rows[0].median_components_deg < 1.0)
    data = json.loads((tmp_path / "run" / "error_axes_pnp_fusion.json").read_text())
    assert data["objects"][0]["count"] == 6
    with pytest.raises(ValueError, match="solver"):
        error_axes_main(ErrorAxesConfig(run_dir=str(tmp_path / "run"), solvers=["nope"]))
    with pytest.raises(FileNotFoundError, match="run_dir"):
        error_axes_main(ErrorAxesConfig(run_dir=str(tmp_path / "missing")))
