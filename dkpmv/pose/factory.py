"""The one solver registry: a solver name -> (solver class, config class).

``make_solver("dkpmv")``, ``make_solver("min3p", refine=True)``,
``make_solver(SolverConfig(refine=False))``. The shipped variants
(``configs/solver/<variant>.yaml``) do not repeat this table: each selects a registered
``name`` and overrides only the config fields it changes, backed by the schemas that
:func:`dkpmv.pose.schemas.register_solver_schemas` generates from :data:`SOLVERS`.

NumPy/SciPy only (the baselines import PoseLib / OpenCV when constructed).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from dkpmv.configs import typed_config
from dkpmv.pose.baselines import Min3PConfig, Min3PSolver, PnPFusionConfig, PnPFusionSolver
from dkpmv.pose.solver import DKPMVSolver, Solver
from dkpmv.pose.types import SolverConfig

__all__ = ["SOLVERS", "SOLVER_NAMES", "SolverKind", "make_solver", "solver_config"]


@dataclass(frozen=True)
class SolverKind:
    """A registered solver: its class and the dataclass it is configured with."""

    solver: type
    config: type


#: name -> (solver class, config class); the only place a solver name is defined.
SOLVERS: dict[str, SolverKind] = {
    "dkpmv": SolverKind(DKPMVSolver, SolverConfig),
    "min3p": SolverKind(Min3PSolver, Min3PConfig),
    "pnp_fusion": SolverKind(PnPFusionSolver, PnPFusionConfig),
}
SOLVER_NAMES = tuple(SOLVERS)


def solver_config(name: str, config: Any = None, **overrides: Any) -> Any:
    """The config dataclass of the registered solver ``name``: its defaults, updated by
    ``config`` (an instance of the config class or a mapping of fields) and ``overrides``.
    """
    if name not in SOLVERS:
        raise ValueError(f"solver: expected one of {SOLVER_NAMES}, got {name!r}")
    cls = SOLVERS[name].config
    if isinstance(config, cls):
        return replace(config, **overrides)
    if config is None:
        config = {}
    if not isinstance(config, Mapping):
        raise ValueError(f"solver {name!r}: config must be a {cls.__name__} or a mapping, "
                         f"got {type(config).__name__}")
    return typed_config(cls, {**config, **overrides}, f"solver {name!r} config",
                        ignore=("_target_",))


def make_solver(name: str | SolverConfig | Min3PConfig | PnPFusionConfig | Solver,
                config: Any = None, **overrides: Any) -> Solver:
    """A solver from a registered name (+ ``config`` / field ``overrides``), from a config
    dataclass of :data:`SOLVERS`, or a solver (returned as is)."""
    if isinstance(name, str):
        built = solver_config(name, config, **overrides)  # raises for an unknown name
        return SOLVERS[name].solver(built)
    for kind in SOLVERS.values():
        if isinstance(name, kind.config):
            return kind.solver(replace(name, **overrides))
    if isinstance(name, Solver):
        return name
    raise ValueError(
        "solver: expected a name, SolverConfig, Min3PConfig, PnPFusionConfig or a Solver, "
        f"got {type(name).__name__}"
    )
