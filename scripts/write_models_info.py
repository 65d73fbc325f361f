"""Write the catalogue's meshes and BOP ``models_info.json``:

    python scripts/write_models_info.py out_dir=data/models
    python scripts/write_models_info.py out_dir=/tmp/m objects=[gear,zigzag] \
        models_root=/data/robi/models

Writes ``<out_dir>/<Obj>.stl`` (mm, object frame) for each object and
``<out_dir>/models_info.json`` (keys = BOP obj_id), atomically. Thin Hydra wrapper around
:func:`dkpmv.objects.models_info.export_models`; the schema lives in the ConfigStore.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import hydra
from hydra.core.config_store import ConfigStore

from dkpmv.objects import OBJECT_NAMES, get_object
from dkpmv.objects.models_info import export_models

log = logging.getLogger("write_models_info")


@dataclass
class WriteModelsInfoConfig:
    out_dir: str = "data/models"
    models_root: str | None = None
    objects: list[str] = field(default_factory=lambda: list(OBJECT_NAMES))


ConfigStore.instance().store(name="write_models_info", node=WriteModelsInfoConfig)


@hydra.main(version_base="1.3", config_path=None, config_name="write_models_info")
def main(cfg: WriteModelsInfoConfig) -> None:
    path = export_models(cfg.out_dir, list(cfg.objects), cfg.models_root)
    for name in cfg.objects:
        obj = get_object(name, cfg.models_root)
        log.info("%-15s obj_id %d  %s  diameter %.1f mm  |G| = %d", obj.robi_name, obj.obj_id,
                 obj.source, obj.diameter, len(obj.symmetry_transforms()))
    log.info("wrote %s", path)


if __name__ == "__main__":
    main()
