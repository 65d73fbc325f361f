"""Configs of the CenterNet detector: the architecture / targets / loss
(:class:`CenterNetConfig`) and the input normalisation stored in every checkpoint
(:class:`PreprocessConfig`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

__all__ = ["OUTPUT_STRIDE", "CenterNetConfig", "PreprocessConfig", "config_dict"]

#: Stride of the output grid (input pixels per output cell).
OUTPUT_STRIDE = 4


@dataclass
class CenterNetConfig:
    """Architecture, target encoding and loss of :class:`CenterNet`.

    Attributes:
        in_channels: 1 (grayscale input) or 3 (RGB).
        num_classes: heatmap channels (1: one detector per object type).
        stem_width: channels of the stride-2 stem.
        widths: channels of the stages at strides 4, 8, 16, 32.
        depths: residual blocks per stage (the first one downsamples).
        kernel_size: depthwise kernel of the backbone blocks (odd).
        fpn_width: channels of the top-down pathway (and of the stride-4 features).
        head_width: channels of each head trunk.
        gaussian_alpha: heatmap sigma = alpha x (box side in cells) / 6, per axis.
        min_sigma: lower bound of sigma, cells.
        ignore_level: ignore boxes zero the heatmap loss where their Gaussian > this.
        reg_level: size / offset are regressed where an object's Gaussian >= this (1.0 =
            the centre cell only, as CenterNet).
        focal_alpha, focal_beta: exponents of the penalty-reduced focal loss.
        heatmap_weight, size_weight, offset_weight, shift_weight: loss weights (shift:
            ``center="origin"`` only).
        prior_prob: initial heatmap probability (bias init, CenterNet's -2.19 for 0.1).
        size_divisor: input H and W are padded to a multiple of this (the coarsest stride).
        center: the point each object's heatmap peak marks: "box" (the centre of its
            visible box, CenterNet's) or "origin" (the projection of its object-frame
            origin, which does not move when part of the object is hidden; a third head,
            ``shift``, then regresses the visible box's centre from that point).
    """

    in_channels: int = 1
    num_classes: int = 1
    stem_width: int = 16
    widths: tuple[int, int, int, int] = (32, 64, 96, 128)
    depths: tuple[int, int, int, int] = (2, 3, 3, 2)
    kernel_size: int = 5
    fpn_width: int = 48
    head_width: int = 48
    gaussian_alpha: float = 0.54
    min_sigma: float = 0.5
    ignore_level: float = 0.05
    reg_level: float = 0.3
    focal_alpha: float = 2.0
    focal_beta: float = 4.0
    heatmap_weight: float = 1.0
    size_weight: float = 1.0
    offset_weight: float = 1.0
    shift_weight: float = 1.0
    prior_prob: float = 0.1
    size_divisor: int = 32
    center: str = "box"

    def __post_init__(self) -> None:
        self.widths = tuple(int(w) for w in self.widths)
        self.depths = tuple(int(d) for d in self.depths)
        if self.in_channels not in (1, 3):
            raise ValueError(f"CenterNetConfig.in_channels: expected 1 or 3, got "
                             f"{self.in_channels}")
        if len(self.widths) != 4 or len(self.depths) != 4:
            raise ValueError(f"CenterNetConfig.widths / depths: expected 4 stages (strides 4, "
                             f"8, 16, 32), got {self.widths} / {self.depths}")
        if min(self.depths) < 1 or min(self.widths) < 1:
            raise ValueError(f"CenterNetConfig.depths / widths: expected >= 1, got "
                             f"{self.depths} / {self.widths}")
        if self.kernel_size < 1 or self.kernel_size % 2 == 0:
            raise ValueError(f"CenterNetConfig.kernel_size: expected odd >= 1, got "
                             f"{self.kernel_size}")
        for name in ("num_classes", "stem_width", "fpn_width", "head_width"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"CenterNetConfig.{name}: expected >= 1, got "
                                 f"{getattr(self, name)}")
        if self.size_divisor % 32:
            raise ValueError(f"CenterNetConfig.size_divisor: expected a multiple of 32 (the "
                             f"coarsest stride), got {self.size_divisor}")
        if not 0.0 < self.prior_prob < 1.0:
            raise ValueError(f"CenterNetConfig.prior_prob: expected in (0, 1), got "
                             f"{self.prior_prob}")
        if not 0.0 < self.reg_level <= 1.0:
            raise ValueError(f"CenterNetConfig.reg_level: expected in (0, 1], got "
                             f"{self.reg_level}")
        if self.center not in ("box", "origin"):
            raise ValueError(f"CenterNetConfig.center: expected 'box' or 'origin', got "
                             f"{self.center!r}")
        if not self.gaussian_alpha > 0 or not self.min_sigma > 0:
            raise ValueError("CenterNetConfig.gaussian_alpha / min_sigma: expected > 0")

    @classmethod
    def from_dict(cls, d: dict) -> CenterNetConfig:
        """Inverse of ``asdict`` (unknown keys raise, naming them)."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"CenterNetConfig: unknown key(s) {unknown}")
        return cls(**dict(d))


@dataclass
class PreprocessConfig:
    """How images become network input (stored in every checkpoint).

    Attributes:
        grayscale: convert RGB to gray (1 input channel); False feeds RGB (3 channels).
        mean, std: input = (intensity / 255 - mean) / std.
        size_divisor: images are zero-padded bottom/right to a multiple of this.
        train_width: image width (px) the training set was rendered at; a detector resizes
            an image of another width to it (e.g. full-resolution 1280 px ROBI views for a
            model trained on 640 px renders). None = never resize.
    """

    grayscale: bool = True
    mean: float = 0.5
    std: float = 0.25
    size_divisor: int = 32
    train_width: int | None = None

    @property
    def channels(self) -> int:
        return 1 if self.grayscale else 3


def config_dict(config: CenterNetConfig) -> dict:
    """``asdict`` of a config (tuples as lists: checkpoint-friendly)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()}
