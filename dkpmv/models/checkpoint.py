"""The model part of a training checkpoint (contract 5) and how to rebuild a model from it.

A checkpoint is a dict written with ``torch.save``; the model needs these keys:

- ``"model"``: the state dict (a ``module.`` / ``_orig_mod.`` prefix from DDP or
  ``torch.compile`` is stripped on load);
- ``"model_config"``: ``dataclasses.asdict(KeypointNetConfig)``;
- ``"keypoints_3d"``: (N, 3) model keypoints in mm, as a nested list;
- ``"object"``: the object's short name;
- ``"crop_config"``: ``dataclasses.asdict(CropConfig)`` (the predictor reads ``enlarge``).

The trainer adds optimizer, scheduler, step, RNG states and the resolved config.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dkpmv.configs import typed_config
from dkpmv.models.config import KeypointNetConfig
from dkpmv.models.keypoint_net import KeypointNetSAT

__all__ = [
    "MODEL_CHECKPOINT_KEYS",
    "build_model_from_checkpoint",
    "load_checkpoint",
    "model_checkpoint_entries",
    "unwrap_model",
]

MODEL_CHECKPOINT_KEYS = ("model", "model_config", "keypoints_3d", "object", "crop_config")
_PREFIXES = ("module.", "_orig_mod.")


def unwrap_model(model: torch.nn.Module) -> KeypointNetSAT:
    """The KeypointNetSAT inside a DDP / torch.compile wrapper (or the model itself)."""
    while not isinstance(model, KeypointNetSAT):
        inner = getattr(model, "module", None) or getattr(model, "_orig_mod", None)
        if inner is None:
            raise ValueError(f"model: expected a KeypointNetSAT (or a wrapper), got {type(model)}")
        model = inner
    return model


def model_checkpoint_entries(model: torch.nn.Module, object_name: str,
                             crop_config: Any) -> dict[str, Any]:
    """The model keys of a checkpoint dict (merge with optimizer/step/... and save).

    Args:
        model: a KeypointNetSAT, possibly wrapped by DDP or torch.compile.
        object_name: the object's short name.
        crop_config: the CropConfig dataclass (or an equivalent dict).
    """
    net = unwrap_model(model)
    crop = dataclasses.asdict(crop_config) if dataclasses.is_dataclass(crop_config) \
        else dict(crop_config)
    return {
        "model": {k: v.detach().cpu() for k, v in net.state_dict().items()},
        "model_config": dataclasses.asdict(net.config),
        "keypoints_3d": net.keypoints_3d.detach().cpu().double().numpy().tolist(),
        "object": str(object_name),
        "crop_config": crop,
    }


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """Load a checkpoint dict; raise ValueError naming the file and any missing model key.

    Checkpoints hold RNG states and configs besides tensors, so this uses
    ``weights_only=False``: load only checkpoints you trust.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"checkpoint: no such file {path}")
    ckpt = torch.load(path, map_location=map_location, weights_only=False)
    if not isinstance(ckpt, Mapping):
        raise ValueError(f"checkpoint {path}: expected a dict, got {type(ckpt).__name__}")
    missing = [k for k in MODEL_CHECKPOINT_KEYS if k not in ckpt]
    if missing:
        raise ValueError(f"checkpoint {path}: missing keys {missing} (contract 5)")
    return dict(ckpt)


def _strip_prefixes(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    out = {}
    for k, v in state.items():
        changed = True
        while changed:
            changed = False
            for p in _PREFIXES:
                if k.startswith(p):
                    k, changed = k[len(p):], True
        out[k] = v
    return out


def build_model_from_checkpoint(ckpt: Mapping[str, Any],
                                device: str | torch.device | None = None) -> KeypointNetSAT:
    """Rebuild the network (eval mode, on ``device``; default cpu) from a checkpoint dict."""
    for k in ("model", "model_config", "keypoints_3d"):
        if k not in ckpt:
            raise ValueError(f"checkpoint: missing key {k!r} (contract 5)")
    config = typed_config(KeypointNetConfig, ckpt["model_config"], "checkpoint model_config")
    model = KeypointNetSAT(config, np.asarray(ckpt["keypoints_3d"], dtype=np.float64))
    model.load_state_dict(_strip_prefixes(ckpt["model"]))
    return model.to(device or "cpu").eval()
