"""The ``paths`` config group (configs/paths/default.yaml): where data, outputs, weights
and meshes are, written once and interpolated by the configs that use them
(``${paths.outputs_root}/train``, ...)."""

from __future__ import annotations

from dataclasses import dataclass

from omegaconf import MISSING

__all__ = ["PathsConfig", "register_configs", "moved_key_error"]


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
