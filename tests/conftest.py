"""Shared pytest setup: headless rendering and single-threaded numerics for stable timing."""

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("MPLBACKEND", "Agg")
