"""The synthetic training set of a run: which object and sensor, where its frames are,
rendering a small set when there is none, and the scene split (pinned on resume)."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from dkpmv.data.sensors import SensorSpec, get_sensor, sensor_spec
from dkpmv.io import to_container
from dkpmv.training.config import TrainingSetConfig

__all__ = ["ensure_training_set", "run_object", "run_sensor", "split_training_frames",
           "training_set_dir"]

log = logging.getLogger(__name__)


def run_object(cfg: Any) -> tuple[Any, str | None]:
    """``(object, models_root)`` of a run: the catalogue object of ``cfg.object`` and
    ``paths.models_root`` (None = procedural CAD), the meshes that the object and a
    rendered training set both use. The retired ``data.models_root`` /
    ``object.models_root`` raise naming ``paths.models_root``."""
    from dkpmv.objects import get_object
    from dkpmv.paths import check_moved_keys

    check_moved_keys(cfg)
    obj_node = cfg.get("object")
    obj_name = obj_node.get("name") if hasattr(obj_node, "get") else obj_node
    if not obj_name:
        raise ValueError("object: expected an object config with a 'name' (e.g. object=gear)")
    paths = cfg.get("paths")
    models_root = paths.get("models_root") if hasattr(paths, "get") else None
    return get_object(str(obj_name), models_root), models_root


def run_sensor(cfg: Any) -> SensorSpec:
    """The :class:`SensorSpec` of ``cfg.sensor`` with its overrides (``sensor.cx=...``);
    the Ensenso when the cfg has no sensor node."""
    node = cfg.get("sensor")
    return get_sensor("ensenso") if node is None else sensor_spec(node)


def training_set_dir(data: TrainingSetConfig, obj: Any, sensor: SensorSpec | str) -> Path:
    """``<data.root>/<Obj>_synthetic`` (``<Obj>_synthetic_<sensor>`` for a non-default sensor)."""
    from dkpmv.data.synthetic.writers import synthetic_dir_name

    return Path(data.root) / synthetic_dir_name(obj.robi_name, get_sensor(sensor))


def ensure_training_set(data: TrainingSetConfig, obj: Any, sensor: SensorSpec | str,
                        data_seed: int = 0, models_root: str | None = None) -> Path:
    """The object's synthetic training folder, rendering a small set first when it has no
    complete frame (``data.render_if_missing``) -- with a message saying so; the rendered
    set uses the meshes of ``models_root`` (None = procedural)."""
    from dkpmv.data.robi import list_synthetic_frames

    obj_dir = training_set_dir(data, obj, sensor)
    if obj_dir.is_dir() and list_synthetic_frames(obj_dir):
        return obj_dir
    command = (f"python scripts/render_synthetic.py object={obj.name} split=train "
               f"num_scenes=200 output_root={data.root}")
    if not data.render_if_missing:
        raise FileNotFoundError(
            f"{obj_dir}: no synthetic training frames; render them with `{command}` "
            "or set data.render_if_missing=true")
    msg = (f"{obj_dir} has no synthetic training frames: rendering a small set first "
           f"({data.render_scenes} scenes x {data.render_views} views, resolution scale "
           f"{data.render_scale}). For a full training set run `{command}`.")
    log.warning(msg)
    print(f"[dkpmv.training] {msg}", flush=True)
    from dkpmv.data.synthetic.config import EngineConfig, RenderConfig, merge_engine_overrides
    from dkpmv.data.synthetic.engine import DatasetConfig, render_dataset

    engine = merge_engine_overrides(
        EngineConfig(sensor=get_sensor(sensor), views=int(data.render_views),
                     render=RenderConfig(scale=float(data.render_scale))),
        to_container(data.render_engine), "data.render_engine")
    render_dataset(DatasetConfig(
        object=obj.name, split="train", num_scenes=data.render_scenes, base_seed=data_seed,
        output_root=str(data.root), workers=data.render_workers, models_root=models_root,
        engine=engine))
    if not (obj_dir.is_dir() and list_synthetic_frames(obj_dir)):
        raise RuntimeError(f"{obj_dir}: rendering finished but wrote no complete frame")
    return obj_dir


def split_training_frames(obj_dir: Path, sensor: SensorSpec | str, val_fraction: float, seed: int,
                          split: Mapping[str, list[str]] | None = None
                          ) -> tuple[list, list, dict[str, list[str]]]:
    """``(train_frames, val_frames, split)`` of a training folder, whole scenes held out.

    ``split`` (a resumed checkpoint's ``data_split``: frame stems) pins the split, so
    frames rendered after the run began do not move scenes between train and val; the
    returned ``split`` is the stems of the two lists (stored in every checkpoint).
    """
    from dkpmv.data.crops import load_frames, split_frames

    frames = load_frames(obj_dir, sensor)
    if split is None:
        train_frames, val_frames = split_frames(frames, val_fraction, seed=seed)
    else:
        by_stem = {f.stem: (o, f) for o, f in frames}
        missing = sorted((set(split["train"]) | set(split["val"])) - set(by_stem))
        if missing:
            raise FileNotFoundError(
                f"{obj_dir}: frames of the resumed run's data split are missing: "
                f"{missing[:5]}{' ...' if len(missing) > 5 else ''}")
        train_frames = [by_stem[s] for s in split["train"]]
        val_frames = [by_stem[s] for s in split["val"]]
    stems = {"train": [f.stem for _, f in train_frames], "val": [f.stem for _, f in val_frames]}
    return train_frames, val_frames, stems
