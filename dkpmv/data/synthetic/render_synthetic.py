"""``scripts/render_synthetic.py``: its schema and the function it runs.

:class:`RenderSyntheticConfig` backs ``configs/render_synthetic.yaml`` (``object``/``sensor``/
``paths`` are their groups' nodes: the meshes are ``paths.models_root``, the output
``<paths.data_root>/synthetic``); :func:`dataset_config` turns a composed cfg into the typed
:class:`~dkpmv.data.synthetic.engine.DatasetConfig`, and :func:`main` renders it.
Resumable (complete scenes are skipped); scene i is reproducible from ``base_seed + i``
(default :data:`~dkpmv.data.synthetic.config.SPLIT_BASE_SEED` of the split).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from omegaconf import MISSING, OmegaConf

from dkpmv.data.sensors import sensor_spec
from dkpmv.data.synthetic.config import (
    SPLIT_BASE_SEED,
    SPLIT_VIEWS,
    CameraConfig,
    EngineConfig,
    RenderConfig,
    SceneConfig,
)
from dkpmv.data.synthetic.engine import DatasetConfig, DatasetSummary, render_dataset
from dkpmv.paths import PathsConfig

__all__ = ["RenderSyntheticConfig", "dataset_config", "main", "register_configs"]


@dataclass
class RenderSyntheticConfig:
    """Schema of configs/render_synthetic.yaml (the YAML sets only what differs).

    Attributes:
        object: the ``configs/object`` node; sensor: the ``configs/sensor`` node.
        split: ``train`` (``<Obj>_synthetic/`` frames) or ``test`` (``<Obj>/Scene_<k>/``).
        num_scenes: piles rendered; start_scene: index of the first.
        base_seed: scene i uses seed base_seed + i; None: ``SPLIT_BASE_SEED[split]``.
        views: views per pile; None: 4 for train (one frame each), 8 for test.
        output_root: where the split's layout is written.
        workers: worker processes, each with its own EGL renderer.
        cache_dir: collision meshes; None: ``<output_root>/.cache``.
        write_depth: test layout ``<Sensor>/Depth/DEPTH_<stem>.png``.
        write_mask: test layout ``<Sensor>/Mask/MASK_<stem>.png``.
        progress: a progress bar.
        scene, camera, render: :class:`SceneConfig`, :class:`CameraConfig`,
            :class:`RenderConfig` (dkpmv.data.synthetic.config).
        paths: the ``configs/paths`` node (meshes: ``paths.models_root``).
    """

    object: Any = MISSING
    sensor: Any = MISSING
    split: str = "train"
    num_scenes: int = 200
    start_scene: int = 0
    base_seed: int | None = None
    views: int | None = None
    output_root: str = "${paths.data_root}/synthetic"
    workers: int = 2
    cache_dir: str | None = None
    write_depth: bool = True
    write_mask: bool = True
    progress: bool = True
    scene: SceneConfig = field(default_factory=SceneConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    paths: PathsConfig = field(default_factory=PathsConfig)


def register_configs() -> None:
    """Register :class:`RenderSyntheticConfig` as ``render_synthetic_schema`` and the
    ``sensor`` and ``paths`` groups' schemas."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.data.sensors import register_configs as register_sensors
    from dkpmv.paths import register_configs as register_paths

    ConfigStore.instance().store(name="render_synthetic_schema", node=RenderSyntheticConfig)
    register_sensors()
    register_paths()


def dataset_config(cfg) -> DatasetConfig:
    """The typed :class:`DatasetConfig` for a composed render_synthetic cfg (the retired
    ``object.models_root`` raises naming ``paths.models_root``)."""
    from dkpmv.objects.config import object_config
    from dkpmv.paths import check_moved_keys

    check_moved_keys(cfg)
    obj = object_config(cfg.object)
    split = str(cfg.split)
    if split not in SPLIT_BASE_SEED:
        raise ValueError(f"split: expected one of {sorted(SPLIT_BASE_SEED)}, got {split!r}")
    views = SPLIT_VIEWS[split] if cfg.views is None else int(cfg.views)
    seed = SPLIT_BASE_SEED[split] if cfg.base_seed is None else int(cfg.base_seed)
    engine = EngineConfig(
        sensor=sensor_spec(cfg.sensor), views=views,
        scene=OmegaConf.to_object(cfg.scene), camera=OmegaConf.to_object(cfg.camera),
        render=OmegaConf.to_object(cfg.render))
    return DatasetConfig(
        object=obj.name, split=split, num_scenes=int(cfg.num_scenes),
        start_scene=int(cfg.start_scene), base_seed=seed, output_root=str(cfg.output_root),
        workers=int(cfg.workers), models_root=cfg.paths.models_root, cache_dir=cfg.cache_dir,
        write_depth=bool(cfg.write_depth), write_mask=bool(cfg.write_mask), engine=engine)


def main(cfg) -> DatasetSummary:
    """Render the dataset of a composed cfg and print a one-line summary. A relative
    ``output_root`` is relative to where the user ran the command (not Hydra's run dir)."""
    import hydra

    config = dataset_config(cfg)
    config.output_root = hydra.utils.to_absolute_path(config.output_root)
    summary = render_dataset(config, progress=bool(cfg.progress))
    print(f"{summary.output_dir}: rendered {len(summary.generated)} scenes "
          f"({summary.views} views) in {summary.seconds:.1f} s, "
          f"skipped {len(summary.skipped)} complete scenes")
    return summary
