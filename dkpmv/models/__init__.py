"""KeypointNet-SAT: backbone, keypoint graph, progressive binary codes, losses, predictor.

Public API (contract 5): :class:`KeypointNetConfig`, :class:`KeypointNetSAT`,
:class:`KeypointNetOutput`, :func:`keypoint_loss`, :class:`LossBreakdown`,
:class:`LossConfig`, :class:`KeypointPredictor`, :class:`KeypointPrediction`.
"""

from dkpmv.models.checkpoint import (
    build_model_from_checkpoint,
    load_checkpoint,
    model_checkpoint_entries,
)
from dkpmv.models.config import GNN_TYPES, KeypointNetConfig, LossConfig, register_model_schema
from dkpmv.models.keypoint_net import KeypointNetOutput, KeypointNetSAT
from dkpmv.models.losses import LossBreakdown, keypoint_loss
from dkpmv.models.predictor import KeypointPrediction, KeypointPredictor, TestTimeAugmentation

__all__ = [
    "GNN_TYPES",
    "KeypointNetConfig",
    "KeypointNetOutput",
    "KeypointNetSAT",
    "KeypointPrediction",
    "KeypointPredictor",
    "LossBreakdown",
    "LossConfig",
    "TestTimeAugmentation",
    "build_model_from_checkpoint",
    "keypoint_loss",
    "load_checkpoint",
    "model_checkpoint_entries",
    "register_model_schema",
]
