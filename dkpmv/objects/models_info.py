"""BOP ``models_info.json`` and mesh export for the object catalogue."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

from dkpmv.objects.catalog import OBJECT_NAMES, ObjectModel, get_object

__all__ = ["models_info", "write_models_info", "read_models_info", "export_models"]

_REQUIRED = ("diameter", "min_x", "min_y", "min_z", "size_x", "size_y", "size_z")


def models_info(objects: Iterable[ObjectModel]) -> dict[str, dict]:
    """BOP models_info dict ``{"<obj_id>": entry}`` for ``objects``."""
    return {str(obj.obj_id): obj.models_info() for obj in objects}


def write_models_info(path: str | Path, objects: Iterable[ObjectModel] | None = None) -> Path:
    """Write ``models_info.json`` atomically for ``objects`` (default: all seven)."""
    if objects is None:
        objects = [get_object(name) for name in OBJECT_NAMES]
    path = Path(path)
    _atomic_write_text(path, json.dumps(models_info(objects), indent=2) + "\n")
    return path


def read_models_info(path: str | Path) -> dict[int, dict]:
    """Read a BOP ``models_info.json`` into ``{obj_id: entry}``; checks required fields."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: expected a BOP models_info.json ({err})") from err
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object keyed by obj_id")
    out: dict[int, dict] = {}
    for key, entry in data.items():
        missing = [f for f in _REQUIRED if not isinstance(entry, dict) or f not in entry]
        if not key.isdigit() or missing:
            raise ValueError(f"{path}: entry {key!r} must be keyed by an integer obj_id and "
                             f"hold {', '.join(_REQUIRED)}; missing {missing}")
        for i, sym in enumerate(entry.get("symmetries_discrete", [])):
            if len(sym) != 16:
                raise ValueError(f"{path}: entry {key} symmetries_discrete[{i}]: expected 16 "
                                 f"floats (row-major 4x4), got {len(sym)}")
        out[int(key)] = entry
    return out


def export_models(out_dir: str | Path, names: Iterable[str] | None = None,
                  models_root: str | Path | None = None) -> Path:
    """Write ``<out_dir>/<Obj>.stl`` (mm) for every object and ``models_info.json``;
    returns the models_info path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    objects = [get_object(n, models_root) for n in (names or OBJECT_NAMES)]
    for obj in objects:
        target = out_dir / f"{obj.robi_name}.stl"
        fd, tmp = tempfile.mkstemp(dir=out_dir, prefix=target.name, suffix=".tmp")
        os.close(fd)
        try:
            obj.mesh.export(tmp, file_type="stl")
            os.replace(tmp, target)
        finally:
            Path(tmp).unlink(missing_ok=True)
    return write_models_info(out_dir / "models_info.json", objects)


def _atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
