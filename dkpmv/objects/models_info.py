"""BOP ``models_info.json`` and mesh export for the object catalogue: the one writer of a
models folder (``<Obj>.stl`` + ``models_info.json``), used by
``scripts/write_models_info.py`` and by the synthetic renderer's ``<root>/models``; the one
reader is :func:`dkpmv.objects.catalog.read_models_info`."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from dkpmv.io import atomic_write_bytes, atomic_write_json
from dkpmv.objects.catalog import OBJECT_NAMES, ObjectModel, get_object, read_models_info

__all__ = ["models_info", "write_models_info", "write_models", "export_models"]


def models_info(objects: Iterable[ObjectModel]) -> dict[str, dict]:
    """BOP models_info dict ``{"<obj_id>": entry}`` for ``objects``."""
    return {str(obj.obj_id): obj.models_info() for obj in objects}


def write_models_info(path: str | Path, objects: Iterable[ObjectModel] | None = None,
                      merge: bool = False) -> Path:
    """Write ``models_info.json`` atomically for ``objects`` (default: all seven), entries
    sorted by obj_id.

    With ``merge``, the entries of an existing file at ``path`` (read and validated by
    :func:`~dkpmv.objects.catalog.read_models_info`) for other obj_ids are kept; without
    it the file lists exactly ``objects``.
    """
    if objects is None:
        objects = [get_object(name) for name in OBJECT_NAMES]
    path = Path(path)
    info = {str(k): v for k, v in read_models_info(path).items()} if (
        merge and path.is_file()) else {}
    info.update(models_info(objects))
    return atomic_write_json(path, {k: info[k] for k in sorted(info, key=int)})


def write_models(models_dir: str | Path, objects: Iterable[ObjectModel],
                 merge: bool = False) -> Path:
    """Write ``<models_dir>/<Obj>.stl`` (binary STL, mm) of every object and its entry in
    ``<models_dir>/models_info.json`` (``merge``: keep the other objects' entries, see
    :func:`write_models_info`), each file atomically; returns the models_info path."""
    models_dir = Path(models_dir)
    models_dir.mkdir(parents=True, exist_ok=True)
    objects = list(objects)
    for obj in objects:
        atomic_write_bytes(models_dir / f"{obj.robi_name}.stl", obj.mesh.export(file_type="stl"))
    return write_models_info(models_dir / "models_info.json", objects, merge=merge)


def export_models(out_dir: str | Path, names: Iterable[str] | None = None,
                  models_root: str | Path | None = None) -> Path:
    """Write ``<out_dir>/<Obj>.stl`` (mm) for every named object (default: all seven, from
    ``models_root`` when given) and a ``models_info.json`` listing exactly them; returns
    the models_info path."""
    return write_models(out_dir, [get_object(n, models_root) for n in (names or OBJECT_NAMES)])
