"""Where the rotation errors of a finished evaluation are, by the object's principal axes:

    python scripts/error_axes.py run_dir=outputs/eval/<run> ['solvers=[dkpmv,min3p]']

Prints one row per object (median |rotation| about the long / middle / short axis, which
axis the rotation misses are about) and writes ``<run_dir>/error_axes_<solver>.json``:
:func:`dkpmv.eval.error_axes.error_axes_main` (configs/error_axes.yaml documents the overrides).
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from dkpmv.eval.error_axes import error_axes_main, register_configs

register_configs()


@hydra.main(version_base="1.3", config_path="../configs", config_name="error_axes")
def main(cfg: DictConfig) -> None:
    error_axes_main(cfg)


if __name__ == "__main__":
    main()
