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
    from config_helpers import compose_config

    from dkpmv.schemas import register_component_schemas

    def _compose(name: str, *overrides: str):
        return compose_config(None, [f"+detector={name}", *overrides],
                              register=register_component_schemas).detector

    return _compose
