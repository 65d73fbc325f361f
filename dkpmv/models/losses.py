"""KeypointNet-SAT loss (DESIGN.md §4).

- ROI: BCE on the ROI bit of every keypoint (mean over B x N).
- Codes: per level l, BCE on the x and y bits of the keypoints whose ground-truth ROI bit
  is 1, averaged over those (B x N_in x 2) entries, so every level weighs the same
  whatever the number of in-crop keypoints; the code term is the (weighted) sum over levels.
- Masks (optional): BCE on the visible and full mask logits at stride 4.
- Symmetric objects, optionally (``relabelings``): each crop's ROI and code targets are
  those of the symmetry relabelling under which its loss is smallest (the minimum over the
  group, a per-crop choice without gradient). SAT labels alone jump by a group element
  where two elements tie in the camera frame, and a network trained on them hedges between
  the two there (on the Gear: half a tooth, ~11° about the axis); with the minimum it may
  keep either labelling, which the matcher and the solver resolve per view anyway.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from dkpmv.models.config import LossConfig
from dkpmv.models.keypoint_net import KeypointNetOutput

__all__ = ["LossBreakdown", "keypoint_loss"]


@dataclass
class LossBreakdown:
    """Loss terms (0-dim tensors unless stated).

    Attributes:
        total: the weighted sum to backpropagate.
        roi: ROI-bit BCE.
        code_per_level: (L,) masked code BCE per bit level, MSB first (unweighted).
        mask: visible+full mask BCE, or None when the model has no mask head.
    """

    total: torch.Tensor
    roi: torch.Tensor
    code_per_level: torch.Tensor
    mask: torch.Tensor | None

    @property
    def code(self) -> torch.Tensor:
        """Unweighted sum of the per-level code terms."""
        return self.code_per_level.sum()

    def as_dict(self, prefix: str = "loss/") -> dict[str, float]:
        """Python floats for logging: total, roi, code, code_level_<l> (1-based), mask."""
        out = {
            f"{prefix}total": float(self.total.detach()),
            f"{prefix}roi": float(self.roi.detach()),
            f"{prefix}code": float(self.code.detach()),
        }
        for i, v in enumerate(self.code_per_level.detach().cpu().tolist()):
            out[f"{prefix}code_level_{i + 1}"] = float(v)
        if self.mask is not None:
            out[f"{prefix}mask"] = float(self.mask.detach())
        return out


def _require(batch: Mapping[str, torch.Tensor], key: str, shape: tuple[int, ...]) -> torch.Tensor:
    if key not in batch:
        raise ValueError(f"batch: missing key {key!r} (expected shape {shape})")
    t = batch[key]
    if tuple(t.shape) != shape:
        raise ValueError(f"batch[{key!r}]: expected shape {shape}, got {tuple(t.shape)}")
    return t


def _level_weights(cfg: LossConfig, levels: int, device) -> torch.Tensor:
    if cfg.level_weights is None:
        return torch.ones(levels, device=device)
    lw = torch.as_tensor(list(cfg.level_weights), dtype=torch.float32, device=device)
    if lw.shape != (levels,):
        raise ValueError(f"loss_config.level_weights: expected {levels} weights, got {lw.numel()}")
    return lw


@torch.no_grad()
def best_relabeling(output: KeypointNetOutput, roi: torch.Tensor, codes: torch.Tensor,
                    relabelings: torch.Tensor, cfg: LossConfig) -> torch.Tensor:
    """(B,) per crop, the row m of ``relabelings`` (M, N) whose relabelled targets
    (keypoint n takes keypoint ``relabelings[m, n]``'s labels) give the smallest loss, each
    term normalised per crop as in :func:`keypoint_loss`."""
    roi_m = roi.float()[:, relabelings]  # (B, M, N)
    codes_m = codes.float()[:, relabelings]  # (B, M, N, 2, L)
    roi_l = F.binary_cross_entropy_with_logits(
        output.roi_logits.float()[:, None].expand_as(roi_m), roi_m, reduction="none").mean(-1)
    bce = F.binary_cross_entropy_with_logits(
        output.bit_logits.float()[:, None].expand_as(codes_m), codes_m, reduction="none")
    w = roi_m[..., None, None]
    per_level = (bce * w).sum(dim=(2, 3)) / (2 * roi_m.sum(-1)).clamp_min(1.0)[..., None]
    lw = _level_weights(cfg, per_level.shape[-1], per_level.device)
    total = cfg.roi_weight * roi_l + cfg.code_weight * (per_level * lw).sum(-1)  # (B, M)
    return total.argmin(dim=1)


def keypoint_loss(output: KeypointNetOutput, batch: Mapping[str, torch.Tensor],
                  loss_config: LossConfig | None = None,
                  relabelings: torch.Tensor | None = None) -> LossBreakdown:
    """Loss of ``output`` against a crops batch.

    Args:
        output: the network output for B crops, N keypoints, L levels.
        batch: ``"roi"`` (B, N) in {0, 1}, ``"codes"`` (B, N, 2, L) in {0, 1}, and, when the
            output has masks, ``"mask_visible"`` / ``"mask_full"`` (B, S/4, S/4) in [0, 1].
        loss_config: weights (defaults: all 1).
        relabelings: optional (M, N) long keypoint permutations of the object's symmetry
            group (identity first; a keypoint without a partner keeps its own index): the
            targets of each crop are those of its best relabelling
            (:func:`best_relabeling`), the minimum-over-the-group loss.
    """
    cfg = loss_config or LossConfig()
    b, n, _, levels = output.bit_logits.shape
    roi = _require(batch, "roi", (b, n)).to(output.roi_logits.dtype)
    codes = _require(batch, "codes", (b, n, 2, levels))
    if relabelings is not None:
        if relabelings.ndim != 2 or relabelings.shape[1] != n:
            raise ValueError(f"relabelings: expected shape (M, {n}), got "
                             f"{tuple(relabelings.shape)}")
        perm = relabelings[best_relabeling(output, roi, codes, relabelings, cfg)]  # (B, N)
        roi = torch.gather(roi, 1, perm)
        codes = torch.gather(codes, 1, perm[:, :, None, None].expand_as(codes))

    roi_loss = F.binary_cross_entropy_with_logits(output.roi_logits.float(), roi.float())
    bce = F.binary_cross_entropy_with_logits(
        output.bit_logits.float(), codes.float(), reduction="none"
    )  # (B, N, 2, L)
    weight = roi.float()[:, :, None, None].expand_as(bce)
    denom = weight.sum(dim=(0, 1, 2)).clamp_min(1.0)  # (L,)
    code_per_level = (bce * weight).sum(dim=(0, 1, 2)) / denom
    code_term = (_level_weights(cfg, levels, code_per_level.device) * code_per_level).sum()

    total = cfg.roi_weight * roi_loss + cfg.code_weight * code_term
    mask_loss = None
    if output.mask_logits is not None:
        hm, wm = output.mask_logits.shape[-2:]
        visible = _require(batch, "mask_visible", (b, hm, wm))
        full = _require(batch, "mask_full", (b, hm, wm))
        target = torch.stack([visible, full], dim=1).float()
        mask_loss = F.binary_cross_entropy_with_logits(output.mask_logits.float(), target)
        total = total + cfg.mask_weight * mask_loss
    return LossBreakdown(total=total, roi=roi_loss, code_per_level=code_per_level,
                         mask=mask_loss)
