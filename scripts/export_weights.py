"""Ship a training run as pretrained weights: ``python scripts/export_weights.py object=gear``.

Thin Hydra wrapper around :func:`dkpmv.export_weights.export_run` (configs/export_weights.yaml
documents the overrides). Writes ``weights/<object>.pt`` and its ``weights/manifest.json``
entry, and prints the entry.
"""

from __future__ import annotations

import dataclasses
import json

import hydra
from omegaconf import DictConfig

from dkpmv.export_weights import export_config, export_run, register_configs

register_configs()


@hydra.main(version_base="1.3", config_path="../configs", config_name="export_weights")
def main(cfg: DictConfig) -> None:
    entry = export_run(export_config(cfg))
    print(json.dumps(dataclasses.asdict(entry), indent=1, ensure_ascii=False))


if __name__ == "__main__":
    main()
