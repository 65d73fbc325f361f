"""Typed schema of ``configs/object/*.yaml`` (Hydra group ``object``).

Each yaml names one ROBI object, identity only; :func:`object_config` validates a composed
node against :class:`ObjectConfig` (unknown keys or wrong types fail, naming the field) and
against the catalogue (name, robi_name, obj_id, symmetric must agree). Where the meshes are
is not the object's business: ``get_object(cfg.name, paths.models_root)`` (the ``paths``
group, :mod:`dkpmv.paths`) gives the :class:`~dkpmv.objects.catalog.ObjectModel`.
:func:`write_models_info_main` is ``scripts/write_models_info.py``
(configs/write_models_info.yaml).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dkpmv.objects.catalog import OBJECT_NAMES, get_object, resolve_name
from dkpmv.paths import PathsConfig

__all__ = ["ObjectConfig", "WriteModelsInfoConfig", "object_config", "register_configs",
           "write_models_info_main"]

log = logging.getLogger("write_models_info")


@dataclass
class ObjectConfig:
    """One ROBI object as configured.

    Attributes:
        name: short name (``gear``, ``tube_fitting``, ...).
        robi_name: ROBI folder name (``Gear``, ``Tube_fitting``, ...).
        obj_id: BOP object id (1..7, in ``OBJECT_NAMES`` order).
        symmetric: the paper's symmetry flag (must match the catalogue).
    """

    name: str
    robi_name: str
    obj_id: int
    symmetric: bool

    def __post_init__(self) -> None:
        short = resolve_name(self.name)
        if short != self.name:
            raise ValueError(f"object.name: expected the short name {short!r}, got {self.name!r}")
        robi = OBJECT_NAMES[short]
        obj_id = list(OBJECT_NAMES).index(short) + 1
        if self.robi_name != robi:
            raise ValueError(f"object.robi_name: expected {robi!r} for {short}, "
                             f"got {self.robi_name!r}")
        if int(self.obj_id) != obj_id:
            raise ValueError(f"object.obj_id: expected {obj_id} for {short}, got {self.obj_id}")
        if bool(self.symmetric) != get_object(short).symmetric:
            raise ValueError(f"object.symmetric: configured {self.symmetric} for {short}, "
                             f"but the catalogue has symmetric={get_object(short).symmetric}")


def object_config(node: Any) -> ObjectConfig:
    """Validate a composed ``object`` node (DictConfig or dict) into :class:`ObjectConfig`;
    the retired ``models_root`` key names ``paths.models_root`` (a null one is dropped)."""
    from omegaconf import OmegaConf

    from dkpmv.paths import moved_key_error

    if node is None:
        raise ValueError("object: expected an object config (e.g. object=gear)")
    if hasattr(node, "get") and "models_root" in node:
        moved_key_error("object.models_root", node.get("models_root"), "paths.models_root")
        node = {k: v for k, v in node.items() if k != "models_root"}
    try:
        merged = OmegaConf.merge(OmegaConf.structured(ObjectConfig), node)
    except Exception as err:  # omegaconf raises its own ValidationError / KeyError types
        raise ValueError(f"object: invalid object config ({err})") from err
    return OmegaConf.to_object(merged)


@dataclass
class WriteModelsInfoConfig:
    """Schema of configs/write_models_info.yaml (``out_dir=... objects=[...]``).

    Attributes:
        out_dir: folder receiving ``<Obj>.stl`` (mm, object frame) and ``models_info.json``.
        objects: short or ROBI names; default every catalogue object.
        models_root: retired, an error when set: the real ROBI meshes to export instead of
            the procedural ones are ``paths.models_root``.
        paths: the ``configs/paths`` node (:class:`dkpmv.paths.PathsConfig`).
    """

    out_dir: str = "${paths.data_root}/models"
    objects: list[str] = field(default_factory=lambda: list(OBJECT_NAMES))
    models_root: str | None = None
    paths: PathsConfig = field(default_factory=PathsConfig)


def register_configs() -> None:
    """Register :class:`WriteModelsInfoConfig` as ``write_models_info_schema`` (what
    configs/write_models_info.yaml extends) and the ``paths`` group's schema."""
    from hydra.core.config_store import ConfigStore

    from dkpmv.paths import register_configs as register_paths

    ConfigStore.instance().store(name="write_models_info_schema", node=WriteModelsInfoConfig)
    register_paths()


def write_models_info_main(cfg: WriteModelsInfoConfig) -> Path:
    """Export the meshes (``paths.models_root``'s real ones, else the procedural ones) and
    ``models_info.json`` (atomically, via :func:`dkpmv.objects.models_info.export_models`)
    and log one line per object."""
    from dkpmv.objects.models_info import export_models
    from dkpmv.paths import check_moved_keys

    check_moved_keys(cfg)
    models_root = cfg.paths.models_root
    path = export_models(cfg.out_dir, list(cfg.objects), models_root)
    for name in cfg.objects:
        obj = get_object(name, models_root)
        log.info("%-15s obj_id %d  %s  diameter %.1f mm  |G| = %d", obj.robi_name, obj.obj_id,
                 obj.source, obj.diameter, len(obj.symmetry_transforms()))
    log.info("wrote %s", path)
    return path
