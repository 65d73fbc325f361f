"""The ``paths`` config group (configs/paths/default.yaml): where data, outputs, weights
and meshes are, written once and interpolated by the configs that use them
(``${paths.outputs_root}/train``, ...)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

from omegaconf import MISSING

T = TypeVar("T")

__all__ = ["MOVED_KEYS", "PathsConfig", "app_config", "check_moved_keys", "moved_key_error",
           "register_configs"]

#: retired spellings -> the ``paths`` key that replaced them (every app checks them through
#: :func:`check_moved_keys`, so an old command fails naming the new key instead of being
#: ignored).
MOVED_KEYS = {
    "models_root": "paths.models_root",         # infer.yaml, write_models_info
    "data.models_root": "paths.models_root",    # eval_robi.yaml, train.yaml, train_detector.yaml
    "object.models_root": "paths.models_root",  # configs/object/*.yaml
}


@dataclass
class PathsConfig:
    """Schema of ``configs/paths/<name>.yaml`` (the YAML holds the values).

    Attributes:
        data_root: ROBI-layout data (``<data_root>/synthetic``: the synthetic sets).
        outputs_root: runs (``<outputs_root>/train``, ``/eval``, ``/infer``, ...).
        weights: the shipped weights folder (None: ``$DKPMV_WEIGHTS``, else ``weights/``).
        models_root: real ROBI ``<Obj>.stl`` meshes (None: procedural CAD models).
    """

    data_root: str = MISSING
    outputs_root: str = MISSING
    weights: str | None = MISSING
    models_root: str | None = MISSING


def register_configs() -> None:
    """Store ``paths/paths_schema`` (what configs/paths/default.yaml extends)."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(group="paths", name="paths_schema", node=PathsConfig)


def moved_key_error(old: str, value, new: str) -> None:
    """Raise a ValueError naming ``new`` when the retired key ``old`` was set."""
    if value is not None:
        raise ValueError(f"{old}={value}: this key moved to {new} (configs/paths/default.yaml); "
                         f"pass {new}={value}")


def check_moved_keys(cfg) -> None:
    """:func:`moved_key_error` for every :data:`MOVED_KEYS` entry set in ``cfg`` (a composed
    DictConfig or a mapping; absent keys and nodes that are not mappings are skipped)."""
    for old, new in MOVED_KEYS.items():
        value = cfg
        for part in old.split("."):
            value = value.get(part) if hasattr(value, "get") else None
        moved_key_error(old, value, new)


def app_config(cls: type[T], values: Mapping[str, Any]) -> T:
    """The typed config ``cls(**values)`` of an app whose schema has a ``paths`` field.

    ``values`` is the app's composed node as plain containers (``dkpmv.io.to_container``);
    its ``hydra`` node is dropped and a ``paths`` mapping becomes a :class:`PathsConfig`.
    """
    values = {k: v for k, v in dict(values).items() if k != "hydra"}
    if isinstance(values.get("paths"), Mapping):
        values["paths"] = PathsConfig(**values["paths"])
    return cls(**values)
