"""The shipped solver variants (``configs/solver/*.yaml``) for tests that run every one."""

from __future__ import annotations

from pathlib import Path

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
#: every configs/solver/<name>.yaml, sorted
SHIPPED_SOLVERS = tuple(sorted(p.stem for p in (CONFIGS / "solver").glob("*.yaml")))


def compose_solver(name: str, overrides=()):
    """The composed ``solver`` node of ``configs/solver/<name>.yaml`` (schemas registered)."""
    from config_helpers import compose_config

    from dkpmv.pose.schemas import register_solver_schemas

    return compose_config(None, [f"+solver={name}", *overrides],
                          register=register_solver_schemas).solver


def shipped_solver(name: str, overrides=()):
    """The solver ``configs/solver/<name>.yaml`` instantiates."""
    from hydra.utils import instantiate

    return instantiate(compose_solver(name, overrides))
