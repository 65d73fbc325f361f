"""File output that is never left half-written, and config nodes as plain containers.

Every writer in the package goes through :func:`atomic_path`: the content is written to a
hidden temporary file in the destination folder (same file system, so the final
``os.replace`` is atomic) and renamed into place only once complete; on any error the
temporary file is removed and the destination is untouched. Files are made ``0644`` (the
``0600`` of ``mkstemp`` would make results unreadable to other users of a shared machine).

Importable without torch, OpenCV or OmegaConf: each is imported only by the helper that
needs it.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_torch_save",
    "to_container",
]


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, mkdir: bool = True) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on normal exit it replaces ``path``.

    For writers that want a file name (``torch.save``, ``mesh.export``, ``np.save``)::

        with atomic_path(out / "model.pt") as tmp:
            torch.save(payload, tmp)

    Args:
        path: the destination file.
        mkdir: create the destination folder first when it is missing.
    """
    path = Path(path)
    if mkdir:
        path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        if not tmp.is_symlink():  # a link's mode is its target's: leave the target alone
            os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path`` as a ``Path``."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8, no newline translation) to ``path`` atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, data: Any, *, indent: int = 2,
                      allow_nan: bool = True, ensure_ascii: bool = True) -> Path:
    """``json.dumps(data)`` written atomically with a trailing newline."""
    text = json.dumps(data, indent=indent, allow_nan=allow_nan, ensure_ascii=ensure_ascii)
    return atomic_write_text(path, text + "\n")


def atomic_torch_save(payload: Any, path: str | os.PathLike) -> Path:
    """``torch.save(payload)`` written atomically (torch imported here, not at module load)."""
    import torch

    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return Path(path)


def to_container(node: Any, *, resolve: bool = True) -> Any:
    """An OmegaConf ``DictConfig``/``ListConfig`` as plain dicts/lists (interpolations
    resolved); anything else is returned unchanged."""
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf
    except ImportError:  # pragma: no cover - omegaconf is a core dependency
        return node
    if isinstance(node, DictConfig | ListConfig):
        return OmegaConf.to_container(node, resolve=resolve)
    return node

