"""Render synthetic ROBI-layout data (`python scripts/render_synthetic.py object=gear split=train`).

Thin Hydra entry point over :func:`dkpmv.data.synthetic.render_synthetic.main`;
configs/render_synthetic.yaml documents the overrides.
"""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from dkpmv.data.synthetic.render_synthetic import main as render_synthetic  # noqa: E402
from dkpmv.data.synthetic.render_synthetic import register_configs  # noqa: E402

register_configs()


@hydra.main(version_base="1.3", config_path="../configs", config_name="render_synthetic")
def main(cfg: DictConfig) -> None:
    render_synthetic(cfg)


if __name__ == "__main__":
    main()
