"""The shipped solver variants (``configs/solver/*.yaml``) for tests that run every one."""

from __future__ import annotations

from pathlib import Path

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
#: every configs/solver/<name>.yaml, sorted
SHIPPED_SOLVERS = tuple(sorted(p.stem for p in (CONFIGS / "solver").glob("*.yaml")))


def compose_solver(name: str, overrides=()):
    """The composed ``solver`` node of ``configs/solver/<name>.yaml`` (schemas registered)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from dkpmv.pose.schemas import register_solver_schemas

    register_solver_schemas()
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(overrides=[f"+solver={name}", *overrides]).solver


def shipped_solver(name: str, overrides=()):
    """The solver ``configs/solver/<name>.yaml`` instantiates."""
    from hydra.utils import instantiate

    return instantiate(compose_solver(name, overrides))
