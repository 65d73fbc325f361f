"""Pick a solver by name or by config: ``make_solver("min3p_refine")``."""

from __future__ import annotations

from dataclasses import replace

from dkpmv.pose.baselines import Min3PConfig, Min3PSolver, PnPFusionConfig, PnPFusionSolver
from dkpmv.pose.solver import DKPMVSolver, Solver
from dkpmv.pose.types import SolverConfig

__all__ = ["SOLVER_NAMES", "make_solver"]

SOLVER_NAMES = (
    "dkpmv",
    "dkpmv_fast",
    "dkpmv_no_refine",
    "min3p",
    "min3p_refine",
    "min3p_plain",
    "min3p_plain_refine",
    "pnp_fusion",
    "pnp_fusion_refine",
)


def make_solver(
    name_or_config: str | SolverConfig | Min3PConfig | PnPFusionConfig | Solver,
) -> Solver:
    """A solver from its name (one of SOLVER_NAMES), its config dataclass, or a solver."""
    spec = name_or_config
    if isinstance(spec, str):
        if spec not in SOLVER_NAMES:
            raise ValueError(f"solver: expected one of {SOLVER_NAMES}, got {spec!r}")
        if spec == "dkpmv":
            return DKPMVSolver(SolverConfig())
        if spec == "dkpmv_fast":
            return DKPMVSolver(SolverConfig(refine_rounds=1))
        if spec == "dkpmv_no_refine":
            return DKPMVSolver(SolverConfig(refine=False))
        if spec.startswith("min3p"):
            refinement = "none" if spec.startswith("min3p_plain") else "lo+bundle"
            return Min3PSolver(Min3PConfig(refine=spec.endswith("_refine"),
                                           refinement=refinement))
        return PnPFusionSolver(PnPFusionConfig(refine=spec.endswith("_refine")))
    if isinstance(spec, SolverConfig):
        return DKPMVSolver(replace(spec))
    if isinstance(spec, Min3PConfig):
        return Min3PSolver(spec)
    if isinstance(spec, PnPFusionConfig):
        return PnPFusionSolver(spec)
    if isinstance(spec, Solver):
        return spec
    raise ValueError(
        "solver: expected a name, SolverConfig, Min3PConfig, PnPFusionConfig or a Solver, "
        f"got {type(spec).__name__}"
    )
