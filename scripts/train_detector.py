"""Train the built-in CenterNet detector of one object: ``scripts/train_detector.py object=gear``.

Thin Hydra wrapper around :func:`dkpmv.training.detector.train_detector`
(configs/train_detector.yaml documents the overrides). Copy the result to
``weights/detector_<object>.pt`` for ``detector=learned`` (``weights: pretrained``).
"""

from __future__ import annotations

import logging

import hydra
from omegaconf import DictConfig

from dkpmv.training.detector import train_detector
from dkpmv.training.detector_config import register_configs

register_configs()
log = logging.getLogger("train_detector")


@hydra.main(version_base="1.3", config_path="../configs", config_name="train_detector")
def main(cfg: DictConfig) -> None:
    result = train_detector(cfg)
    m = result.final_metrics
    if m is not None:
        best = float("nan") if result.best is None else result.best
        log.info("step %d: val AP50 %.3f, recall %.3f, precision %.3f (%d views, %d valid "
                 "objects); best AP50 %.3f; checkpoints in %s", result.step, m.ap50, m.recall,
                 m.precision, m.num_views, m.num_valid, best, result.run_dir)


if __name__ == "__main__":
    main()
