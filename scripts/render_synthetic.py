"""Render synthetic ROBI-layout data (`python scripts/render_synthetic.py object=gear split=train`).

Thin Hydra wrapper around :func:`dkpmv.data.synthetic.engine.render_dataset`;
configs/render_synthetic.yaml documents the overrides. Resumable (complete scenes are
skipped); each scene is reproducible from ``base_seed + index``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import hydra  # noqa: E402
from hydra.core.config_store import ConfigStore  # noqa: E402
from omegaconf import MISSING, DictConfig, OmegaConf  # noqa: E402

from dkpmv.data.sensors import register_configs as register_sensors  # noqa: E402
from dkpmv.data.synthetic.config import (  # noqa: E402
    CameraConfig,
    EngineConfig,
    RenderConfig,
    SceneConfig,
)
from dkpmv.data.synthetic.engine import DatasetConfig, render_dataset  # noqa: E402

DEFAULT_VIEWS = {"train": 4, "test": 8}
DEFAULT_SEED = {"train": 0, "test": 100000}


@dataclass
class RenderSyntheticConfig:
    """Schema of configs/render_synthetic.yaml (``object``/``sensor`` are their groups' nodes)."""

    object: Any = MISSING
    sensor: Any = MISSING
    split: str = "train"
    num_scenes: int = 200
    start_scene: int = 0
    base_seed: int | None = None
    views: int | None = None
    output_root: str = "data/synthetic"
    workers: int = 2
    cache_dir: str | None = None
    write_depth: bool = True
    write_mask: bool = True
    progress: bool = True
    scene: SceneConfig = field(default_factory=SceneConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    render: RenderConfig = field(default_factory=RenderConfig)


ConfigStore.instance().store(name="render_synthetic_schema", node=RenderSyntheticConfig)
register_sensors()


def dataset_config(cfg: DictConfig) -> DatasetConfig:
    """The typed :class:`DatasetConfig` for a composed render_synthetic cfg."""
    from dkpmv.objects.config import object_config

    obj = object_config(cfg.object)
    split = str(cfg.split)
    if split not in DEFAULT_VIEWS:
        raise ValueError(f"split: expected 'train' or 'test', got {split!r}")
    views = DEFAULT_VIEWS[split] if cfg.views is None else int(cfg.views)
    seed = DEFAULT_SEED[split] if cfg.base_seed is None else int(cfg.base_seed)
    engine = EngineConfig(
        sensor=str(cfg.sensor.name), views=views,
        scene=OmegaConf.to_object(cfg.scene), camera=OmegaConf.to_object(cfg.camera),
        render=OmegaConf.to_object(cfg.render))
    return DatasetConfig(
        object=obj.name, split=split, num_scenes=int(cfg.num_scenes),
        start_scene=int(cfg.start_scene), base_seed=seed, output_root=str(cfg.output_root),
        workers=int(cfg.workers), models_root=obj.models_root, cache_dir=cfg.cache_dir,
        write_depth=bool(cfg.write_depth), write_mask=bool(cfg.write_mask), engine=engine)


@hydra.main(version_base="1.3", config_path="../configs", config_name="render_synthetic")
def main(cfg: DictConfig) -> None:
    config = dataset_config(cfg)
    # Relative output roots are relative to where the user ran the command, not Hydra's
    # run directory.
    config.output_root = hydra.utils.to_absolute_path(config.output_root)
    summary = render_dataset(config, progress=bool(cfg.progress))
    print(f"{summary.output_dir}: rendered {len(summary.generated)} scenes "
          f"({summary.views} views) in {summary.seconds:.1f} s, "
          f"skipped {len(summary.skipped)} complete scenes")


if __name__ == "__main__":
    main()
