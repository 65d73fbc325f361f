"""Look at KeypointNet training labels: a PNG grid of crops with their keypoints drawn
(``scripts/show_dataset.py``).

Green dots: keypoints whose ROI bit is 1 (projection inside the crop); red: ROI bit 0
(drawn clipped to the border). Blue outline: visible mask; yellow: full silhouette.
Uses :class:`dkpmv.data.crops.KeypointCropDataset` exactly as training does (augmentation
and jitter on unless ``--clean``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from dkpmv.data.crops import CropConfig, KeypointCropDataset, label_grid
from dkpmv.io import atomic_write_bytes
from dkpmv.objects import get_object

__all__ = ["main", "show_dataset"]


def show_dataset(obj_dir: Path, object_name: str, out: Path, num: int = 16, cols: int = 4,
                 config: CropConfig | None = None, models_root: str | None = None,
                 seed: int = 0) -> Path:
    """Write a grid of ``num`` randomly chosen items of ``obj_dir`` to ``out`` (atomic)."""
    obj = get_object(object_name, models_root)
    dataset = KeypointCropDataset(obj_dir, obj, config or CropConfig())
    if len(dataset) == 0:
        raise ValueError(f"{obj_dir}: no instance passes the visibility threshold")
    rng = np.random.default_rng(seed)
    indices = np.sort(rng.choice(len(dataset), size=min(num, len(dataset)), replace=False))
    grid = label_grid(dataset, indices, cols=cols)
    ok, buf = cv2.imencode(".png", grid[..., ::-1])
    if not ok:
        raise RuntimeError(f"{out}: PNG encoding failed")
    return atomic_write_bytes(out, buf.tobytes())


def main(argv: list[str] | None = None) -> Path:
    """``scripts/show_dataset.py --object gear --root data/synthetic --num 16 --out ...``;
    prints and returns the PNG's path."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--object", default="gear", help="short or ROBI object name")
    p.add_argument("--root", default="data/synthetic", help="folder holding <Obj>_synthetic/")
    p.add_argument("--obj-dir", default=None, help="the synthetic folder itself (overrides --root)")
    p.add_argument("--models-root", default=None, help="real <Obj>.stl meshes (else procedural)")
    p.add_argument("--out", default=None, help="PNG path (default outputs/show_dataset/<obj>.png)")
    p.add_argument("--num", type=int, default=16)
    p.add_argument("--cols", type=int, default=4)
    p.add_argument("--crop-size", type=int, default=128)
    p.add_argument("--num-keypoints", type=int, default=128)
    p.add_argument("--levels", type=int, default=5)
    p.add_argument("--min-visibility", type=float, default=0.3)
    p.add_argument("--no-sat", action="store_true", help="label with the raw pose")
    p.add_argument("--clean", action="store_true", help="no jitter, no augmentation")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    obj = get_object(a.object, a.models_root)
    obj_dir = Path(a.obj_dir) if a.obj_dir else Path(a.root) / f"{obj.robi_name}_synthetic"
    cfg = CropConfig(crop_size=a.crop_size, num_keypoints=a.num_keypoints, levels=a.levels,
                     min_visibility=a.min_visibility, sat=not a.no_sat,
                     jitter=0.0 if a.clean else CropConfig.jitter,
                     augment=not a.clean, seed=a.seed)
    out = Path(a.out) if a.out else Path("outputs/show_dataset") / f"{obj.name}.png"
    path = show_dataset(obj_dir, obj.name, out, a.num, a.cols, cfg, a.models_root, a.seed)
    print(path)
    return path

