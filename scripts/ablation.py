"""Run one of the paper's ablations: ``python scripts/ablation.py ablation=sat``.

Thin Hydra wrapper around :func:`dkpmv.ablation.run_ablation` (configs/ablations.yaml
documents the commands, budgets and overrides; configs/ablation/ holds the ablations).
Prints the combined table at the end.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from dkpmv.ablation import register_configs, run_ablation

register_configs()


@hydra.main(version_base="1.3", config_path="../configs", config_name="ablations")
def main(cfg: DictConfig) -> None:
    result = run_ablation(cfg)
    if "markdown" in result.files:
        print(result.files["markdown"].read_text())
        print(f"Tables in {result.out_dir}/results.{{md,json,csv}}")


if __name__ == "__main__":
    main()
