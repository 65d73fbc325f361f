"""Keypoint-network training runs (dkpmv/training/keypoints.py over the shared loop,
scripts/train.py, configs/train.yaml) and shipping one (dkpmv/export_weights.py).

The tests train the real KeypointNet-SAT (shrunk by config overrides to a 32-pixel,
16-keypoint model so a step takes milliseconds) on crops of the session's tiny synthetic
training set (``synth_root``, tests/training/conftest.py).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from training_helpers import REPO, compose_config, run_overrides

from dkpmv.data.crops import CropConfig, KeypointCropDataset
from dkpmv.models import register_model_schema
from dkpmv.objects import get_object
from dkpmv.training.config import register_configs
from dkpmv.training.keypoints import train

register_configs()
register_model_schema()

#: A model small enough for CPU tests (every part of the real network is still there).
MICRO_MODEL = [
    "model.crop_size=32", "model.levels=3", "model.initial_bits=2", "model.num_keypoints=16",
    "model.stem_width=8", "model.widths=[8,8,16,16]", "model.decoder_widths=[16,8,8]",
    "model.node_dim=16", "model.num_heads=2", "model.knn=8", "model.initial_gnn_layers=1",
]


def _compose(overrides: list[str]):
    return compose_config("train", overrides)


def _run_overrides(root: Path, run_dir: Path, *extra: str) -> list[str]:
    return MICRO_MODEL + run_overrides(root, run_dir) + [
        "trainer.max_steps=20", "trainer.warmup_steps=4", "trainer.log_every=5",
        "trainer.val_every=10", "trainer.ckpt_every=10", "trainer.val_max_crops=8",
        "trainer.num_panels=2", *extra]


@pytest.fixture(scope="module")
def full_run(synth_root, tmp_path_factory):
    """20 uninterrupted CPU steps (the smoke run and the reference of the resume test)."""
    run_dir = tmp_path_factory.mktemp("run_full")
    return train(_compose(_run_overrides(synth_root, run_dir)))


# ----------------------------------------------------------------------------- runs


def test_smoke_20_steps_writes_events_and_checkpoints(full_run, synth_root):
    from dkpmv.models import KeypointPredictor

    r = full_run
    assert r.step == 20 and r.start_step == 0 and not r.stopped_early
    events = list((r.run_dir / "tb").glob("events.out.tfevents.*"))
    assert len(events) == 1 and events[0].stat().st_size > 1000
    assert r.last_checkpoint.is_file() and r.best_checkpoint.is_file()
    assert (r.run_dir / "metrics.json").is_file()
    assert not list(r.run_dir.glob(".*tmp*"))  # atomic writes leave no temporaries
    ckpt = torch.load(r.last_checkpoint, map_location="cpu", weights_only=True)
    for key in ("model", "model_config", "keypoints_3d", "object", "crop_config", "optimizer",
                "scheduler", "step", "rng", "config"):
        assert key in ckpt, key
    assert ckpt["step"] == 20 and ckpt["object"] == "gear"
    assert ckpt["config"]["trainer"]["max_steps"] == 20
    assert ckpt["crop_config"]["sat"] is True and ckpt["crop_config"]["crop_size"] == 32
    split = ckpt["data_split"]  # whole scenes held out
    assert split["val"] and not {s.split("_")[0] for s in split["train"]} & {
        s.split("_")[0] for s in split["val"]}
    m = r.final_metrics
    assert m.num_crops > 0 and np.isfinite(m.err_px_mean) and 0 <= m.roi_accuracy <= 1
    assert m.sym_err_px_mean <= m.err_px_mean + 1e-9
    assert np.isfinite(r.last_loss) and r.items_per_second > 0

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(events[0]), size_guidance={"images": 4})
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"train/total", "train/roi", "train/code_level_1", "train/code_level_3",
            "train/lr", "train/crops_per_s", "val/err_px_mean", "val/sym_err_px_mean",
            "val/within_1_cell", "val/roi_accuracy"} <= tags
    assert acc.Tags()["images"]

    # contract 5: the predictor loads best.pt and reads crops made like the training crops
    pred = KeypointPredictor.from_checkpoint(r.best_checkpoint)
    crop_config = CropConfig(**ckpt["crop_config"])
    val = KeypointCropDataset(synth_root / "Gear_synthetic", get_object("gear"), crop_config)
    item = val[0]
    out = pred.predict_crops(item["image"][None].numpy(), item["crop"][None].numpy())
    assert out.keypoints.shape == (1, 16, 2) and np.isfinite(out.keypoints).all()
    np.testing.assert_allclose(pred.keypoints_3d, np.asarray(ckpt["keypoints_3d"]))
    # the validation's confidence calibration travels with the checkpoint: solver weights
    assert m.calibration is not None and m.calibration.num_keypoints > 0
    assert pred.calibration is not None
    np.testing.assert_allclose(out.weights, pred.calibration.weights(out.confidence))
    assert ((out.weights > 0) & (out.weights <= 1 + 1e-12)).all()


def test_resume_is_exact(full_run, synth_root, tmp_path):
    """Stopped at step 10 and resumed, the run ends bit-identical to the uninterrupted one
    (the first half even loads its crops in a worker process: items depend only on
    (seed, epoch, index))."""
    overrides = _run_overrides(synth_root, tmp_path)
    first = train(_compose(overrides + ["trainer.stop_at_step=10", "trainer.num_workers=1"]))
    assert first.step == 10 and first.stopped_early
    # written before KeypointNetConfig.decoding existed: it still resumes (at its default)
    ckpt = torch.load(first.last_checkpoint, map_location="cpu", weights_only=False)
    del ckpt["model_config"]["decoding"]
    torch.save(ckpt, first.last_checkpoint)
    second = train(_compose(overrides + ["resume=true"]))
    assert second.start_step == 10 and second.step == 20
    a = torch.load(full_run.last_checkpoint, map_location="cpu", weights_only=True)
    b = torch.load(second.last_checkpoint, map_location="cpu", weights_only=True)
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    for i, st in a["optimizer"]["state"].items():
        for k, v in st.items():
            assert torch.equal(v, b["optimizer"]["state"][i][k]), (i, k)
    assert a["scheduler"]["last_epoch"] == b["scheduler"]["last_epoch"] == 20
    with pytest.raises(FileNotFoundError, match="resume=true"):
        train(_compose(_run_overrides(synth_root, tmp_path / "empty") + ["resume=true"]))


def test_time_budget_stops_validates_and_checkpoints(synth_root, tmp_path):
    r = train(_compose(_run_overrides(synth_root, tmp_path, "trainer.max_time_min=1e-6")))
    assert r.stopped_early and r.step == 1
    # The budget was spent by the first step: the schedule was at its annealed end.
    assert r.last_lr == pytest.approx(1e-3 * 0.01)
    assert r.final_metrics is not None and r.best_checkpoint is not None
    assert torch.load(r.last_checkpoint, weights_only=True)["step"] == 1


@pytest.mark.slow
def test_compiled_training_checkpoints_the_plain_module(full_run, synth_root, tmp_path):
    """``trainer.compile=true`` trains through torch.compile; the checkpoint holds the
    plain module's keys and reads back into a predictor, and the run reaches a loss like
    the eager one's (the compiled kernels differ only in rounding)."""
    from dkpmv.models import KeypointPredictor

    r = train(_compose(_run_overrides(synth_root, tmp_path, "trainer.compile=true")))
    assert r.step == full_run.step
    ckpt = torch.load(r.last_checkpoint, map_location="cpu", weights_only=True)
    assert not any("_orig_mod" in k for k in ckpt["model"])
    assert KeypointPredictor.from_checkpoint(r.last_checkpoint, device="cpu").model
    assert r.last_loss == pytest.approx(full_run.last_loss, rel=0.05)


def _ddp_worker(rank: int, port: int, overrides: list[str], out: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank),
                      LOCAL_RANK=str(rank), WORLD_SIZE="2")
    result = train(_compose(overrides))
    Path(out, f"rank{rank}.txt").write_text(f"{result.step} {result.final_metrics is None}")


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ddp_two_cpu_processes(synth_root, tmp_path):
    """Two gloo processes (spawned, init from env): the run finishes on both ranks, rank 0
    alone logs and checkpoints, and both ranks' RNG states are saved. Spawned, not forked:
    a fork of a pytest-xdist worker that already ran torch inherits its thread pools'
    locks, and rank 1 then hung now and then (seen on fresh-clone CI and under -n 2)."""
    import multiprocessing as mp

    run_dir = tmp_path / "ddp"
    overrides = [o.replace("trainer.max_steps=20", "trainer.max_steps=6")
                 for o in _run_overrides(synth_root, run_dir)]
    ctx = mp.get_context("spawn")
    port = _free_port()
    procs = [ctx.Process(target=_ddp_worker, args=(r, port, overrides, str(tmp_path)))
             for r in (0, 1)]
    for p in procs:
        p.start()
    try:
        for p in procs:
            p.join(timeout=120)
        codes = [p.exitcode for p in procs]
    finally:
        for p in procs:  # a rank that hangs must not outlive the test (it held a CI worker)
            if p.is_alive():
                p.kill()
                p.join(timeout=10)
    assert codes == [0, 0], f"exit codes {codes} (None: the rank hung past 120 s)"
    assert (tmp_path / "rank0.txt").read_text() == "6 False"
    assert (tmp_path / "rank1.txt").read_text() == "6 True"  # metrics live on rank 0
    ckpt = torch.load(run_dir / "last.pt", map_location="cpu", weights_only=True)
    assert ckpt["step"] == 6 and ckpt["world_size"] == 2 and len(ckpt["rng"]) == 2
    assert not torch.equal(ckpt["rng"][0]["torch"], ckpt["rng"][1]["torch"])
    assert len(list((run_dir / "tb").glob("events.out.tfevents.*"))) == 1


@pytest.mark.slow
def test_torchrun_two_processes(synth_root, tmp_path):
    """`torchrun --nproc_per_node=2 scripts/train.py ...` (gloo): rank 0 alone logs and
    checkpoints, both ranks' RNG states are saved, workers load the data."""
    run_dir = tmp_path / "ddp"
    overrides = _run_overrides(synth_root, run_dir, "trainer.num_workers=1")
    overrides = [o.replace("trainer.max_steps=20", "trainer.max_steps=6") for o in overrides]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           str(REPO / "scripts" / "train.py"), *overrides, "hydra.run.dir=" + str(tmp_path / "h")]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    ckpt = torch.load(run_dir / "last.pt", map_location="cpu", weights_only=True)
    assert ckpt["step"] == 6 and ckpt["world_size"] == 2 and len(ckpt["rng"]) == 2
    assert not torch.equal(ckpt["rng"][0]["torch"], ckpt["rng"][1]["torch"])
    assert len(list((run_dir / "tb").glob("events.out.tfevents.*"))) == 1


# ------------------------------------------------------------------ shipping a run
def test_export_run_ships_half_weights_with_provenance(full_run, tmp_path, monkeypatch):
    """scripts/export_weights.py's core: slim file, validated precision, manifest entry
    with the training command and time read from the run's Hydra folder, end-to-end
    recalls from an eval folder; the result loads through from_pretrained."""
    import json

    from dkpmv.export_weights import ExportConfig, export_run
    from dkpmv.models import KeypointPredictor
    from dkpmv.models.zoo import read_manifest

    run = full_run.run_dir
    hydra_dir = run.parent / "2026-01-01_00-00-00"
    (hydra_dir / ".hydra").mkdir(parents=True)
    (hydra_dir / ".hydra" / "overrides.yaml").write_text(
        f"- object=gear\n- trainer.max_steps=20\n- run_dir={run}\n")
    (hydra_dir / "train.log").write_text(
        "[2026-01-01 00:00:05,001][dkpmv.training.loop][INFO] - training gear\n"
        "[2026-01-01 00:03:05,001][train][INFO] - step 20\n")
    eval_dir = tmp_path / "eval4"
    eval_dir.mkdir()
    (eval_dir / "results_dkpmv.json").write_text(json.dumps({
        "rows": {"gear": {"add": 91.0, "rt_5_10": 80.5}},
        "labels": {"add": "ADD", "rt_5_10": "(5mm,10°)"},
        "meta": {"sensor": "ensenso", "views": 4, "detector": "gt"}}))
    out = tmp_path / "weights"
    entry = export_run(ExportConfig(object="gear", run=str(run), weights_dir=str(out),
                                    eval_dirs=[str(eval_dir)], render_command="render it",
                                    max_half_error_increase_px=1e9))
    assert entry.command == ("python scripts/train.py object=gear trainer.max_steps=20 "
                             f"run_dir={run}")
    assert entry.train_minutes == 3.0 and entry.steps == 20 and entry.dtype == "float16"
    assert entry.end_to_end["ensenso_4views"]["ADD"] == 91.0
    assert set(entry.half_check) == {"float32_sym_err_px_mean", "float16_sym_err_px_mean"}
    assert entry.val["num_crops"] > 0 and read_manifest(out)["gear"] == entry
    assert (out / "gear.pt").stat().st_size < full_run.best_checkpoint.stat().st_size / 2
    assert not list(out.glob(".*tmp"))
    monkeypatch.setenv("DKPMV_WEIGHTS", str(out))
    pred = KeypointPredictor.from_pretrained("gear")
    assert pred.object_name == "gear" and pred.crop_size == 32
    # the shipped file carries the calibration fitted on the run's validation crops
    assert pred.calibration is not None and pred.calibration.num_keypoints > 0

    strict = ExportConfig(object="gear", run=str(run), weights_dir=str(tmp_path / "w2"),
                          max_half_error_increase_px=-1.0)  # float16 can never pass
    assert export_run(strict).dtype == "float32"
    with pytest.raises(ValueError, match="trained for 'gear', not 'zigzag'"):
        export_run(ExportConfig(object="zigzag", run=str(run), weights_dir=str(out)))
    with pytest.raises(FileNotFoundError, match="no Hydra folder"):
        (hydra_dir / ".hydra" / "overrides.yaml").write_text("- object=gear\n")
        export_run(ExportConfig(object="gear", run=str(run), weights_dir=str(out)))


def test_compile_without_a_cpp_compiler_is_a_clear_error(monkeypatch):
    from dkpmv.training.loop import check_compiler

    monkeypatch.setenv("CXX", "no-such-compiler-dkpmv")
    with pytest.raises(RuntimeError, match="trainer.compile=true.*no-such-compiler-dkpmv"):
        check_compiler(torch.device("cpu"))
    check_compiler(torch.device("cuda"))  # nothing to check off the CPU
    monkeypatch.delenv("CXX")
    import shutil

    if shutil.which("g++"):
        check_compiler(torch.device("cpu"))
