"""The keypoint-quality ladder: ``python scripts/ladder.py [objects=[gear]] [rungs=[...]]``.

Thin Hydra wrapper around :func:`dkpmv.eval.ladder.run_ladder` (configs/ladder.yaml
documents the options). Prints the ladder table at the end.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from dkpmv.eval.ladder import register_configs, run_ladder

register_configs()


@hydra.main(version_base="1.3", config_path="../configs", config_name="ladder")
def main(cfg: DictConfig) -> None:
    result = run_ladder(cfg)
    print(result.files["markdown"].read_text())
    print(f"Tables in {result.out_dir}/ladder.{{md,json,csv}}")


if __name__ == "__main__":
    main()
