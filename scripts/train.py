"""Train KeypointNet-SAT for one object: ``python scripts/train.py object=gear``.

Thin Hydra wrapper around :func:`dkpmv.training.keypoints.train` (configs/train.yaml
documents the overrides). Also runs unchanged under
``torchrun --nproc_per_node=2 scripts/train.py ...``.
"""

from __future__ import annotations

import logging

import hydra
from omegaconf import DictConfig

from dkpmv.models import register_model_schema
from dkpmv.training.config import register_configs
from dkpmv.training.keypoints import train

register_configs()
register_model_schema()
log = logging.getLogger("train")


@hydra.main(version_base="1.3", config_path="../configs", config_name="train")
def main(cfg: DictConfig) -> None:
    result = train(cfg)
    if result.final_metrics is not None:
        m = result.final_metrics
        log.info("step %d: val keypoint error %.2f px mean / %.2f median (crop px), "
                 "symmetry-aware %.2f px; checkpoints in %s", result.step, m.err_px_mean,
                 m.err_px_median, m.sym_err_px_mean, result.run_dir)


if __name__ == "__main__":
    main()
