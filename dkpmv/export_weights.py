"""Turn a training run into shipped weights: ``weights/<object>.pt`` + a manifest entry.

What ``scripts/export_weights.py object=gear run=outputs/train/gear/<run>`` calls. The
run's ``best.pt`` is slimmed (:func:`dkpmv.models.zoo.slim_checkpoint`); half precision
is checked on the run's own validation crops (kept only when it raises the mean
symmetry-aware error by at most ``max_half_error_increase_px``, else float32 is
shipped); the manifest records how the run was made: the training command and its time
are read from the Hydra folders of the run (``<run>/../*/.hydra/overrides.yaml`` naming
``run_dir=<run>`` and their ``train.log``). End-to-end recalls come from ``eval_robi``
output folders.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import re
import subprocess
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dkpmv.eval.ladder import model_config_kind
from dkpmv.io import atomic_torch_save, to_container
from dkpmv.models.checkpoint import build_model_from_checkpoint, load_checkpoint
from dkpmv.models.zoo import (
    PretrainedEntry,
    sha256_of,
    slim_checkpoint,
    update_manifest,
    weights_dir,
)
from dkpmv.paths import PathsConfig, app_config

__all__ = ["ExportConfig", "export_config", "export_run", "end_to_end_from_eval",
           "register_configs", "training_provenance"]

log = logging.getLogger(__name__)
_LOG_TIME = re.compile(r"^\[(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d),\d+\]")


@dataclass
class ExportConfig:
    """Schema of configs/export_weights.yaml.

    Attributes:
        object: the object's short name (must match the checkpoint's), or its
            ``configs/object`` node.
        run: the training run folder (holding ``best.pt``).
        half: ship float16 weights when the check passes.
        max_half_error_increase_px: how much float16 may raise the mean validation error
            (crop px; symmetry-aware for a symmetric part) and still be shipped.
        val_crops: validation crops used for the metrics and the half check (None: all).
        render_command: the command that rendered the training set (recorded verbatim).
        machine: where it trained, for the manifest (None: this machine's core count).
        commit: the code commit of the training (None: ``git rev-parse HEAD`` now).
        eval_dirs: ``eval_robi`` output folders whose tables fill ``end_to_end``.
        weights_dir: where to write (None: :func:`dkpmv.models.zoo.weights_dir`; the yaml
            sets ``${paths.weights}``).
        paths: the ``configs/paths`` node (the yaml's defaults of ``run`` and
            ``weights_dir``; the meshes are the ones the run recorded).
    """

    object: Any = "gear"
    run: str = ""
    half: bool = True
    max_half_error_increase_px: float = 0.02
    val_crops: int | None = None
    render_command: str = ""
    machine: str | None = None
    commit: str | None = None
    eval_dirs: list[str] = field(default_factory=list)
    weights_dir: str | None = None
    paths: PathsConfig | None = None


def register_configs() -> None:
    """Register :class:`ExportConfig` as ``export_weights_schema`` and the ``paths`` group's
    schema."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.paths import register_configs as register_paths

    ConfigStore.instance().store(name="export_weights_schema", node=ExportConfig)
    register_paths()


def export_config(node: Any) -> ExportConfig:
    """The typed :class:`ExportConfig` of a composed configs/export_weights.yaml node
    (interpolations resolved)."""
    return app_config(ExportConfig, to_container(node))


def training_provenance(run_dir: str | Path) -> dict[str, Any]:
    """The command and wall-clock minutes of a run, from its Hydra folders.

    Every sibling ``*/.hydra/overrides.yaml`` whose overrides set ``run_dir=<run_dir>``
    is one invocation (a resumed run has several); minutes are summed over their
    ``train.log`` first-to-last timestamps. Returns {"command", "invocations", "minutes"}.
    """
    import yaml

    run_dir = Path(run_dir)
    wanted = {str(run_dir), str(run_dir.resolve())}
    invocations = []
    for over in sorted(run_dir.parent.glob("*/.hydra/overrides.yaml")):
        items = yaml.safe_load(over.read_text()) or []
        rd = next((o.split("=", 1)[1] for o in items if o.startswith("run_dir=")), None)
        if rd is None or (rd not in wanted and str(Path(rd).resolve()) not in wanted):
            continue
        log_file = over.parent.parent / "train.log"
        stamps = []
        if log_file.is_file():
            for line in log_file.read_text().splitlines():
                m = _LOG_TIME.match(line)
                if m:
                    stamps.append(datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S"))
        minutes = (stamps[-1] - stamps[0]).total_seconds() / 60 if len(stamps) > 1 else 0.0
        invocations.append({"command": "python scripts/train.py " + " ".join(items),
                            "minutes": minutes})
    if not invocations:
        raise FileNotFoundError(
            f"run {run_dir}: no Hydra folder under {run_dir.parent} whose "
            f".hydra/overrides.yaml sets run_dir={run_dir} (the training command is "
            "read from there)")
    return {"command": invocations[0]["command"], "invocations": len(invocations),
            "minutes": float(sum(i["minutes"] for i in invocations))}


def end_to_end_from_eval(eval_dirs: list[str], object_name: str) -> dict[str, Any]:
    """``{"<sensor>_<views>views": {label: value, ..., "command": ...}}`` from eval folders."""
    out: dict[str, Any] = {}
    for d in eval_dirs:
        path = Path(d) / "results_dkpmv.json"
        if not path.is_file():
            raise FileNotFoundError(f"eval_dirs: no results_dkpmv.json in {d}")
        table = json.loads(path.read_text())
        row = table["rows"].get(object_name)
        if row is None:
            raise ValueError(f"{path}: no row for object {object_name!r} "
                             f"(rows: {sorted(table['rows'])})")
        meta = table.get("meta", {})
        key = f"{meta.get('sensor', '?')}_{meta.get('views', '?')}views"
        cells = {table["labels"].get(k, k): round(float(v), 2) for k, v in row.items()
                 if np.isfinite(v)}
        out[key] = {**cells, "scenes_dir": meta.get("root"), "eval_dir": str(d),
                    "detector": meta.get("detector")}
    return out


def _git_head() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True,
                              cwd=Path(__file__).resolve().parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _validation_loader(ckpt: dict[str, Any], run_cfg: dict[str, Any], max_crops: int | None):
    """The run's own validation crops (its recorded split), unaugmented."""
    from dkpmv.data.crops import CropConfig, KeypointCropDataset, load_frames
    from dkpmv.objects import get_object
    from dkpmv.training.config import DataConfig
    from dkpmv.training.data import training_set_dir

    data = DataConfig(**{k: v for k, v in run_cfg.get("data", {}).items()
                         if k in {f.name for f in dataclasses.fields(DataConfig)}})
    # the meshes the run trained with: paths.models_root (data.models_root in older runs)
    models_root = (run_cfg.get("paths") or {}).get("models_root") or data.models_root
    obj = get_object(ckpt["object"], models_root)
    sensor = str(run_cfg.get("sensor", {}).get("name", "ensenso"))
    frames = load_frames(training_set_dir(data, obj, sensor), sensor)
    val = set(ckpt["data_split"]["val"])
    val_frames = [(o, f) for o, f in frames if f.stem in val]
    config = dataclasses.replace(CropConfig(**ckpt["crop_config"]), augment=False, jitter=0.0)
    # label with the network's own keypoints, not a fresh FPS of the running code
    dataset = KeypointCropDataset(val_frames, obj, config,
                                  keypoints_3d=np.asarray(ckpt["keypoints_3d"], np.float64))
    if max_crops is not None and max_crops < len(dataset):
        dataset = torch.utils.data.Subset(dataset, range(int(max_crops)))
    return obj, torch.utils.data.DataLoader(dataset, batch_size=32, shuffle=False)


def export_run(cfg: ExportConfig) -> PretrainedEntry:
    """Write ``<weights>/<object>.pt`` from ``cfg.run`` and its manifest entry."""
    from dkpmv.training.metrics import evaluate_keypoints

    name = cfg.object if isinstance(cfg.object, str) else str(cfg.object["name"])
    cfg = dataclasses.replace(cfg, object=name)
    run = Path(cfg.run)
    best = run / "best.pt"
    if not best.is_file():
        raise FileNotFoundError(f"run: no best.pt in {run}")
    ckpt = load_checkpoint(best)
    if ckpt["object"] != cfg.object:
        raise ValueError(f"object: {best} was trained for {ckpt['object']!r}, "
                         f"not {cfg.object!r}")
    run_cfg = dict(ckpt.get("config") or {})
    provenance = training_provenance(run)
    obj, loader = _validation_loader(ckpt, run_cfg, cfg.val_crops)
    sym = obj.symmetry_transforms() if obj.symmetric else None

    def validate(slim: dict[str, Any]) -> tuple[dict[str, float], Any]:
        """(validation scalars, confidence calibration) of a slim checkpoint."""
        model = build_model_from_checkpoint(slim)
        m = evaluate_keypoints(model, loader, keypoints_3d=model.keypoints_3d.numpy(),
                               symmetries=sym)
        scalars = {k: round(float(v), 4) for k, v in m.scalars().items() if np.isfinite(v)}
        return scalars, m.calibration

    # the symmetry-aware error where the object has symmetries (else the plain one)
    key = "sym_err_px_mean" if sym is not None else "err_px_mean"
    val, calibration = validate(slim_checkpoint(ckpt, half=False))
    half_check = {f"float32_{key}": val[key]}
    half = bool(cfg.half)
    if half:
        val16, calibration16 = validate(slim_checkpoint(ckpt, half=True))
        half_check[f"float16_{key}"] = val16[key]
        if val16[key] - val[key] > cfg.max_half_error_increase_px:
            log.warning("float16 raises the validation error %.3f -> %.3f px: shipping float32",
                        val[key], val16[key])
            half = False
        else:
            val, calibration = val16, calibration16
    slim = slim_checkpoint(ckpt, half=half)
    # the solver weights of the shipped network, fitted on the run's validation crops
    if calibration is not None:
        slim["confidence_calibration"] = calibration.to_dict()

    root = Path(cfg.weights_dir) if cfg.weights_dir else weights_dir()
    root.mkdir(parents=True, exist_ok=True)
    target = root / f"{cfg.object}.pt"
    slim["zoo"] = {"run": str(run), "command": provenance["command"]}
    atomic_torch_save(slim, target)
    trainer = run_cfg.get("trainer", {})
    model_cfg = ckpt["model_config"]
    machine = cfg.machine or (f"{os.cpu_count()} CPU cores, no GPU, "
                              f"{trainer.get('num_threads') or 'default'} torch thread(s)")
    entry = PretrainedEntry(
        object=cfg.object, file=target.name, sha256=sha256_of(target),
        size_bytes=target.stat().st_size, dtype="float16" if half else "float32",
        model=model_config_kind(model_cfg) or "custom",
        sat=bool(dict(ckpt["crop_config"]).get("sat", False)),
        gnn=str(model_cfg.get("gnn")), num_keypoints=int(model_cfg["num_keypoints"]),
        crop_size=int(model_cfg["crop_size"]), command=provenance["command"],
        render_command=cfg.render_command, commit=cfg.commit or _git_head(), machine=machine,
        train_minutes=round(provenance["minutes"], 1), steps=int(ckpt.get("step", 0)),
        val=val, half_check=half_check,
        end_to_end=end_to_end_from_eval(list(cfg.eval_dirs), cfg.object),
    )
    update_manifest(entry, root)
    return entry
