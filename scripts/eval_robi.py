"""Evaluate on ROBI (or the embedded synthetic test set): ``python scripts/eval_robi.py views=4``.

Thin Hydra wrapper around :func:`dkpmv.evaluate.evaluate`; configs/eval_robi.yaml documents
the overrides. Prints the objects x metrics table and the solver comparison.
"""

from __future__ import annotations

import logging

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from dkpmv.evaluate import evaluate, register_configs, summarize

register_configs()
log = logging.getLogger("eval_robi")


@hydra.main(version_base="1.3", config_path="../configs", config_name="eval_robi")
def main(cfg: DictConfig) -> None:
    report = evaluate(cfg, HydraConfig.get().runtime.output_dir)
    print(summarize(report))


if __name__ == "__main__":
    main()
