"""The project's Hydra configs outside a running app, and typed configs from config nodes.

A leaf like :mod:`dkpmv.io` and :mod:`dkpmv.paths` (it imports no other dkpmv module but
:mod:`dkpmv.io`), so every layer may use it without an import cycle:

- :data:`CONFIG_DIR`: the repository's ``configs/`` folder;
- :func:`compose_config`: ``hydra.compose`` of one of its configs, inside a running Hydra
  app or not (the caller registers the schemas the config names first);
- :func:`plain_container`: a composed node, a dataclass or a plain value as plain
  dicts/lists;
- :func:`mutable_schema`: the mutable Hydra schema of a frozen config dataclass;
- :func:`typed_config`: the one unknown-key check: ``cls(**values)`` from a node, nested
  dataclass fields built from mappings too, an unknown key raising ``ValueError`` with
  its config path.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping, Sequence
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

from dkpmv.io import to_container

__all__ = ["CONFIG_DIR", "compose_config", "mutable_schema", "plain_container", "typed_config"]

#: The project's Hydra configs (used when no Hydra app is running).
CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"


def compose_config(config_name: str | None, overrides: Sequence[str]):
    """``hydra.compose(config_name, overrides)`` of a project config (None: only the
    overrides, e.g. ``+model=tiny``): in the running Hydra
    app's search path when one is initialised, else from :data:`CONFIG_DIR`. The schemas
    the config's defaults name must be registered first (the caller's
    ``register_configs()``)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        return compose(config_name, overrides=list(overrides))
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose(config_name, overrides=list(overrides))


def plain_container(node: Any) -> Any:
    """A composed config node, a dataclass or a plain value as plain dicts/lists."""
    return asdict(node) if hasattr(node, "__dataclass_fields__") else to_container(node)


def typed_config(cls: type, values: Mapping[str, Any] | None, where: str,
                 ignore: Sequence[str] = ()) -> Any:
    """``cls(**values)`` from a config node or mapping (None = all defaults).

    A field whose default is a dataclass is built from a mapping value recursively
    (``where.<field>`` in its errors); a list becomes a tuple for a tuple-typed field;
    keys in ``ignore`` (e.g. Hydra's ``_target_``) are dropped.

    Raises:
        ValueError: unknown key(s), named with ``where`` and the valid keys.
    """
    if isinstance(values, cls):
        return values
    values = dict(to_container(values) or {})
    by_name = {f.name: f for f in fields(cls)}
    unknown = sorted(str(k) for k in values if k not in by_name and k not in ignore)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; valid keys: {sorted(by_name)}")
    kwargs = {}
    for key, value in values.items():
        if key in ignore:
            continue
        f = by_name[key]
        if f.default_factory is not dataclasses.MISSING and isinstance(value, Mapping):
            nested = f.default_factory()
            if dataclasses.is_dataclass(nested):
                value = typed_config(type(nested), value, f"{where}.{key}", ignore)
        elif isinstance(value, list) and "tuple" in str(f.type):
            value = tuple(value)
        kwargs[key] = value
    return cls(**kwargs)


def mutable_schema(cls: type, name: str, *, defaults: Mapping[str, Any] | None = None,
                   extra: Sequence[tuple] = (), module: str | None = None,
                   doc: str | None = None) -> type:
    """A plain (mutable, unvalidated) dataclass with ``cls``'s fields, types and defaults:
    the Hydra schema of a frozen config dataclass, generated so that the YAML files and the
    config they build cannot drift apart.

    Args:
        cls: the config dataclass whose fields are copied (in order).
        name: the generated class's name.
        defaults: field name -> default replacing ``cls``'s (e.g. one sensor's values).
        extra: ``make_dataclass`` field specs ``(name, type, dataclasses.field(...))`` put
            before ``cls``'s fields (e.g. a group's ``name`` key).
        module: the generated class's ``__module__`` (default: ``cls``'s).
        doc: its docstring (default: "Hydra schema of <cls>").
    """
    defaults = dict(defaults or {})
    hints = typing.get_type_hints(cls)
    specs = list(extra)
    for f in dataclasses.fields(cls):
        if f.name in defaults:
            spec = dataclasses.field(default=defaults[f.name])
        elif f.default_factory is not dataclasses.MISSING:
            spec = dataclasses.field(default_factory=f.default_factory)
        else:
            spec = dataclasses.field(default=f.default)
        specs.append((f.name, hints[f.name], spec))
    doc = doc or (f"Hydra schema of :class:`{cls.__module__}.{cls.__name__}` "
                  "(its fields and defaults, generated).")
    return dataclasses.make_dataclass(
        name, specs, namespace={"__module__": module or cls.__module__, "__doc__": doc})
