"""Evaluate on ROBI (or the embedded synthetic test set): ``python scripts/eval_robi.py views=4``.

Thin Hydra wrapper around :func:`dkpmv.eval.runner.evaluate`; configs/eval_robi.yaml
documents the overrides. Prints the objects x metrics table and the solver comparison.
"""

from __future__ import annotations

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from dkpmv.eval.config import register_configs
from dkpmv.eval.report import summarize
from dkpmv.eval.runner import evaluate

register_configs()


@hydra.main(version_base="1.3", config_path="../configs", config_name="eval_robi")
def main(cfg: DictConfig) -> None:
    print(summarize(evaluate(cfg, HydraConfig.get().runtime.output_dir)))


if __name__ == "__main__":
    main()
