"""Estimate the objects of one scene: ``python scripts/infer.py scene=<path> checkpoint=<path>``.

Thin Hydra wrapper around :func:`dkpmv.infer.infer_scene` (configs/infer.yaml).
"""

from __future__ import annotations

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from dkpmv.infer import infer_scene, register_configs

register_configs()

@hydra.main(version_base="1.3", config_path="../configs", config_name="infer")
def main(cfg: DictConfig) -> None:
    result = infer_scene(cfg, HydraConfig.get().runtime.output_dir)
    found = len(result.estimate.objects)
    correct = result.status.count("correct")
    print(f"{found} objects estimated ({correct} within 5 mm / 10 deg of ground truth); "
          f"files in {result.out_dir}:")
    for f in result.files:
        print(f"  {f}")


if __name__ == "__main__":
    main()
