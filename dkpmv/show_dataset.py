"""Look at KeypointNet training labels: a PNG grid of crops with their keypoints drawn
(``scripts/show_dataset.py``, configs/show_dataset.yaml).

Green dots: keypoints whose ROI bit is 1 (projection inside the crop); red: ROI bit 0
(drawn clipped to the border). Blue outline: visible mask; yellow: full silhouette.
Uses :class:`dkpmv.data.crops.KeypointCropDataset` exactly as training does: crop size,
keypoints and grid levels of the ``model`` config (``model=tiny`` by default, as
``scripts/train.py``), augmentation and jitter on unless ``clean=true``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from omegaconf import MISSING

from dkpmv.data.crops import CropConfig, KeypointCropDataset, label_grid
from dkpmv.io import atomic_write_bytes
from dkpmv.objects import get_object
from dkpmv.paths import PathsConfig

__all__ = ["ShowDatasetConfig", "crop_config", "register_configs", "run", "show_dataset"]


@dataclass
class ShowDatasetConfig:
    """Schema of configs/show_dataset.yaml (a typo fails at composition).

    Attributes:
        object: the ``configs/object`` node (``name``: the short object name).
        model: the ``configs/model`` node; its ``crop_size``, ``num_keypoints`` and
            ``levels`` make the crops and labels.
        paths: the ``configs/paths`` node (meshes: ``paths.models_root``).
        root: folder holding ``<Obj>_synthetic/`` (default ``<paths.data_root>/synthetic``).
        obj_dir: the synthetic folder itself (overrides ``root``); None: from ``root``.
        out: the PNG written (default ``<paths.outputs_root>/show_dataset/<object>.png``).
        num: crops drawn (randomly chosen); cols: grid columns.
        min_visibility: instances less visible are skipped (``CropConfig``'s default).
        sat: label with the SAT-canonical pose (False: the raw pose).
        clean: no jitter and no augmentation.
        seed: the crop choice and the dataset's item seed.
        gnn: what the model yamls' ``gnn: ${gnn}`` resolves to (as in configs/train.yaml;
            the labels do not depend on it).
    """

    object: Any = MISSING
    model: Any = MISSING
    paths: PathsConfig = field(default_factory=PathsConfig)
    root: str = "${paths.data_root}/synthetic"
    obj_dir: str | None = None
    out: str = "${paths.outputs_root}/show_dataset/${object.name}.png"
    num: int = 16
    cols: int = 4
    min_visibility: float = CropConfig.min_visibility
    sat: bool = True
    clean: bool = False
    seed: int = 0
    gnn: str = "attention"


def register_configs() -> None:
    """Store ``show_dataset_schema`` and the ``model`` and ``paths`` groups' schemas."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.models.config import register_model_schema
    from dkpmv.paths import register_configs as register_paths

    ConfigStore.instance().store(name="show_dataset_schema", node=ShowDatasetConfig)
    register_model_schema()
    register_paths()


def show_dataset(obj_dir: Path, object_name: str, out: Path, num: int = 16, cols: int = 4,
                 config: CropConfig | None = None, models_root: str | None = None,
                 seed: int = 0) -> Path:
    """Write a grid of ``num`` randomly chosen items of ``obj_dir`` to ``out`` (atomic)."""
    obj = get_object(object_name, models_root)
    dataset = KeypointCropDataset(obj_dir, obj, config or CropConfig())
    if len(dataset) == 0:
        raise ValueError(f"{obj_dir}: no instance passes the visibility threshold")
    rng = np.random.default_rng(seed)
    indices = np.sort(rng.choice(len(dataset), size=min(num, len(dataset)), replace=False))
    grid = label_grid(dataset, indices, cols=cols)
    ok, buf = cv2.imencode(".png", grid[..., ::-1])
    if not ok:
        raise RuntimeError(f"{out}: PNG encoding failed")
    return atomic_write_bytes(out, buf.tobytes())


def crop_config(cfg) -> CropConfig:
    """The :class:`CropConfig` of a composed show_dataset node (only the model's crop
    fields are read, so the model node's own interpolations, e.g. ``${gnn}``, stay
    unresolved)."""
    return CropConfig(crop_size=int(cfg.model.crop_size),
                      num_keypoints=int(cfg.model.num_keypoints), levels=int(cfg.model.levels),
                      min_visibility=float(cfg.min_visibility), sat=bool(cfg.sat),
                      jitter=0.0 if cfg.clean else CropConfig.jitter,
                      augment=not cfg.clean, seed=int(cfg.seed))


def run(cfg) -> Path:
    """:func:`show_dataset` for a composed configs/show_dataset.yaml node; returns the PNG.
    The retired ``object.models_root`` raises naming ``paths.models_root``."""
    from dkpmv.paths import check_moved_keys

    check_moved_keys(cfg)
    models_root = cfg.paths.models_root
    obj = get_object(str(cfg.object.name), models_root)
    obj_dir = (Path(cfg.obj_dir) if cfg.obj_dir is not None
               else Path(cfg.root) / f"{obj.robi_name}_synthetic")
    return show_dataset(obj_dir, obj.name, Path(cfg.out), int(cfg.num), int(cfg.cols),
                        crop_config(cfg), models_root, int(cfg.seed))
