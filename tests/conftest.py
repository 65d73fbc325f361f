"""Shared pytest setup: headless rendering and single-threaded numerics for stable timing."""

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402


@pytest.fixture(autouse=True)
def _no_shipped_weights(tmp_path_factory, monkeypatch):
    """Tests see an empty model zoo unless they ask for the repository's (``weights/``):
    checkpoint resolution falls back to shipped weights, which must not change what a test
    of "no trained run" sees. Tests of the shipped files ``monkeypatch.delenv`` it."""
    monkeypatch.setenv("DKPMV_WEIGHTS", str(tmp_path_factory.mktemp("no_weights")))
