"""Training run (dkpmv/train.py, scripts/train.py, configs/train.yaml).

The end-to-end tests train the real KeypointNet-SAT (shrunk by config overrides to a
32-pixel, 16-keypoint model so a step takes milliseconds) on crops of a real synthetic
training set rendered once per session by the project's engine.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException

from dkpmv.data.crops import CropConfig, KeypointCropDataset
from dkpmv.geometry.crop import CropWindow
from dkpmv.geometry.transforms import make_transform, random_rotation
from dkpmv.models import KeypointNetConfig, KeypointNetOutput, register_model_schema
from dkpmv.models.binary_codes import encode_locations
from dkpmv.objects import OBJECT_NAMES, get_object
from dkpmv.train import (
    DataConfig,
    ResumableBatchSampler,
    TrainerConfig,
    draw_keypoint_panels,
    ensure_training_set,
    evaluate_keypoints,
    register_configs,
    train,
    warmup_cosine_factor,
)

REPO = Path(__file__).resolve().parents[1]
CONFIGS = str(REPO / "configs")

register_configs()
register_model_schema()

#: A model small enough for CPU tests (every part of the real network is still there).
MICRO_MODEL = [
    "model.crop_size=32", "model.levels=3", "model.initial_bits=2", "model.num_keypoints=16",
    "model.stem_width=8", "model.widths=[8,8,16,16]", "model.decoder_widths=[16,8,8]",
    "model.node_dim=16", "model.num_heads=2", "model.knn=8", "model.initial_gnn_layers=1",
]
RENDER = dict(render_scenes=4, render_views=2, render_scale=0.25, render_workers=1,
              render_engine={"scene": {"decomposition": "hull", "min_instances": 3,
                                       "max_instances": 5}})


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=CONFIGS, version_base="1.3"):
        return compose("train", overrides=overrides)


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory) -> Path:
    """A tiny rendered Gear training set (4 scenes x 2 views, 320x256), rendered through
    the trainer's own "no training set yet" path."""
    root = tmp_path_factory.mktemp("synthetic")
    obj_dir = ensure_training_set(DataConfig(root=str(root), **RENDER), get_object("gear"),
                                  "ensenso")
    assert obj_dir == root / "Gear_synthetic"
    return root


def _run_overrides(root: Path, run_dir: Path, *extra: str) -> list[str]:
    return MICRO_MODEL + [
        "object=gear", f"run_dir={run_dir}", f"data.root={root}", "data.val_fraction=0.25",
        "trainer.max_steps=20", "trainer.batch_size=4", "trainer.num_workers=0",
        "trainer.num_threads=1", "trainer.warmup_steps=4", "trainer.log_every=5",
        "trainer.val_every=10", "trainer.ckpt_every=10", "trainer.val_max_crops=8",
        "trainer.num_panels=2", *extra,
    ]


@pytest.fixture(scope="module")
def full_run(synth_root, tmp_path_factory):
    """20 uninterrupted CPU steps (the smoke run and the reference of the resume test)."""
    run_dir = tmp_path_factory.mktemp("run_full")
    result = train(_compose(_run_overrides(synth_root, run_dir)))
    return result


# ----------------------------------------------------------------------------- pieces


def test_sampler_resumes_and_shards():
    n, bs = 23, 3
    full = ResumableBatchSampler(n, bs, seed=5)
    it = iter(full)
    batches = [next(it) for _ in range(20)]
    # 23 // 3 = 7 batches per epoch, each epoch a fresh permutation without repeats
    first_epoch = np.concatenate(batches[:7])
    assert len(set(first_epoch.tolist())) == 21
    assert batches[7] != batches[0]
    it_resumed = iter(ResumableBatchSampler(n, bs, seed=5, start_batch=9))
    assert [next(it_resumed) for _ in range(11)] == batches[9:]
    # two ranks of batch 3 share exactly the global batch a single rank of 6 would draw
    single = iter(ResumableBatchSampler(n, 6, seed=5))
    ranks = [iter(ResumableBatchSampler(n, 3, seed=5, rank=r, world_size=2)) for r in (0, 1)]
    for _ in range(8):
        a, b = next(ranks[0]), next(ranks[1])
        assert not set(a) & set(b)
        assert a + b == next(single)
    epoch_items = next(iter(ResumableBatchSampler(n, bs, seed=5, start_batch=7,
                                                  with_epoch=True)))
    assert [e for e, _ in epoch_items] == [1, 1, 1]
    assert [i for _, i in epoch_items] == batches[7]


def test_warmup_cosine_schedule():
    f = [warmup_cosine_factor(s, 100, 10, 0.1) for s in range(101)]
    assert f[0] == pytest.approx(0.1) and f[9] == pytest.approx(1.0)
    assert f[10] == pytest.approx(1.0) and f[100] == pytest.approx(0.1)
    assert all(a >= b for a, b in zip(f[10:], f[11:]))  # monotone decay after warm-up
    assert f[55] == pytest.approx(0.1 + 0.9 * 0.5)        # half way: cosine at pi/2


def test_budget_step_follows_the_larger_of_steps_and_time():
    from dkpmv.train import budget_step

    assert budget_step(10, 1e9, 100, None) == 10  # no budget: by step
    assert budget_step(10, 30.0, 100, 1.0) == 50  # half the minute: half the schedule
    assert budget_step(80, 30.0, 100, 1.0) == 80  # steps ahead of time
    assert budget_step(3, 120.0, 100, 1.0) == 100  # time spent: the schedule's end
    f_end = warmup_cosine_factor(budget_step(3, 120.0, 100, 1.0), 100, 10, 0.01)
    assert f_end == pytest.approx(0.01)


def test_configs_validate():
    with pytest.raises(ValueError, match="trainer.amp_dtype"):
        TrainerConfig(amp_dtype="float8")
    with pytest.raises(ValueError, match="trainer.batch_size"):
        TrainerConfig(batch_size=0)
    with pytest.raises(ValueError, match="data.val_fraction"):
        DataConfig(val_fraction=1.0)


class _Oracle(torch.nn.Module):
    """Returns prepared outputs batch after batch (tests the metric, not a network)."""

    def __init__(self, outputs):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))
        self.outputs = iter(outputs)

    def forward(self, images, teacher_codes=None):
        return next(self.outputs)


def _labels(obj, kp, K, T, window, levels):
    x = kp @ T[:3, :3].T + T[:3, 3]
    uv = x[:, :2] / x[:, 2:] * K[0, 0] + K[:2, 2]
    uvc = window.image_to_crop(uv)
    return uvc, window.contains_crop(uvc), encode_locations(uvc, window.size, levels)


def test_evaluate_keypoints_symmetry_aware():
    """Predictions = the raw pose's projections, labels = a symmetric equivalent: the plain
    error is large, the symmetry-aware one is zero; ROI and bits are scored too."""
    obj = get_object("gear")
    sym = obj.symmetry_transforms()
    assert len(sym) > 1
    kp = obj.keypoints(16)
    rng = np.random.default_rng(3)
    K = np.array([[500.0, 0, 160], [0, 500, 128], [0, 0, 1]])
    S, L, B = 64, 4, 3
    batch = {k: [] for k in ("image", "keypoints", "roi", "codes", "crop", "K", "T_cam_obj_raw")}
    preds, roi_pred, bits = [], [], []
    for _ in range(B):
        T = make_transform(random_rotation(rng), np.array([0.0, 0.0, 300.0]))
        window = CropWindow(160.0, 128.0, 90.0, S)
        uv_raw, in_raw, codes_raw = _labels(obj, kp, K, T, window, L)
        uv_lab, in_lab, codes_lab = _labels(obj, kp, K, T @ sym[1], window, L)
        batch["image"].append(np.zeros((3, S, S), np.float32))
        batch["keypoints"].append(uv_lab)
        batch["roi"].append(in_lab)
        batch["codes"].append(codes_lab)
        batch["crop"].append(window.as_array())
        batch["K"].append(K)
        batch["T_cam_obj_raw"].append(T)
        preds.append(uv_raw)
        roi_pred.append(in_raw)
        bits.append(codes_raw)
    batch = {k: torch.as_tensor(np.stack(v)).float() for k, v in batch.items()}
    out = KeypointNetOutput(
        roi_logits=torch.as_tensor(np.where(np.stack(roi_pred), 5.0, -5.0)).float(),
        bit_logits=torch.as_tensor(np.where(np.stack(bits) > 0, 5.0, -5.0)).float(),
        keypoints_crop=torch.as_tensor(np.stack(preds)).float(), confidence=torch.ones(B, 16),
        mask_logits=None, bits=torch.as_tensor(np.stack(bits)).float(), sample_points=[])
    metrics = evaluate_keypoints(_Oracle([out]), [batch], keypoints_3d=kp, symmetries=sym,
                                 panels=2)
    assert metrics.num_crops == B
    assert metrics.err_px_mean > 1.0
    assert metrics.sym_err_px_mean == pytest.approx(0.0, abs=1e-3)
    assert metrics.sym_within_1_cell == 1.0 and metrics.within_1_cell < 1.0
    assert metrics.sym_roi_accuracy == 1.0
    scale = 90.0 / S
    assert metrics.err_img_px_mean == pytest.approx(metrics.err_px_mean * scale, rel=1e-5)
    assert set(metrics.scalars()) >= {"err_px_mean", "sym_err_px_mean", "bit_accuracy/l0"}
    assert "panels" not in metrics.scalars()
    img = draw_keypoint_panels(**metrics.panels)
    assert img.shape == (2, 2 * S, 2 * S, 3) and img.dtype == np.uint8
    assert (img[..., 1] == 255).any()  # green ground-truth dots drawn

    plain = evaluate_keypoints(_Oracle([out]), [batch])
    assert plain.sym_err_px_mean is None
    assert plain.err_px_mean == pytest.approx(metrics.err_px_mean)


# ----------------------------------------------------------------------------- configs


@pytest.mark.parametrize("model", ["tiny", "full"])
def test_train_config_composes_with_documented_overrides(model):
    cfg = _compose([f"model={model}", "trainer.max_steps=2000", "data.num_keypoints=128",
                    "sat=false", "gnn=edgeconv"])
    assert cfg.model.gnn == "edgeconv" and cfg.sat is False
    assert cfg.trainer.max_steps == 2000 and cfg.data.num_keypoints == 128
    assert cfg.object.name == "gear" and cfg.sensor.name == "ensenso"
    assert cfg.data.root == "data/synthetic" and cfg.resume is False
    trainer = TrainerConfig(**{k: v for k, v in cfg.trainer.items() if k != "betas"})
    assert trainer.max_steps == 2000
    model_cfg = KeypointNetConfig(**{**cfg.model, "num_keypoints": cfg.data.num_keypoints})
    assert model_cfg.gnn == "edgeconv"
    default = _compose([f"model={model}"])
    assert default.model.gnn == "attention" and default.sat is True


@pytest.mark.parametrize("obj", list(OBJECT_NAMES))
def test_train_config_composes_for_every_object(obj):
    cfg = _compose([f"object={obj}", "sensor=realsense", "resume=true", "run_dir=/tmp/x"])
    assert cfg.object.name == obj and cfg.sensor.name == "realsense"


def test_train_config_rejects_typos():
    with pytest.raises(ConfigCompositionException):
        _compose(["trainer.max_stepz=3"])
    with pytest.raises(ConfigCompositionException):
        _compose(["data.num_keypoint=3"])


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
    assert np.isfinite(r.last_loss) and r.crops_per_second > 0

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
    crop_config = CropConfig.from_dict(ckpt["crop_config"])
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
        "[2026-01-01 00:00:05,001][dkpmv.train][INFO] - training gear\n"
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
