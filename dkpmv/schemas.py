"""Hydra schemas of the ``detector`` and ``matching`` groups, generated from their config
dataclasses (as :mod:`dkpmv.pose.schemas` does for the solvers).

:func:`register_component_schemas` stores one node per entry of :data:`DETECTORS` as
``detector/<name>_schema`` and one per entry of :data:`MATCHERS` as
``matching/<name>_schema``::

    name: <name>                    # detectors only (tables and the pipeline read it)
    _target_: <component class>
    config:
      _target_: <config dataclass>  # hydra.utils.instantiate builds the dataclass
      <every field at its dataclass default, typed; ``required`` ones ??? (must be given)>

``configs/detector/<name>.yaml`` and ``configs/matching/default.yaml`` list their schema in
their defaults and set only what differs from the dataclass, so the composed node is the
one the YAMLs spelled out in full before, ``detector.config.score_threshold=0.5`` stays a
typed override, and a typo (``detector.config.scroe_threshold=1``) fails at composition
naming the key. Every app that composes these groups registers them (through
:func:`dkpmv.eval.config.register_configs` and :func:`dkpmv.infer.register_configs`).
Hydra and the component modules are imported inside the function only (the learned
detector's module imports torch).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field

__all__ = ["DETECTORS", "MATCHERS", "Component", "register_component_schemas"]


@dataclass(frozen=True)
class Component:
    """A configurable component: dotted paths of its class and of its config dataclass,
    and the config fields a user must give (``???`` in the schema: composing works, reading
    them unset fails naming the key)."""

    target: str
    config: str
    required: tuple[str, ...] = ()


#: detector name -> component; ``configs/detector/<name>.yaml`` selects ``<name>_schema``.
DETECTORS: dict[str, Component] = {
    "gt": Component("dkpmv.detection.gt.GtDetector", "dkpmv.detection.gt.GtDetectorConfig"),
    "learned": Component("dkpmv.detection.learned.LearnedDetector",
                         "dkpmv.detection.learned.LearnedDetectorConfig"),
    "yolo": Component("dkpmv.detection.yolo.YoloDetector",
                      "dkpmv.detection.yolo.YoloDetectorConfig", required=("weights",)),
}

#: matcher name -> component; ``configs/matching/default.yaml`` selects ``multiview_schema``.
MATCHERS: dict[str, Component] = {
    "multiview": Component("dkpmv.matching.multiview.MultiViewMatcher",
                           "dkpmv.matching.config.MatchingConfig"),
}


def _config_node(component: Component):
    """``{_target_: <config path>, <fields of that dataclass>}``, typed (unknown keys and
    wrong types fail naming the key), writable (the dataclasses are frozen), the required
    fields ``???``."""
    from omegaconf import MISSING, OmegaConf

    from dkpmv.configs import mutable_schema

    module, _, name = component.config.rpartition(".")
    cls = getattr(importlib.import_module(module), name)
    schema = mutable_schema(cls, f"{name}Schema", defaults=dict.fromkeys(component.required,
                                                                         MISSING),
                            extra=[("_target_", str, field(default=component.config))])
    return OmegaConf.structured(schema)


def register_component_schemas() -> None:
    """Register ``detector/<name>_schema`` and ``matching/<name>_schema`` (idempotent)."""
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    store = ConfigStore.instance()
    for name, c in DETECTORS.items():
        node = OmegaConf.create({"name": name, "_target_": c.target,
                                 "config": _config_node(c)})
        store.store(group="detector", name=f"{name}_schema", node=node)
    for name, c in MATCHERS.items():
        node = OmegaConf.create({"_target_": c.target, "config": _config_node(c)})
        store.store(group="matching", name=f"{name}_schema", node=node)
