"""The CenterNet network: a stride-2 3x3 stem, four stages of depthwise-separable residual
blocks (strides 4, 8, 16, 32), a top-down FPN to stride 4 and two light head trunks
(heatmap; size + offset). About 0.12 M parameters and 0.87 GFLOP (2 x multiply-adds) for
a 640 x 512 view."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from dkpmv.detection.centernet.config import CenterNetConfig

__all__ = ["CenterNet", "CenterNetOutput", "ConvBN", "DSBlock"]


class ConvBN(nn.Module):
    """Conv2d (no bias) + BatchNorm (+ ReLU); :meth:`fuse` folds the BN into the conv."""

    def __init__(self, cin: int, cout: int, k: int = 1, stride: int = 1, groups: int = 1,
                 act: bool = True) -> None:
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, k, stride, k // 2, groups=groups, bias=False)
        self.bn: nn.Module = nn.BatchNorm2d(cout)
        self.act = nn.ReLU(inplace=True) if act else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.bn(self.conv(x)))

    @torch.no_grad()
    def fuse(self) -> None:
        """Fold the (eval-mode) BatchNorm into the conv's weight and a bias."""
        if not isinstance(self.bn, nn.BatchNorm2d):
            return
        bn, conv = self.bn, self.conv
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        fused = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride,
                          conv.padding, groups=conv.groups, bias=True).to(conv.weight.device)
        fused.weight.copy_(conv.weight * scale[:, None, None, None])
        fused.bias.copy_(bn.bias - bn.running_mean * scale)
        self.conv, self.bn = fused, nn.Identity()


class DSBlock(nn.Module):
    """Depthwise k x k (stride s) -> pointwise 1x1, BN + ReLU each; residual when the shape
    is kept."""

    def __init__(self, cin: int, cout: int, stride: int = 1, k: int = 5) -> None:
        super().__init__()
        self.dw = ConvBN(cin, cin, k, stride, groups=cin)
        self.pw = ConvBN(cin, cout, 1, act=False)
        self.residual = stride == 1 and cin == cout
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.pw(self.dw(x))
        return self.act(y + x if self.residual else y)


@dataclass
class CenterNetOutput:
    """Raw head outputs at stride 4 (Hf = H / 4, Wf = W / 4).

    Fields:
        heatmap: (B, num_classes, Hf, Wf) centre logits.
        size: (B, 2, Hf, Wf) log(w / R), log(h / R).
        offset: (B, 2, Hf, Wf) centre offset in its cell (x, y), nominally [0, 1).
        shift: (B, 2, Hf, Wf) visible-box centre minus the peak's point, cells (only with
            ``center="origin"``; None otherwise).
    """

    heatmap: torch.Tensor
    size: torch.Tensor
    offset: torch.Tensor
    shift: torch.Tensor | None = None


class CenterNet(nn.Module):
    """The detector network (module docstring); ``forward(x) -> CenterNetOutput``."""

    def __init__(self, config: CenterNetConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or CenterNetConfig()
        k = cfg.kernel_size
        self.stem = ConvBN(cfg.in_channels, cfg.stem_width, 3, 2)
        stages, cin = [], cfg.stem_width
        for width, depth in zip(cfg.widths, cfg.depths):
            blocks = [DSBlock(cin, width, 2, k)] + [DSBlock(width, width, 1, k)
                                                    for _ in range(depth - 1)]
            stages.append(nn.Sequential(*blocks))
            cin = width
        self.stages = nn.ModuleList(stages)
        F_ = cfg.fpn_width
        self.lateral = nn.ModuleList([ConvBN(w, F_, 1, act=False) for w in cfg.widths])
        self.smooth = nn.ModuleList([DSBlock(F_, F_, 1, 3) for _ in cfg.widths[:-1]])
        H = cfg.head_width
        self.heat_trunk = DSBlock(F_, H, 1, 3)
        self.reg_trunk = DSBlock(F_, H, 1, 3)
        self.heat_out = nn.Conv2d(H, cfg.num_classes, 1)
        self.reg_out = nn.Conv2d(H, 6 if cfg.center == "origin" else 4, 1)
        nn.init.constant_(self.heat_out.bias, -math.log((1 - cfg.prior_prob) / cfg.prior_prob))
        nn.init.normal_(self.reg_out.weight, std=1e-3)
        nn.init.constant_(self.reg_out.bias, 0.0)
        with torch.no_grad():  # start at offset 0.5 (cell centre) and ~8-cell boxes
            self.reg_out.bias[:2] = math.log(8.0)
            self.reg_out.bias[2:4] = 0.5

    def forward(self, x: torch.Tensor) -> CenterNetOutput:
        """x: (B, in_channels, H, W), H and W multiples of 32 -> stride-4 outputs."""
        if x.ndim != 4 or x.shape[1] != self.config.in_channels:
            raise ValueError(f"x: expected shape (B, {self.config.in_channels}, H, W), got "
                             f"{tuple(x.shape)}")
        if x.shape[-1] % 32 or x.shape[-2] % 32:
            raise ValueError(f"x: H and W must be multiples of 32 (pad with "
                             f"preprocess_images), got {tuple(x.shape[-2:])}")
        feats, y = [], self.stem(x)
        for stage in self.stages:
            y = stage(y)
            feats.append(y)
        p = self.lateral[-1](feats[-1])
        for i in range(len(feats) - 2, -1, -1):
            p = self.lateral[i](feats[i]) + F.interpolate(p, scale_factor=2.0, mode="nearest")
            p = self.smooth[i](p)
        reg = self.reg_out(self.reg_trunk(p))
        return CenterNetOutput(heatmap=self.heat_out(self.heat_trunk(p)), size=reg[:, :2],
                               offset=reg[:, 2:4], shift=reg[:, 4:] if reg.shape[1] > 4 else None)

    def fuse(self) -> CenterNet:
        """Fold every BatchNorm into its conv (inference only; call after ``eval()``)."""
        for m in self.modules():
            if isinstance(m, ConvBN):
                m.fuse()
        return self
