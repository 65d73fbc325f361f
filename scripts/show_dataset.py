"""Look at KeypointNet training labels: a PNG grid of crops with their keypoints drawn.

    python scripts/show_dataset.py object=gear num=16

Thin Hydra wrapper around :func:`dkpmv.show_dataset.run` (configs/show_dataset.yaml
documents the overrides); prints the PNG's path.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from dkpmv.show_dataset import register_configs, run

register_configs()


@hydra.main(version_base="1.3", config_path="../configs", config_name="show_dataset")
def main(cfg: DictConfig) -> None:
    print(run(cfg))


if __name__ == "__main__":
    main()
