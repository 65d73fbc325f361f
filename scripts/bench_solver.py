"""Solver benchmark: DKPMV vs Min3P (PoseLib), per-view PnP fusion and an oracle on
simulated keypoints, ONE CPU thread (:mod:`dkpmv.bench.solver`; configs/bench_solver.yaml).

    python scripts/bench_solver.py               # full (make bench)
    python scripts/bench_solver.py quick=true    # quick (make demo)
    python scripts/bench_solver.py fig4=true     # the paper's Fig. 4 (fig4.md/json/png)
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # one thread, set before NumPy is imported

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from dkpmv.bench.solver import main as bench_solver  # noqa: E402
from dkpmv.bench.solver import register_configs  # noqa: E402

register_configs()


@hydra.main(config_path="../configs", config_name="bench_solver", version_base="1.3")
def main(cfg: DictConfig) -> None:
    bench_solver(cfg)


if __name__ == "__main__":
    main()
