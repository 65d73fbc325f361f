"""The one Hydra compose helper of the tests: a project config composed from ``configs/``
outside any Hydra app (each test's schemas registered first)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra

#: the project's configs/ folder
CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def compose_config(name: str | None, overrides: Sequence[str] = (), *,
                   register: Callable[[], None] | None = None,
                   config_dir: str | Path = CONFIGS, return_hydra_config: bool = False):
    """``configs/<name>.yaml`` (None: no primary config, e.g. ``+solver=<name>``) composed
    with ``overrides``; ``register`` (an app's ``register_configs``) is called first. A
    Hydra left initialised by an earlier test is cleared."""
    if register is not None:
        register()
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
        return compose(name, overrides=list(overrides), return_hydra_config=return_hydra_config)
