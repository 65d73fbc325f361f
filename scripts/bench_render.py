"""Throughput of the synthetic engine (:mod:`dkpmv.bench.render`): render views/s, physics
s/pile and end-to-end scenes/s per resolution scale. Override e.g.
``scales=[1.0,0.5] scenes=4 views=8 workers=2 object=gear``.
"""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from dkpmv.bench.render import main as bench_render  # noqa: E402
from dkpmv.bench.render import register_configs  # noqa: E402

register_configs()


@hydra.main(version_base=None, config_name="bench_render")
def main(cfg: DictConfig) -> None:
    bench_render(cfg)


if __name__ == "__main__":
    main()
