"""Pictures of what the network does (the paper's Figs. 3, 7, 8):

    python scripts/show_keypoints.py object=gear \
        'checkpoints=[pretrained,outputs/train/gear/<run>]' 'labels=[shipped,my run]' num_crops=16

Thin Hydra wrapper around :func:`dkpmv.show_keypoints.show_keypoints` (configs/show_keypoints.yaml
documents the overrides): a grid of test crops x checkpoints, predicted keypoints beside their
symmetry-aware labels, error-coloured; prints the PNG's path and the error per checkpoint.
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from dkpmv.show_keypoints import config_from_node, register_configs, show_keypoints

register_configs()


@hydra.main(version_base="1.3", config_path="../configs", config_name="show_keypoints")
def main(cfg: DictConfig) -> None:
    result = show_keypoints(config_from_node(cfg))
    print(f"{len(result.crops)} crops x {len(result.checkpoints)} checkpoints -> {result.path}")
    print(result.table())


if __name__ == "__main__":
    main()
