"""Typed schema of ``configs/object/*.yaml`` (Hydra group ``object``).

Each yaml names one ROBI object; :func:`object_config` validates a composed node against
:class:`ObjectConfig` (unknown keys or wrong types fail, naming the field) and against the
catalogue (name, robi_name, obj_id, symmetric must agree), and
:meth:`ObjectConfig.load` returns the :class:`~dkpmv.objects.catalog.ObjectModel`.
:func:`register_object_schema` stores the schema as ``object/schema`` in Hydra's
ConfigStore for yamls that list ``schema`` in their defaults.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dkpmv.objects.catalog import OBJECT_NAMES, ObjectModel, get_object, resolve_name

__all__ = ["ObjectConfig", "object_config", "register_object_schema"]


@dataclass
class ObjectConfig:
    """One ROBI object as configured.

    Attributes:
        name: short name (``gear``, ``tube_fitting``, ...).
        robi_name: ROBI folder name (``Gear``, ``Tube_fitting``, ...).
        obj_id: BOP object id (1..7, in ``OBJECT_NAMES`` order).
        symmetric: the paper's symmetry flag (must match the catalogue).
        models_root: folder with the real ROBI meshes ``<robi_name>.stl`` (mm); None uses
            the procedural CAD model (as does a missing file).
    """

    name: str
    robi_name: str
    obj_id: int
    symmetric: bool
    models_root: str | None = None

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

    def load(self, models_root: str | Path | None = None) -> ObjectModel:
        """The object model; ``models_root`` (if given) overrides the configured one.
        Checks the configured ``symmetric`` flag against the model's symmetries."""
        root = models_root if models_root not in (None, "") else self.models_root
        obj = get_object(self.name, root)
        if obj.symmetric != bool(self.symmetric):
            raise ValueError(f"object.symmetric: configured {self.symmetric} for {self.name}, "
                             f"but the model ({obj.source}) has symmetric={obj.symmetric}")
        return obj


def object_config(node: Any) -> ObjectConfig:
    """Validate a composed ``object`` node (DictConfig or dict) into :class:`ObjectConfig`."""
    from omegaconf import OmegaConf

    if node is None:
        raise ValueError("object: expected an object config (e.g. object=gear)")
    try:
        merged = OmegaConf.merge(OmegaConf.structured(ObjectConfig), node)
    except Exception as err:  # omegaconf raises its own ValidationError / KeyError types
        raise ValueError(f"object: invalid object config ({err})") from err
    return OmegaConf.to_object(merged)


def register_object_schema() -> None:
    """Register :class:`ObjectConfig` as ``object/schema`` in Hydra's ConfigStore."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(group="object", name="schema", node=ObjectConfig)
