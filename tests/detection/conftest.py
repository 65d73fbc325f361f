"""Shared fixtures of the detector tests."""

from __future__ import annotations

from pathlib import Path

import pytest

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.fixture
def compose_detector():
    """``compose_detector(name, *overrides)``: the ``detector`` node of
    configs/detector/<name>.yaml as the top-level configs compose it (its generated schema
    registered, :mod:`dkpmv.schemas`)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    from dkpmv.schemas import register_component_schemas

    def _compose(name: str, *overrides: str):
        register_component_schemas()
        GlobalHydra.instance().clear()
        with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
            return compose(None, overrides=[f"+detector={name}", *overrides]).detector

    return _compose
