"""The keypoint-quality ladder (dkpmv.eval.ladder) at a tiny scale: one object, one scene."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from config_helpers import CONFIGS, compose_config
from integration_helpers import make_scene, write_robi_scene

from dkpmv.eval.ladder import (
    LadderEntry,
    checkpoint_model_kind,
    find_model_checkpoint,
    plan_cells,
    register_configs,
    run_ladder,
    summarize_entries,
)


def compose_ladder(overrides):
    return compose_config("ladder", overrides, register=register_configs)


def write_tiny_arch_checkpoint(path: Path, object_name: str = "gear") -> Path:
    """A random-init checkpoint with configs/model/tiny.yaml's architecture (16 keypoints)."""
    import torch
    from omegaconf import OmegaConf

    from dkpmv.models import KeypointNetConfig, KeypointNetSAT, model_checkpoint_entries
    from dkpmv.objects import get_object

    node = OmegaConf.to_container(OmegaConf.load(CONFIGS / "model" / "tiny.yaml"))
    node.pop("defaults", None)
    node.update(gnn="attention", num_keypoints=16, knn=8)
    torch.manual_seed(0)
    obj = get_object(object_name)
    model = KeypointNetSAT(KeypointNetConfig(**node), obj.keypoints(16))
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({**model_checkpoint_entries(model, obj.name, {"enlarge": 1.5, "sat": True}),
                "step": 0}, path)
    return path


def test_default_plan_is_rungs_x_views_plus_one_realsense_row():
    cfg = compose_ladder([])
    cells = plan_cells(cfg)
    assert len(cells) == 4 * 2 + 1
    assert [c.rung for c in cells[:2]] == ["oracle_clean", "oracle_clean"]
    assert (cells[-1].rung, cells[-1].sensor, cells[-1].views) == ("oracle_clean", "realsense", 4)
    assert "keypoints.outlier_fraction=0.2" in cfg.rung_specs.oracle_degraded.eval
    quick = plan_cells(compose_ladder(["rungs=[oracle_degraded]", "views=[8]"]))
    assert [(c.rung, c.sensor, c.views) for c in quick] == [("oracle_degraded", "ensenso", 8)]
    with pytest.raises(ValueError, match="rungs: \\['nope'\\]"):
        plan_cells(compose_ladder(["rungs=[nope]"]))
    with pytest.raises(Exception, match="rung_typo"):
        compose_ladder(["rung_typo=1"])
    with pytest.raises(Exception, match="lable"):
        compose_ladder(["rung_specs.oracle_clean.lable=x"])


def test_all_rows_average_over_objects_and_say_why_rows_are_empty():
    nan = float("nan")
    m = lambda x: {k: x for k in ("add", "rt_5_10", "rt_2_3", "match_p", "match_r",  # noqa
                                  "est_per_gt", "s_net", "s_match", "s_solver")}
    es = [LadderEntry("r", "R", "ensenso", 4, "gear", "dkpmv", m(80.0)),
          LadderEntry("r", "R", "ensenso", 4, "zigzag", "dkpmv", m(100.0)),
          LadderEntry("r", "R", "ensenso", 4, "eye_bolt", "dkpmv", m(nan), "no checkpoint"),
          LadderEntry("t", "T", "ensenso", 4, "gear", "dkpmv", m(nan), "no checkpoint")]
    out = summarize_entries(es)
    all_r = [e for e in out if e.object == "ALL" and e.rung == "r"][0]
    assert all_r.metrics["add"] == 90.0 and all_r.note == "2 of 3 objects"
    all_t = [e for e in out if e.object == "ALL" and e.rung == "t"][0]
    assert math.isnan(all_t.metrics["add"]) and all_t.note == "no checkpoint"


def test_tiny_ladder_one_object_one_scene(tmp_path):
    """oracle_clean and trained_tiny (a tiny-architecture checkpoint) on one Gear scene;
    trained_full has no checkpoint; the RealSense row has no scenes. A rerun evaluates
    nothing again."""
    robi = tmp_path / "robi"
    write_robi_scene(robi, "Gear", make_scene(3, 5, np.random.default_rng(4), scene_number=1))
    ckpts = tmp_path / "train"
    tiny = write_tiny_arch_checkpoint(ckpts / "gear" / "run0" / "best.pt")
    assert checkpoint_model_kind(tiny) == "tiny"
    assert find_model_checkpoint("gear", "tiny", ckpts) == tiny
    assert find_model_checkpoint("gear", "full", ckpts) is None
    out = tmp_path / "ladder"
    overrides = ["objects=[gear]", "rungs=[oracle_clean,trained_tiny,trained_full]",
                 "views=[4]", f"checkpoints_dir={ckpts}", f"out_dir={out}",
                 "solvers=[dkpmv,pnp_fusion]",
                 f"extra_eval=['data.robi_root={robi}','device=cpu']"]
    res = run_ladder(compose_ladder(overrides), progress=False)
    by = {(e.rung, e.sensor, e.object, e.solver): e for e in res.entries}
    clean = by[("oracle_clean", "ensenso", "gear", "dkpmv")]
    assert clean.metrics["rt_5_10"] == 100.0 and clean.metrics["match_r"] == 100.0
    assert clean.metrics["est_per_gt"] == 1.0 and clean.metrics["s_solver"] > 0
    assert by[("oracle_clean", "ensenso", "ALL", "dkpmv")].metrics == clean.metrics
    trained = by[("trained_tiny", "ensenso", "gear", "pnp_fusion")]
    assert trained.note == "" and 0.0 <= trained.metrics["add"] <= 100.0
    assert by[("trained_full", "ensenso", "gear", "dkpmv")].note == "no checkpoint"
    rs = by[("oracle_clean", "realsense", "ALL", "dkpmv")]
    assert "no realsense test scenes" in rs.note and math.isnan(rs.metrics["add"])

    md = (out / "ladder.md").read_text()
    assert "| oracle clean (1 px) | ensenso | 4 | **ALL** | 100.0 | 100.0 |" in md
    assert "| trained tiny | ensenso | 4 | gear |" in md
    assert "| trained full | ensenso | 4 | gear |" not in md  # an empty cell: its ALL row
    assert "| trained full | ensenso | 4 | **ALL** |" in md and "no checkpoint" in md
    assert "| trained full | ensenso | 4 | (all) |" in md
    assert "| trained full | ensenso | 4 | pnp_fusion |" not in md
    assert "| trained tiny | ensenso | 4 | pnp_fusion |" in md
    assert "detector=gt" in md.splitlines()[0]
    data = json.loads((out / "ladder.json").read_text())
    assert len(data["rows"]) == len(res.entries) and data["meta"]["main_solver"] == "dkpmv"
    rows = list(csv.reader((out / "ladder.csv").read_text().splitlines()))
    assert rows[0][:6] == ["rung", "label", "sensor", "views", "object", "solver"]
    cell = out / "runs" / "oracle_clean" / "ensenso_4views" / "gear" / "solvers.json"
    meta = json.loads(cell.read_text())["meta"]
    assert meta["keypoints"] == "oracle σ1px" and meta["detector"] == "gt"

    before = cell.stat().st_mtime_ns
    again = run_ladder(compose_ladder(overrides), progress=False)
    assert cell.stat().st_mtime_ns == before
    assert [e.metrics for e in again.entries if e.note == ""] == [
        e.metrics for e in res.entries if e.note == ""]


@pytest.mark.slow
def test_ladder_script(tmp_path):
    import subprocess
    import sys

    robi = tmp_path / "robi"
    write_robi_scene(robi, "Gear", make_scene(2, 4, np.random.default_rng(1), scene_number=1))
    proc = subprocess.run(
        [sys.executable, "scripts/ladder.py", "objects=[gear]", "rungs=[oracle_clean]",
         "views=[4]", "extra_rows=[]", "solvers=[dkpmv]", f"out_dir={tmp_path / 'l'}",
         f"extra_eval=['data.robi_root={robi}']"],
        cwd=CONFIGS.parent, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "| oracle clean (1 px) | ensenso | 4 | gear |" in proc.stdout
