"""KeypointNet-SAT: dense keypoint localisation by progressive binary codes (DESIGN.md §4).

Pipeline for a batch of crops (B, 3, S, S):

1. ResNet backbone -> maps at strides 4..32; skip decoder -> maps at strides 16, 8, 4.
2. Initial node features: a 1x1 conv maps the stride-32 map (or, ``embed_stride``, a
   finer decoder map for small crops) to N channels; keypoint i's own map, flattened and
   linearly projected to d, is its embedding (plus an
   optional MLP encoding of its normalised 3D position). GNN layers over the static kNN
   keypoint graph; a head predicts the ROI bit and the first b bits of x and y.
3. Refinement stage s (current level l = b + s): sample decoder features (bilinear) at the
   centre of each keypoint's current cell on the 2^l grid, from the decoder map whose
   stride matches the next cell size; fuse with the node features; GNN layers; predict
   one more x bit and one more y bit.
4. Decode the L bits to a crop-pixel location: the centre of the thresholded bits' cell
   (``config.decoding="hard"``) or the expected cell centre under the bit probabilities
   (``"expectation"``).

The current cell comes from the network's own thresholded bits, or (training mode with
``config.teacher_forcing``) from the ground-truth codes passed as ``teacher_codes``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from dkpmv.models.backbone import ResNetBackbone, SkipDecoder
from dkpmv.models.codes_torch import (
    bits_to_indices,
    cell_centres,
    decode_codes,
    expected_locations,
)
from dkpmv.models.config import KeypointNetConfig
from dkpmv.models.gnn import knn_graph, make_gnn_layer, normalise_keypoints

__all__ = ["KeypointNetOutput", "KeypointNetSAT", "bit_confidence"]


@dataclass
class KeypointNetOutput:
    """Network outputs for B crops and N keypoints (crop pixels, S = crop size).

    Attributes:
        roi_logits: (B, N) logit that the keypoint projects inside the crop.
        bit_logits: (B, N, 2, L) logits of the x/y cell-index bits, MSB first.
        keypoints_crop: (B, N, 2) float32 crop-pixel locations decoded as
            ``config.decoding`` says (the centre of the network's own hard bits' cell, or
            the expected cell centre; no gradient).
        confidence: (B, N) in [0, 1]: ROI probability times the geometric mean over the
            2L bits of max(p, 1 - p) (no gradient).
        mask_logits: (B, 2, S/4, S/4) visible/full object mask logits, or None.
        bits: (B, N, 2, L) float32 hard bits (the network's own, thresholded at logit 0).
        sample_points: per refinement stage, (B, N, 2) crop pixels where decoder features
            were sampled (the current cell centres; teacher-forced cells in training).
    """

    roi_logits: torch.Tensor
    bit_logits: torch.Tensor
    keypoints_crop: torch.Tensor
    confidence: torch.Tensor
    mask_logits: torch.Tensor | None
    bits: torch.Tensor
    sample_points: list[torch.Tensor]

    @property
    def roi_prob(self) -> torch.Tensor:
        """(B, N) ROI-bit probability."""
        return torch.sigmoid(self.roi_logits)


def bit_confidence(roi_logits: torch.Tensor, bit_logits: torch.Tensor) -> torch.Tensor:
    """(B, N) confidence: sigmoid(roi) * geometric mean of max(p, 1 - p) over the 2L bits.

    max(p, 1 - p) = sigmoid(|logit|), so log of it is -softplus(-|logit|) (stable).
    """
    log_bit = -F.softplus(-bit_logits.abs())  # (B, N, 2, L)
    return torch.sigmoid(roi_logits) * log_bit.mean(dim=(-2, -1)).exp()


def _refine_stride(cell_px: float, strides: list[int]) -> int:
    """The coarsest decoder stride no larger than ``cell_px`` (else the finest)."""
    fitting = [s for s in strides if s <= cell_px]
    return max(fitting) if fitting else min(strides)


class _Head(nn.Module):
    """Per-node MLP d -> d -> out (shared over nodes)."""

    def __init__(self, dim: int, out: int):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, dim), nn.LeakyReLU(0.2), nn.Linear(dim, out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class _Fuse(nn.Module):
    """[node features, sampled image features, cell centre] -> d: Linear -> BN -> LeakyReLU."""

    def __init__(self, cin: int, dim: int):
        super().__init__()
        self.lin = nn.Linear(cin, dim, bias=False)
        self.bn = nn.BatchNorm1d(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.bn(self.lin(x).transpose(1, 2)).transpose(1, 2)
        return F.leaky_relu(y, 0.2)


class _RefineStage(nn.Module):
    def __init__(self, config: KeypointNetConfig, feat_channels: int, stride: int, level: int):
        super().__init__()
        d = config.node_dim
        self.stride = stride
        self.level = level  # bits known before this stage
        self.fuse = _Fuse(d + feat_channels + 2, d)
        self.gnn = nn.ModuleList(
            make_gnn_layer(config.gnn, d, config.num_heads)
            for _ in range(config.refine_gnn_layers)
        )
        self.head = _Head(d, 2)


class KeypointNetSAT(nn.Module):
    """CNN + keypoint-graph network predicting N keypoints' binary cell codes per crop.

    Args:
        config: the architecture.
        keypoints_3d: (N, 3) model keypoints in mm (object frame), N = config.num_keypoints.
            Stored as buffers with the kNN graph, so a state dict carries them.
    """

    def __init__(self, config: KeypointNetConfig, keypoints_3d: np.ndarray | torch.Tensor):
        super().__init__()
        if isinstance(keypoints_3d, torch.Tensor):
            keypoints_3d = keypoints_3d.detach().cpu().numpy()
        kp = np.asarray(keypoints_3d, dtype=np.float64)
        if kp.shape != (config.num_keypoints, 3):
            raise ValueError(
                f"keypoints_3d: expected shape ({config.num_keypoints}, 3) "
                f"(config.num_keypoints), got {kp.shape}"
            )
        self.config = config
        n, d = config.num_keypoints, config.node_dim
        self.register_buffer("keypoints_3d", torch.as_tensor(kp, dtype=torch.float32))
        self.register_buffer(
            "keypoints_norm", torch.as_tensor(normalise_keypoints(kp), dtype=torch.float32)
        )
        self.register_buffer("neighbours", torch.as_tensor(knn_graph(kp, config.knn)))

        self.backbone = ResNetBackbone(
            config.in_channels, config.stem_width, config.widths, config.blocks
        )
        self.decoder = SkipDecoder(self.backbone.out_channels, config.decoder_widths)
        coarse = config.crop_size // config.embed_stride
        embed_channels = (self.backbone.out_channels[-1] if config.embed_stride == 32
                          else self.decoder.out_channels[config.embed_stride])
        self.node_conv = nn.Conv2d(embed_channels, n, 1)
        self.node_proj = nn.Linear(coarse * coarse, d)
        self.position_mlp = (
            nn.Sequential(nn.Linear(3, d), nn.ReLU(), nn.Linear(d, d))
            if config.position_encoding else None
        )
        self.initial_gnn = nn.ModuleList(
            make_gnn_layer(config.gnn, d, config.num_heads)
            for _ in range(config.initial_gnn_layers)
        )
        self.initial_head = _Head(d, 1 + 2 * config.initial_bits)
        strides = sorted(self.decoder.out_channels)
        stages = []
        for level in range(config.initial_bits, config.levels):
            next_cell = config.crop_size / 2 ** (level + 1)
            stride = _refine_stride(next_cell, strides)
            stages.append(_RefineStage(config, self.decoder.out_channels[stride], stride, level))
        self.refine = nn.ModuleList(stages)
        self.mask_head = (
            nn.Conv2d(self.decoder.out_channels[4], 2, 1) if config.mask_head else None
        )

    @property
    def num_keypoints(self) -> int:
        return self.config.num_keypoints

    def _gnn(self, layers: nn.ModuleList, x: torch.Tensor) -> torch.Tensor:
        for layer in layers:
            x = layer(x, self.neighbours)
        return x

    def _sample(self, fmap: torch.Tensor, uv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Bilinear features (B, N, C) at crop pixels uv (B, N, 2) and their [-1, 1] coords."""
        s = self.config.crop_size
        grid = (uv + 0.5) * (2.0 / s) - 1.0  # align_corners=False: crop extent [-0.5, S-0.5)
        # float32 on both sides: a bfloat16 grid would be off by up to ~S/256 px.
        feats = F.grid_sample(
            fmap.float(), grid[:, :, None, :].float(), mode="bilinear",
            padding_mode="border", align_corners=False,
        )  # (B, C, N, 1)
        return feats[..., 0].transpose(1, 2), grid

    def forward(self, images: torch.Tensor, teacher_codes: torch.Tensor | None = None
                ) -> KeypointNetOutput:
        """Predict keypoint codes.

        Args:
            images: (B, 3, S, S) normalised crops (``to_network_input``).
            teacher_codes: (B, N, 2, L) ground-truth bits, used to place the refinement
                samples only when ``config.teacher_forcing`` is set and the module is in
                training mode; ignored otherwise (so validation stays honest).
        """
        cfg = self.config
        b_sz = images.shape[0]
        n, s, nb, levels = cfg.num_keypoints, cfg.crop_size, cfg.initial_bits, cfg.levels
        if images.ndim != 4 or images.shape[1:] != (cfg.in_channels, s, s):
            raise ValueError(
                f"images: expected shape (B, {cfg.in_channels}, {s}, {s}), "
                f"got {tuple(images.shape)}"
            )
        use_teacher = teacher_codes is not None and cfg.teacher_forcing and self.training
        if teacher_codes is not None and teacher_codes.shape != (b_sz, n, 2, levels):
            raise ValueError(
                f"teacher_codes: expected shape ({b_sz}, {n}, 2, {levels}), "
                f"got {tuple(teacher_codes.shape)}"
            )

        feats = self.backbone(images)
        dec = self.decoder(feats)

        embed_map = feats[-1] if cfg.embed_stride == 32 else dec[cfg.embed_stride]
        emb = self.node_conv(embed_map).flatten(2)  # (B, N, h*w)
        x = self.node_proj(emb)
        if self.position_mlp is not None:
            x = x + self.position_mlp(self.keypoints_norm)
        x = self._gnn(self.initial_gnn, x)
        out0 = self.initial_head(x)  # (B, N, 1 + 2b)
        roi_logits = out0[..., 0]
        logits = [out0[..., 1:].reshape(b_sz, n, 2, nb)]
        own_bits = (logits[0] > 0).to(torch.float32)

        sample_points = []
        for stage in self.refine:
            level = stage.level
            cur = teacher_codes[..., :level] if use_teacher else own_bits
            uv = cell_centres(bits_to_indices(cur.detach()), level, s)  # (B, N, 2)
            sampled, grid = self._sample(dec[stage.stride], uv)
            x = stage.fuse(torch.cat([x, sampled.to(x.dtype), grid.to(x.dtype)], dim=-1))
            x = self._gnn(stage.gnn, x)
            new = stage.head(x)[..., None]  # (B, N, 2, 1)
            logits.append(new)
            own_bits = torch.cat([own_bits, (new > 0).to(torch.float32)], dim=-1)
            sample_points.append(uv)

        bit_logits = torch.cat(logits, dim=-1)
        with torch.no_grad():
            keypoints = (expected_locations(bit_logits, s) if cfg.decoding == "expectation"
                         else decode_codes(own_bits, s))
            confidence = bit_confidence(roi_logits.float(), bit_logits.float())
        mask_logits = self.mask_head(dec[4]) if self.mask_head is not None else None
        return KeypointNetOutput(
            roi_logits=roi_logits,
            bit_logits=bit_logits,
            keypoints_crop=keypoints,
            confidence=confidence,
            mask_logits=mask_logits,
            bits=own_bits,
            sample_points=sample_points,
        )
