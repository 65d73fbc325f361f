"""Typed configuration of KeypointNet-SAT and its loss (DESIGN.md §4).

The dataclass defaults are the paper's model (``configs/model/full.yaml``); the model
yamls set only what differs from them. ``configs/model/*.yaml`` map onto
:class:`KeypointNetConfig` (the ConfigStore schema
``model/schema`` registered by :func:`register_model_schema` backs them, so a typo fails at
composition). Components receive these dataclasses, never a Hydra cfg.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["DECODINGS", "GNN_TYPES", "KeypointNetConfig", "LossConfig", "load_model_config",
           "register_model_schema"]

#: Node-update types: the original max-aggregation EdgeConv and attentional aggregation.
GNN_TYPES = ("edgeconv", "attention")
#: How the L predicted bits become a location: the cell of the thresholded bits
#: (CheckerPose), or the expectation under the bit probabilities.
DECODINGS = ("hard", "expectation")


@dataclass
class KeypointNetConfig:
    """Architecture of KeypointNet-SAT.

    Attributes:
        crop_size: input crop side S in pixels (a multiple of 32).
        levels: total bit levels L; the crop is a 2^L x 2^L grid of cells of S / 2^L px.
        initial_bits: bits b per axis predicted by the initial stage (with the ROI bit);
            each of the L - b refinement stages adds one x bit and one y bit.
        num_keypoints: N, must equal the number of 3D keypoints given to the model.
        in_channels: image channels (3: grayscale is repeated to RGB).
        stem_width: channels of the 7x7/2 stem convolution.
        widths: channels of the four residual stages (strides 4, 8, 16, 32).
        blocks: basic blocks per stage ([2,2,2,2] ResNet-18, [3,4,6,3] ResNet-34).
        decoder_widths: channels of the decoder maps at strides 16, 8, 4.
        node_dim: GNN node feature width d.
        knn: neighbours per keypoint in the static graph, self included (clipped to N).
        gnn: ``"edgeconv"`` or ``"attention"``.
        num_heads: attention heads (``node_dim`` must be divisible by it).
        initial_gnn_layers: GNN layers of the initial stage.
        refine_gnn_layers: GNN layers of each refinement stage.
        position_encoding: add an MLP encoding of the normalised 3D keypoint position to
            the initial node features.
        mask_head: predict visible/full object masks at stride 4.
        embed_stride: stride of the map whose cells embed each keypoint initially: 32 (the
            coarsest backbone map, as in CheckerPose) or 16 / 8 (decoder maps). The
            embedding has (S / embed_stride)^2 entries, so small crops want a finer map:
            at S = 64 the stride-32 map is 2 x 2, four numbers per keypoint.
        teacher_forcing: in training mode, refinement stages sample features at the cell
            given by the ground-truth bits (``teacher_codes``) instead of the network's
            own thresholded bits (CheckerPose uses its own bits; DESIGN.md §7).
        decoding: how ``keypoints_crop`` is read off the bits: ``"hard"`` (the centre of
            the cell of the thresholded bits, CheckerPose) or ``"expectation"`` (the
            expected cell centre under the bit probabilities,
            :func:`dkpmv.models.codes_torch.expected_locations`). An inference choice: the
            refinement stages sample at the hard cells either way and training does not
            depend on it, so a checkpoint can be read either way. The expectation has
            lower keypoint errors (shipped Zigzag network, test views: 4.98 vs 6.12 px
            median) but pulls unsure keypoints toward the crop centre, where the matcher
            and the solvers no longer reject them as outliers: end to end it is level or
            worse (docs/benchmarks.md, "Decoding the codes"), hence hard by default.
    """

    crop_size: int = 256
    levels: int = 6
    initial_bits: int = 3
    num_keypoints: int = 256
    in_channels: int = 3
    stem_width: int = 64
    widths: list[int] = field(default_factory=lambda: [64, 128, 256, 512])
    blocks: list[int] = field(default_factory=lambda: [3, 4, 6, 3])
    decoder_widths: list[int] = field(default_factory=lambda: [256, 128, 64])
    node_dim: int = 128
    knn: int = 20
    gnn: str = "attention"
    num_heads: int = 4
    initial_gnn_layers: int = 3
    refine_gnn_layers: int = 2
    position_encoding: bool = True
    mask_head: bool = True
    embed_stride: int = 32
    teacher_forcing: bool = False
    decoding: str = "hard"

    def __post_init__(self) -> None:
        self.widths = [int(w) for w in self.widths]
        self.blocks = [int(b) for b in self.blocks]
        self.decoder_widths = [int(w) for w in self.decoder_widths]
        if self.gnn not in GNN_TYPES:
            raise ValueError(f"gnn: expected one of {GNN_TYPES}, got {self.gnn!r}")
        if self.decoding not in DECODINGS:
            raise ValueError(f"decoding: expected one of {DECODINGS}, got {self.decoding!r}")
        if self.crop_size <= 0 or self.crop_size % 32:
            raise ValueError(f"crop_size: expected a positive multiple of 32, got {self.crop_size}")
        if not 1 <= self.initial_bits <= self.levels <= 16:
            raise ValueError(
                f"levels/initial_bits: expected 1 <= initial_bits <= levels <= 16, "
                f"got initial_bits={self.initial_bits}, levels={self.levels}"
            )
        if self.embed_stride not in (8, 16, 32):
            raise ValueError(f"embed_stride: expected 8, 16 or 32, got {self.embed_stride}")
        if self.crop_size % 2**self.levels:
            raise ValueError(
                f"levels: 2^levels must divide crop_size, got levels={self.levels}, "
                f"crop_size={self.crop_size}"
            )
        if len(self.widths) != 4 or len(self.blocks) != 4:
            raise ValueError(
                f"widths/blocks: expected 4 entries each (strides 4..32), "
                f"got widths={self.widths}, blocks={self.blocks}"
            )
        if len(self.decoder_widths) != 3:
            raise ValueError(
                f"decoder_widths: expected 3 entries (strides 16, 8, 4), got {self.decoder_widths}"
            )
        if min(self.widths + self.blocks + self.decoder_widths) < 1 or self.stem_width < 1:
            raise ValueError("widths, blocks, decoder_widths and stem_width must be positive")
        if self.num_keypoints < 1 or self.knn < 1 or self.node_dim < 1:
            raise ValueError(
                f"num_keypoints, knn and node_dim must be positive, got {self.num_keypoints}, "
                f"{self.knn}, {self.node_dim}"
            )
        if self.num_heads < 1 or self.node_dim % self.num_heads:
            raise ValueError(
                f"num_heads: must divide node_dim={self.node_dim}, got {self.num_heads}"
            )
        if self.initial_gnn_layers < 0 or self.refine_gnn_layers < 0:
            raise ValueError("initial_gnn_layers and refine_gnn_layers must be >= 0")


@dataclass
class LossConfig:
    """Weights of the KeypointNet-SAT loss (DESIGN.md §4).

    Attributes:
        roi_weight: weight of the ROI-bit BCE (all keypoints).
        code_weight: weight of the summed per-level code BCE (keypoints with GT ROI = 1).
        level_weights: optional per-level weights (length L, MSB first); default all 1.
        mask_weight: weight of the visible+full mask BCE (only when the model has masks).
        symmetry: for a symmetric object, ``"sat"`` trains on the (SAT) labels as given;
            ``"min"`` on each crop's best relabelling under the group, the minimum of the
            loss over the group (:func:`dkpmv.models.losses.best_relabeling`).
    """

    roi_weight: float = 1.0
    code_weight: float = 1.0
    level_weights: list[float] | None = None
    mask_weight: float = 1.0
    symmetry: str = "sat"

    def __post_init__(self) -> None:
        if self.symmetry not in ("sat", "min"):
            raise ValueError(f"loss.symmetry: expected 'sat' or 'min', got {self.symmetry!r}")


def register_model_schema() -> None:
    """Register ``KeypointNetConfig`` as the Hydra schema ``model/schema`` (idempotent).

    The model yamls start with ``defaults: [schema, _self_]``; call this before composing
    (scripts do it at import time).
    """
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(group="model", name="schema", node=KeypointNetConfig)


def load_model_config(name: str, gnn: str = "attention") -> KeypointNetConfig:
    """``configs/model/<name>.yaml`` composed with the top-level ``gnn`` switch it
    interpolates, as a :class:`KeypointNetConfig` (its schema's defaults filled in by
    composition; in the running Hydra app's search path when there is one).

    Raises:
        hydra.errors.MissingConfigException: no such model yaml (names ``model/<name>``).
    """
    from omegaconf import OmegaConf

    from dkpmv.configs import compose_config

    register_model_schema()
    return OmegaConf.to_object(compose_config(None, [f"+model={name}", f"+gnn={gnn}"]).model)

