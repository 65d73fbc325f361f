"""Hydra schemas of ``configs/solver/*.yaml``, generated from the solver registry.

:func:`register_solver_schemas` stores one node per entry of
:data:`dkpmv.pose.factory.SOLVERS` as ``solver/<name>_schema``::

    _target_: dkpmv.pose.make_solver
    _convert_: object        # config arrives as the dataclass, not a DictConfig
    name: <name>
    config: <the config dataclass, every field at its default>

A solver yaml lists ``<name>_schema`` (or another solver yaml) in its defaults and sets
only the fields it changes; ``solver.config.tau1_px=6`` stays a typed override and a typo
fails at composition. Hydra is imported inside the function only, so ``dkpmv.pose`` stays
NumPy/SciPy-only.
"""

from __future__ import annotations

from dkpmv.pose.factory import SOLVERS

__all__ = ["register_solver_schemas"]


def register_solver_schemas() -> None:
    """Register ``solver/<name>_schema`` for every registered solver (idempotent)."""
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    store = ConfigStore.instance()
    for name, kind in SOLVERS.items():
        node = OmegaConf.create({
            "_target_": "dkpmv.pose.make_solver",
            "_convert_": "object",
            "name": name,
            "config": OmegaConf.structured(kind.config),
        })
        store.store(group="solver", name=f"{name}_schema", node=node)
