"""Detector checkpoints: the model part the trainer writes and how a detector is rebuilt
from a file."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from dkpmv.detection.centernet.config import CenterNetConfig, PreprocessConfig, config_dict
from dkpmv.detection.centernet.network import CenterNet

__all__ = ["CHECKPOINT_KIND", "LoadedDetector", "checkpoint_entries", "load_detector_checkpoint"]

#: ``checkpoint["kind"]`` of detector checkpoints (keypoint-network checkpoints have none).
CHECKPOINT_KIND = "dkpmv.centernet_detector"


def checkpoint_entries(model: CenterNet, preprocess: PreprocessConfig, object_name: str,
                       class_id: int) -> dict:
    """The model part of a detector checkpoint (the trainer adds optimiser, step, RNGs):
    ``kind``, ``model`` (state dict), ``model_config``, ``preprocess``, ``object`` (short
    name) and ``class_id`` (BOP obj_id - 1)."""
    return {
        "kind": CHECKPOINT_KIND,
        "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "model_config": config_dict(model.config),
        "preprocess": asdict(preprocess),
        "object": str(object_name),
        "class_id": int(class_id),
    }


@dataclass
class LoadedDetector:
    """A detector network rebuilt from a checkpoint (eval mode, on CPU).

    Fields:
        model: the :class:`CenterNet`. preprocess: its input normalisation.
        object_name: short object name; class_id: BOP obj_id - 1. path: the file.
    """

    model: CenterNet
    preprocess: PreprocessConfig
    object_name: str
    class_id: int
    path: str


def load_detector_checkpoint(path) -> LoadedDetector:
    """Rebuild the detector of a checkpoint written by ``dkpmv.training.detector``.

    Raises FileNotFoundError for a missing file and ValueError naming the file for one
    that cannot be read, is not a detector checkpoint or lacks a key.
    """
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"detector weights {path}: no such file")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # truncated / not a torch file / unsafe content
        raise ValueError(f"detector weights {path}: cannot be read as a checkpoint "
                         f"({type(err).__name__}: {err})") from err
    if not isinstance(ckpt, dict) or ckpt.get("kind") != CHECKPOINT_KIND:
        raise ValueError(f"detector weights {path}: not a detector checkpoint (expected "
                         f"kind {CHECKPOINT_KIND!r}; keypoint-network checkpoints go to "
                         f"checkpoint=, detectors come from scripts/train_detector.py)")
    missing = [k for k in ("model", "model_config", "preprocess", "object", "class_id")
               if k not in ckpt]
    if missing:
        raise ValueError(f"detector weights {path}: missing key(s) {missing}")
    try:
        model = CenterNet(CenterNetConfig.from_dict(ckpt["model_config"]))
        model.load_state_dict(ckpt["model"])
        pre = PreprocessConfig(**ckpt["preprocess"])
    except (TypeError, ValueError, RuntimeError) as err:
        raise ValueError(f"detector weights {path}: inconsistent checkpoint ({err})") from err
    return LoadedDetector(model=model.eval(), preprocess=pre, object_name=str(ckpt["object"]),
                          class_id=int(ckpt["class_id"]), path=str(path))
