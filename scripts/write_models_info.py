"""Write the catalogue's meshes and BOP ``models_info.json``:

    python scripts/write_models_info.py out_dir=data/models
    python scripts/write_models_info.py out_dir=/tmp/m objects=[gear,zigzag] \
        paths.models_root=/data/robi/models

Writes ``<out_dir>/<Obj>.stl`` (mm, object frame) and ``<out_dir>/models_info.json`` (keys =
BOP obj_id), atomically: :func:`dkpmv.objects.config.write_models_info_main`
(configs/write_models_info.yaml documents the overrides).
"""

from __future__ import annotations

import hydra

from dkpmv.objects.config import WriteModelsInfoConfig, register_configs, write_models_info_main

register_configs()


@hydra.main(version_base="1.3", config_path="../configs", config_name="write_models_info")
def main(cfg: WriteModelsInfoConfig) -> None:
    write_models_info_main(cfg)


if __name__ == "__main__":
    main()
