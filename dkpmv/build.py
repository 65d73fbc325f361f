"""Construction in one place: the pipeline of one object from its composed config.

:func:`build_pipeline` is what evaluation (:mod:`dkpmv.eval.runner`), inference
(:mod:`dkpmv.infer`), the ablations and the ladder (through the evaluation) and the tests
use to turn config nodes into a :class:`dkpmv.pipeline.MultiViewPoseEstimator` with its
solvers. A caller that already holds a keypoint source (a test's oracle, a notebook's
predictor) passes it as ``keypoint_source`` instead of a checkpoint: nothing is patched.

Also here: resolving the checkpoint (:func:`find_checkpoint`, ``checkpoint=pretrained``),
the ``configs/keypoints`` node (:func:`is_oracle`, :func:`keypoints_label`,
:func:`build_keypoint_source`) and the per-view SAT symmetry resolution
(:func:`sat_symmetries`).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "PRETRAINED",
    "BuiltPipeline",
    "find_checkpoint",
    "is_pretrained_path",
    "is_oracle",
    "keypoints_label",
    "fusion_label",
    "symmetric_fusion_setting",
    "build_keypoint_source",
    "sat_symmetries",
    "build_pipeline",
]

PRETRAINED = "pretrained"  #: ``checkpoint=pretrained``: the shipped weights (dkpmv.models.zoo)


# ------------------------------------------------------------------------- checkpoints
def find_checkpoint(object_name: str, checkpoint: str | None, search_root: str | None,
                    pretrained_fallback: bool = False, weights: str | None = None
                    ) -> Path | None:
    """The keypoint-network checkpoint for ``object_name``.

    ``checkpoint`` is used as given (a file, or a folder holding ``best.pt``/``last.pt``);
    ``"pretrained"`` is the object's shipped weights (``<weights>/<object>.pt``, verified
    against the manifest; ``weights`` None = :func:`dkpmv.models.zoo.weights_dir`);
    otherwise the newest ``<search_root>/<object>/*/best.pt`` (the layout
    ``scripts/train.py`` writes) is taken, and without one the shipped weights when
    ``pretrained_fallback``. Returns None when there is none.
    """
    from dkpmv.models.zoo import available_pretrained, pretrained_checkpoint

    if checkpoint == PRETRAINED:
        return pretrained_checkpoint(object_name, weights)
    if checkpoint:
        p = Path(checkpoint)
        if p.is_dir():
            for name in ("best.pt", "last.pt"):
                if (p / name).is_file():
                    return p / name
            raise FileNotFoundError(f"checkpoint: no best.pt or last.pt in folder {p}")
        if not p.is_file():
            raise FileNotFoundError(f"checkpoint: no such file {p}")
        return p
    if search_root:
        root = Path(search_root) / object_name
        found = sorted(root.glob("*/best.pt"), key=lambda q: q.stat().st_mtime)
        if found:
            return found[-1]
    if pretrained_fallback and object_name in available_pretrained(weights):
        return pretrained_checkpoint(object_name, weights)
    return None


def is_pretrained_path(path: str | Path | None, weights: str | None = None) -> bool:
    """Whether ``path`` is a file of the shipped weights folder."""
    from dkpmv.models.zoo import weights_dir

    if path is None:
        return False
    root = Path(weights) if weights else weights_dir()
    return Path(path).resolve().parent == root.resolve()


# ------------------------------------------------------------------- keypoint sources
def _get(node: Any, key: str, default: Any = None) -> Any:
    if node is None:
        return default
    return node.get(key, default) if hasattr(node, "get") else getattr(node, key, default)


def is_oracle(keypoints_node) -> bool:
    """Whether a ``configs/keypoints`` node (or dict, None = network) is the oracle."""
    return keypoints_node is not None and str(_get(keypoints_node, "name", "network")) == "oracle"


def keypoints_label(keypoints_node) -> str:
    """``network`` or the oracle's short description (``oracle σ1px``) for table titles."""
    if not is_oracle(keypoints_node):
        return "network"
    from dkpmv.oracle import OracleConfig

    return OracleConfig.from_node(keypoints_node).label


def fusion_label(symmetric_fusion: bool | None) -> str:
    """``auto`` / ``true`` / ``false``: how tables and poses JSON name the setting."""
    return "auto" if symmetric_fusion is None else ("true" if symmetric_fusion else "false")


#: the string spellings ``symmetric_fusion`` had before it became ``bool | None``
_FUSION_STRINGS = {"auto": None, "true": True, "false": False}


def symmetric_fusion_setting(value: Any) -> bool | None:
    """``symmetric_fusion`` as ``bool | None`` (None = auto, see :func:`sat_symmetries`).

    The old string spellings ``"auto"`` / ``"true"`` / ``"false"`` still work, as None /
    True / False, with a FutureWarning saying what to type instead (``symmetric_fusion=auto``
    composes into the string "auto"); any other value raises ValueError naming
    ``null``, ``true`` and ``false``.
    """
    if value is None or isinstance(value, bool):
        return value
    if isinstance(value, str) and value.strip().lower() in _FUSION_STRINGS:
        new = _FUSION_STRINGS[value.strip().lower()]
        typed = "null" if new is None else str(new).lower()
        warnings.warn(f"symmetric_fusion={value}: the string setting is deprecated; type "
                      f"symmetric_fusion={typed} (null = auto, true, false)", FutureWarning,
                      stacklevel=2)
        return new
    raise ValueError(f"symmetric_fusion: expected null (auto), true or false, got {value!r}")


def build_keypoint_source(keypoints_node, obj, checkpoint: str | Path | None,
                          device: str = "auto"):
    """The keypoint source of a ``configs/keypoints`` node and whether its labels are SAT.

    Returns ``(source, sat)``: the :class:`dkpmv.oracle.OracleKeypointSource` (``sat`` =
    the object is symmetric and ``oracle.sat``) or the checkpoint's
    :class:`dkpmv.models.KeypointPredictor` (``sat`` None: read from the checkpoint by
    :func:`sat_symmetries`); both have ``keypoints_3d`` and ``object_name``.
    """
    if is_oracle(keypoints_node):
        from dkpmv.oracle import OracleConfig, OracleKeypointSource

        source = OracleKeypointSource(obj, OracleConfig.from_node(keypoints_node))
        return source, source.sat
    name = str(_get(keypoints_node, "name", "network"))
    if name != "network":
        raise ValueError(f"keypoints: expected 'network' or 'oracle', got {name!r}")
    if not checkpoint:
        raise ValueError("checkpoint: keypoints=network needs a trained KeypointNet "
                         "checkpoint (or use keypoints=oracle)")
    from dkpmv.models import KeypointPredictor, TestTimeAugmentation

    decoding = _get(keypoints_node, "decoding", None)
    tta = TestTimeAugmentation(
        pattern=str(_get(keypoints_node, "tta", "none")),
        shift=float(_get(keypoints_node, "tta_shift", 0.1)),
        scales=tuple(_get(keypoints_node, "tta_scales", None) or (1.0,)))
    predictor = KeypointPredictor.from_checkpoint(
        checkpoint, device=None if device == "auto" else device,
        decoding=None if decoding is None else str(decoding), tta=tta)
    return predictor, None


def sat_symmetries(obj, checkpoint: str | Path | None, symmetric_fusion: bool | None,
                   sat: bool | None = None) -> np.ndarray | None:
    """The object's symmetry group (M, 4, 4) for the solvers' per-view symmetry resolution,
    or None.

    A network trained with SAT labels predicts, in each view, the keypoints of that view's
    canonical pose, so the views of one object may label different symmetry elements; the
    solvers then resolve the element per view (``estimate(..., symmetries=G)``).
    ``symmetric_fusion``: None (auto) = the object is symmetric and its keypoints are SAT
    labels (``sat`` when the source says so, as the oracle does; else the checkpoint's
    ``crop_config``; neither: not SAT); True = the object is symmetric; False = never.
    """
    symmetric_fusion = symmetric_fusion_setting(symmetric_fusion)
    if symmetric_fusion is False or not obj.symmetric:
        return None
    if symmetric_fusion is None:
        if sat is None and checkpoint:
            from dkpmv.models import load_checkpoint

            sat = bool(dict(load_checkpoint(checkpoint)["crop_config"]).get("sat", False))
        if not sat:
            return None
    return obj.symmetry_transforms()


# ------------------------------------------------------------------------- pipeline
@dataclass
class BuiltPipeline:
    """What :func:`build_pipeline` returns.

    Fields:
        obj: the ``dkpmv.objects.ObjectModel``.
        estimator: the :class:`dkpmv.pipeline.MultiViewPoseEstimator` (its default solver
            is the first of ``solvers``).
        solvers: solver name -> solver object, in the configured order.
        checkpoint: the checkpoint the keypoints come from (None: oracle or injected).
    """

    obj: Any
    estimator: Any
    solvers: dict[str, Any]
    checkpoint: Path | None


def build_pipeline(cfg: Mapping[str, Any], keypoint_source=None) -> BuiltPipeline:
    """The pipeline of one object from config nodes (a DictConfig or plain dicts).

    ``cfg`` keys:
        object: short object name (None: the keypoint source's / checkpoint's object).
        checkpoint: a resolved checkpoint file (None with the oracle or ``keypoint_source``).
        keypoints: the ``configs/keypoints`` node (None = network).
        detector, matching: ``_target_`` nodes (``configs/detector``, ``configs/matching``).
        pipeline: :class:`dkpmv.pipeline.PipelineConfig`'s fields.
        solvers: name -> ``configs/solver`` node, in order (the first is the default).
        symmetric_fusion: ``bool | None`` (None = auto), see :func:`sat_symmetries`.
        models_root: real meshes (None = procedural). device: "auto" | "cpu" | "cuda".

    ``keypoint_source``: a ready source (``predict``/``predict_view``, ``keypoints_3d``)
    used instead of the one the config names; its ``sat`` attribute, when it has one,
    says whether its labels are SAT (else the checkpoint's, else not SAT).
    """
    from hydra.utils import instantiate

    from dkpmv.objects import get_object
    from dkpmv.pipeline import MultiViewPoseEstimator, PipelineConfig

    solver_nodes = dict(_get(cfg, "solvers") or {})
    if not solver_nodes:
        raise ValueError("solvers: expected at least one configs/solver node")
    checkpoint = _get(cfg, "checkpoint")
    checkpoint = Path(checkpoint) if checkpoint else None
    models_root = _get(cfg, "models_root")
    name = _get(cfg, "object")
    source, sat = keypoint_source, getattr(keypoint_source, "sat", None)
    if source is None and not is_oracle(_get(cfg, "keypoints")):
        source, sat = build_keypoint_source(_get(cfg, "keypoints"), None, checkpoint,
                                            str(_get(cfg, "device", "auto")))
    if name is None:
        name = getattr(source, "object_name", None)
        if name is None:
            raise ValueError("object: expected an object name (the keypoint source names none)")
    obj = get_object(str(name), models_root=models_root)
    if source is None:  # the oracle needs the object
        source, sat = build_keypoint_source(_get(cfg, "keypoints"), obj, None)
    trained_for = getattr(source, "object_name", obj.name)
    if trained_for != obj.name:
        raise ValueError(f"checkpoint {checkpoint}: trained for object {trained_for!r}, "
                         f"evaluated on {obj.name!r}")
    solvers = {n: instantiate(node) for n, node in solver_nodes.items()}
    pipeline = _get(cfg, "pipeline") or {}
    if not isinstance(pipeline, Mapping):
        pipeline = dict(pipeline)
    estimator = MultiViewPoseEstimator(
        detector=instantiate(_get(cfg, "detector")),
        keypoints=source,
        matcher=instantiate(_get(cfg, "matching")),
        model_points=source.keypoints_3d,
        solver=next(iter(solvers.values())),
        class_id=obj.obj_id - 1,
        config=PipelineConfig(**{k: pipeline[k] for k in pipeline}),
        symmetries=sat_symmetries(obj, checkpoint, _get(cfg, "symmetric_fusion"), sat=sat),
    )
    return BuiltPipeline(obj=obj, estimator=estimator, solvers=solvers, checkpoint=checkpoint)
