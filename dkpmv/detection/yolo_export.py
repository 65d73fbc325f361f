"""Export the synthetic training set (``<root>/<Obj>_synthetic``) in YOLO format.

Layout written under ``out_dir``::

    images/{train,val}/<Obj>_<stem>.png   copies (or links) of ``<stem>_Left.png``
    labels/{train,val}/<Obj>_<stem>.txt   one line per instance: "cls cx cy w h", normalised
    data.yaml                             path, train, val, names (ROBI names by class id)

Class = BOP obj_id - 1 (``OBJECT_NAMES`` order) so one detector can serve every object.
Boxes come from the instance masks (:func:`dkpmv.data.boxes.boxes_from_mask`); pixel centres
are at integers, so an image spans [-0.5, W - 0.5] and cx_norm = (cx + 0.5) / W. Every file
is written atomically; frames are split into train/val by a seeded permutation per object.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from dkpmv.data.boxes import boxes_from_mask
from dkpmv.data.robi import list_synthetic_frames, read_synthetic_frame
from dkpmv.io import atomic_path, atomic_write_text, to_container
from dkpmv.objects import OBJECT_NAMES, resolve_name

__all__ = ["YoloExportConfig", "YoloExportSummary", "export_yolo_dataset", "register_configs",
           "yolo_export_config", "yolo_label_lines"]


@dataclass
class YoloExportConfig:
    """Options of :func:`export_yolo_dataset` (and of ``scripts/export_yolo.py``).

    Fields:
        synthetic_root: folder holding ``<Obj>_synthetic`` directories.
        out_dir: output dataset folder.
        objects: short or ROBI names; empty = every object whose folder exists.
        val_fraction: share of each object's frames put in ``val``.
        min_visibility: instances with visibility <= this get no label.
        min_mask_pixels: instances with fewer mask pixels get no label.
        link: ``"copy"``, ``"hardlink"`` (falls back to copy) or ``"symlink"``.
        sensor: intrinsics for frames without ``cam_K`` (not needed for boxes; passed on).
        seed: train/val split seed.
    """

    synthetic_root: str = "data/robi"
    out_dir: str = "data/yolo"
    objects: list[str] = field(default_factory=list)
    val_fraction: float = 0.1
    min_visibility: float = 0.0
    min_mask_pixels: int = 20
    link: str = "copy"
    sensor: str = "ensenso"
    seed: int = 0


def register_configs() -> None:
    """Store ``export_yolo`` (the :class:`YoloExportConfig` schema scripts/export_yolo.py
    composes; it has no YAML)."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="export_yolo", node=YoloExportConfig)


def yolo_export_config(node: Any) -> YoloExportConfig:
    """The typed :class:`YoloExportConfig` of a composed ``export_yolo`` node (interpolations
    resolved; Hydra's own node dropped)."""
    values = {k: v for k, v in dict(to_container(node)).items() if k != "hydra"}
    return YoloExportConfig(**values)


@dataclass
class YoloExportSummary:
    """Counts written per object and split, and the data.yaml path."""

    data_yaml: Path
    images: dict[str, dict[str, int]]
    boxes: dict[str, dict[str, int]]


def yolo_label_lines(boxes_xyxy: np.ndarray, classes: np.ndarray, size: tuple[int, int]) -> str:
    """YOLO label text for boxes (M, 4) xyxy (continuous pixels) of classes (M,) in (W, H)."""
    w, h = size
    b = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    cx = ((b[:, 0] + b[:, 2]) / 2 + 0.5) / w
    cy = ((b[:, 1] + b[:, 3]) / 2 + 0.5) / h
    bw = (b[:, 2] - b[:, 0]) / w
    bh = (b[:, 3] - b[:, 1]) / h
    return "".join(
        f"{int(c)} {x:.6f} {y:.6f} {ww:.6f} {hh:.6f}\n"
        for c, x, y, ww, hh in zip(classes, cx, cy, bw, bh)
    )


def _place_image(src: Path, dst: Path, link: str) -> None:
    """Copy, hard-link or symlink ``src`` to ``dst`` atomically (:func:`dkpmv.io.atomic_path`:
    the empty temporary file it makes is replaced by the link or copy)."""
    if link not in ("copy", "hardlink", "symlink"):
        raise ValueError(f"link: expected 'copy', 'hardlink' or 'symlink', got {link!r}")
    with atomic_path(dst) as tmp:
        tmp.unlink()
        if link == "symlink":
            tmp.symlink_to(src.resolve())
            return
        if link == "hardlink":
            try:
                os.link(src, tmp)
                return
            except OSError:
                pass
        shutil.copyfile(src, tmp)


def export_yolo_dataset(config: YoloExportConfig) -> YoloExportSummary:
    """Write the YOLO dataset described by ``config``; returns what was written."""
    root = Path(config.synthetic_root)
    out = Path(config.out_dir)
    if not 0.0 <= config.val_fraction < 1.0:
        raise ValueError(f"val_fraction: expected in [0, 1), got {config.val_fraction}")
    if config.objects:
        names = [resolve_name(o) for o in config.objects]
    else:
        names = [n for n, robi in OBJECT_NAMES.items() if (root / f"{robi}_synthetic").is_dir()]
    if not names:
        raise FileNotFoundError(
            f"synthetic_root: no <Obj>_synthetic folder under {root} (expected e.g. "
            f"{root / 'Gear_synthetic'}); render one with scripts/render_synthetic.py"
        )
    class_of = {n: k for k, n in enumerate(OBJECT_NAMES)}
    images: dict[str, dict[str, int]] = {}
    nboxes: dict[str, dict[str, int]] = {}
    for name in names:
        robi = OBJECT_NAMES[name]
        obj_dir = root / f"{robi}_synthetic"
        stems = list_synthetic_frames(obj_dir)
        perm = np.random.default_rng([config.seed, class_of[name]]).permutation(len(stems))
        n_val = int(round(config.val_fraction * len(stems)))
        val = set(perm[:n_val].tolist())
        images[name] = {"train": 0, "val": 0}
        nboxes[name] = {"train": 0, "val": 0}
        for k, stem in enumerate(tqdm(stems, desc=f"export {robi}", leave=False)):
            split = "val" if k in val else "train"
            frame = read_synthetic_frame(obj_dir, stem, config.sensor)
            mask = frame.load_mask()
            h, w = mask.shape
            inst = [
                i for i in frame.instances if i.visibility > config.min_visibility and i.mask_id > 0
            ]
            mids = np.array([i.mask_id for i in inst], dtype=np.int64)
            boxes = boxes_from_mask(mask, mids) if len(mids) else np.zeros((0, 4))
            if len(mids):
                counts = np.bincount(np.clip(mask.ravel(), 0, None), minlength=int(mids.max()) + 1)
                ok = np.all(np.isfinite(boxes), axis=1) & (counts[mids] >= config.min_mask_pixels)
                boxes = boxes[ok]
            file_stem = f"{robi}_{stem}"
            _place_image(frame.image_path, out / "images" / split / f"{file_stem}.png", config.link)
            atomic_write_text(
                out / "labels" / split / f"{file_stem}.txt",
                yolo_label_lines(boxes, np.full(len(boxes), class_of[name]), (w, h)),
            )
            images[name][split] += 1
            nboxes[name][split] += len(boxes)
    class_names = "\n".join(f"  {k}: {robi}" for k, robi in enumerate(OBJECT_NAMES.values()))
    data_yaml = atomic_write_text(
        out / "data.yaml",
        f"# Written by scripts/export_yolo.py from {root.resolve()}\n"
        f"path: {out.resolve()}\ntrain: images/train\nval: images/val\nnames:\n{class_names}\n",
    )
    return YoloExportSummary(data_yaml=data_yaml, images=images, boxes=nboxes)
