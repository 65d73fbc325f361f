"""BOP ``models_info.json`` and mesh export for the object catalogue (writing; the one
reader is :func:`dkpmv.objects.catalog.read_models_info`)."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

from dkpmv.io import atomic_path, atomic_write_text
from dkpmv.objects.catalog import OBJECT_NAMES, ObjectModel, get_object

__all__ = ["models_info", "write_models_info", "export_models"]


def models_info(objects: Iterable[ObjectModel]) -> dict[str, dict]:
    """BOP models_info dict ``{"<obj_id>": entry}`` for ``objects``."""
    return {str(obj.obj_id): obj.models_info() for obj in objects}


def write_models_info(path: str | Path, objects: Iterable[ObjectModel] | None = None) -> Path:
    """Write ``models_info.json`` atomically for ``objects`` (default: all seven)."""
    if objects is None:
        objects = [get_object(name) for name in OBJECT_NAMES]
    path = Path(path)
    atomic_write_text(path, json.dumps(models_info(objects), indent=2) + "\n")
    return path


def export_models(out_dir: str | Path, names: Iterable[str] | None = None,
                  models_root: str | Path | None = None) -> Path:
    """Write ``<out_dir>/<Obj>.stl`` (mm) for every object and ``models_info.json``;
    returns the models_info path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    objects = [get_object(n, models_root) for n in (names or OBJECT_NAMES)]
    for obj in objects:
        with atomic_path(out_dir / f"{obj.robi_name}.stl") as tmp:
            obj.mesh.export(tmp, file_type="stl")
    return write_models_info(out_dir / "models_info.json", objects)
