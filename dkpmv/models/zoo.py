"""The shipped keypoint-network weights (the model zoo): ``weights/<object>.pt`` + manifest.

A shipped file is a *slim* checkpoint: only the model keys of contract 5
(:data:`dkpmv.models.checkpoint.MODEL_CHECKPOINT_KEYS`) plus ``"zoo"`` (where it came
from), layer weights in half precision. It loads with
:func:`dkpmv.models.load_checkpoint` like any training checkpoint (``load_state_dict``
casts the halves back to the model's float32).

``weights/manifest.json`` maps each object's short name to its entry
(:class:`PretrainedEntry`): the file, its SHA-256, the exact training command, code
commit, training time and machine, validation keypoint error and the end-to-end recalls
it gives on the embedded test set; its ``detectors`` section (kept as it is by
:func:`update_manifest`) does the same for the built-in detectors' ``detector_<object>.pt``.
:func:`pretrained_checkpoint` checks the file against
the manifest, so a truncated or replaced file fails with a message that names it.

The folder is ``<repository>/weights``; the environment variable ``DKPMV_WEIGHTS``
points elsewhere (a copy of the zoo, or a test's temporary folder).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from dkpmv.io import atomic_write_json
from dkpmv.models.checkpoint import MODEL_CHECKPOINT_KEYS

__all__ = [
    "MANIFEST_NAME",
    "PretrainedEntry",
    "available_pretrained",
    "pretrained_checkpoint",
    "read_manifest",
    "slim_checkpoint",
    "update_manifest",
    "weights_dir",
]

MANIFEST_NAME = "manifest.json"
_REPO_WEIGHTS = Path(__file__).resolve().parents[2] / "weights"


@dataclass
class PretrainedEntry:
    """One manifest entry.

    Attributes:
        object: the object's short name (``configs/object/<name>.yaml``).
        file: the weights file, relative to the weights folder.
        sha256: hex digest of that file; size_bytes: its size.
        dtype: "float16" or "float32" (the floating-point weights as stored).
        model: "tiny" | "full" | "custom" (the ``configs/model`` architecture).
        sat, gnn, num_keypoints, crop_size: how the network was trained.
        command: the exact training command (repository root, after rendering the set).
        render_command: the command that rendered its training set.
        commit: the code commit the training ran at.
        machine: where it trained (cores, threads, load).
        train_minutes: wall-clock training time; steps: optimiser steps.
        val: validation metrics of the training run (``metrics.json``'s final block).
        half_check: mean validation error (crop px; symmetry-aware for a symmetric part)
            of the float32 and (when tried) float16 weights, measured at export.
        end_to_end: "<sensor>_<views>views" -> {"ADD", "(5mm,10°)", ..., "kp err px"}
            on the embedded synthetic test set (detector=gt), with the command.
    """

    object: str
    file: str
    sha256: str
    size_bytes: int
    dtype: str
    model: str
    sat: bool
    gnn: str
    num_keypoints: int
    crop_size: int
    command: str
    render_command: str
    commit: str
    machine: str
    train_minutes: float
    steps: int
    val: dict[str, float] = field(default_factory=dict)
    half_check: dict[str, float] = field(default_factory=dict)
    end_to_end: dict[str, Any] = field(default_factory=dict)


def weights_dir() -> Path:
    """The zoo folder: ``$DKPMV_WEIGHTS`` when set, else ``<repository>/weights``."""
    env = os.environ.get("DKPMV_WEIGHTS")
    return Path(env) if env else _REPO_WEIGHTS


def read_manifest(root: str | Path | None = None) -> dict[str, PretrainedEntry]:
    """The manifest of ``root`` (default :func:`weights_dir`); {} when there is none."""
    path = Path(root or weights_dir()) / MANIFEST_NAME
    if not path.is_file():
        return {}
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from e
    names = {f.name for f in dataclasses.fields(PretrainedEntry)}
    out = {}
    for key, entry in raw.get("weights", {}).items():
        unknown = sorted(set(entry) - names)
        missing = sorted(f.name for f in dataclasses.fields(PretrainedEntry)
                         if f.name not in entry and f.default is dataclasses.MISSING
                         and f.default_factory is dataclasses.MISSING)
        if unknown or missing:
            raise ValueError(f"{path}: weights.{key}: unknown fields {unknown}, "
                             f"missing fields {missing}")
        out[key] = PretrainedEntry(**entry)
    return out


def available_pretrained(root: str | Path | None = None) -> list[str]:
    """Object names with shipped weights, in manifest order."""
    return list(read_manifest(root))


def sha256_of(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def pretrained_checkpoint(object_name: str, root: str | Path | None = None) -> Path:
    """The verified shipped weights file of ``object_name``.

    Raises:
        FileNotFoundError: no manifest entry or no file (the message names both the
            object and the path, and lists the objects that have weights).
        ValueError: the file's SHA-256 differs from the manifest's (corrupt or replaced).
    """
    root = Path(root or weights_dir())
    manifest = read_manifest(root)
    if object_name not in manifest:
        have = ", ".join(manifest) or "none"
        raise FileNotFoundError(
            f"pretrained weights: no entry for object {object_name!r} in "
            f"{root / MANIFEST_NAME} (shipped: {have}); train one with "
            f"`python scripts/train.py object={object_name}`")
    entry = manifest[object_name]
    path = root / entry.file
    if not path.is_file():
        raise FileNotFoundError(f"pretrained weights for {object_name!r}: missing file {path} "
                                f"(listed in {root / MANIFEST_NAME})")
    digest = sha256_of(path)
    if digest != entry.sha256:
        raise ValueError(f"pretrained weights {path}: SHA-256 {digest[:12]}… does not match "
                         f"the manifest's {entry.sha256[:12]}… (corrupt or replaced file; "
                         "restore it with `git checkout -- weights/`)")
    return path


def slim_checkpoint(ckpt: dict[str, Any], half: bool = True,
                    zoo: dict[str, Any] | None = None) -> dict[str, Any]:
    """The shippable part of a training checkpoint: the model keys (the float32 layer
    weights and biases in float16 when ``half``; buffers such as the model keypoints in mm
    keep their precision), its ``confidence_calibration`` when it has one and ``zoo``
    provenance."""
    missing = [k for k in MODEL_CHECKPOINT_KEYS if k not in ckpt]
    if missing:
        raise ValueError(f"checkpoint: missing keys {missing} (contract 5)")
    state = {k: (v.half() if half and _is_weight(k) and v.dtype == torch.float32 else v)
             for k, v in ckpt["model"].items()}
    out = {k: ckpt[k] for k in MODEL_CHECKPOINT_KEYS}
    out["model"] = state
    if ckpt.get("confidence_calibration") is not None:
        out["confidence_calibration"] = ckpt["confidence_calibration"]
    out["zoo"] = dict(zoo or {})
    return out


def _is_weight(key: str) -> bool:
    """A layer parameter (``*.weight`` / ``*.bias``, ``in_proj_weight``), not a buffer."""
    return key.rsplit(".", 1)[-1].endswith(("weight", "bias"))


def update_manifest(entry: PretrainedEntry, root: str | Path | None = None) -> Path:
    """Add or replace ``entry`` in the manifest (written atomically); returns its path."""

    root = Path(root or weights_dir())
    entries = {k: dataclasses.asdict(v) for k, v in read_manifest(root).items()}
    entries[entry.object] = dataclasses.asdict(entry)
    return _write_section(root, "weights", entries)


def _write_section(root: Path, key: str, entries: dict[str, Any]) -> Path:
    """Replace one top-level section of the manifest, keeping the others."""
    root.mkdir(parents=True, exist_ok=True)
    path = root / MANIFEST_NAME
    data = json.loads(path.read_text()) if path.is_file() else {}
    data = {"format": 1, **data, key: entries}
    atomic_write_json(path, data, indent=1, ensure_ascii=False)
    return path

