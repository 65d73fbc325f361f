"""ResNet-style backbone and a light skip-connection decoder, written in the project.

No pretrained weights exist here (nothing can be downloaded) and torchvision is not a
dependency, so the backbone is a plain ResNet-18/34 layout with configurable widths and
depths, trained from scratch.

Shapes: images (B, C, S, S) -> backbone maps at strides 4, 8, 16, 32
(B, widths[i], S/4/2^i, S/4/2^i) -> decoder maps at strides 16, 8, 4.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["BasicBlock", "ResNetBackbone", "SkipDecoder", "conv_bn_relu"]


def conv_bn_relu(cin: int, cout: int, kernel: int = 3, stride: int = 1) -> nn.Sequential:
    """Conv (no bias) -> BatchNorm -> ReLU, 'same' padding."""
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel, stride=stride, padding=kernel // 2, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class BasicBlock(nn.Module):
    """ResNet basic block: two 3x3 convs with BN and an identity (or 1x1 projection) skip."""

    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        # Zero-init the last BN scale so each residual block starts as the identity.
        nn.init.zeros_(self.bn2.weight)
        self.skip: nn.Module = nn.Identity()
        if stride != 1 or cin != cout:
            self.skip = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride=stride, bias=False), nn.BatchNorm2d(cout)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)), inplace=True)
        y = self.bn2(self.conv2(y))
        return F.relu(y + self.skip(x), inplace=True)


class ResNetBackbone(nn.Module):
    """Stem (7x7/2 conv + 3x3/2 max-pool) and four residual stages at strides 4, 8, 16, 32."""

    def __init__(self, in_channels: int, stem_width: int, widths: Sequence[int],
                 blocks: Sequence[int]):
        super().__init__()
        self.stem = nn.Sequential(
            conv_bn_relu(in_channels, stem_width, kernel=7, stride=2),
            nn.MaxPool2d(3, stride=2, padding=1),
        )
        stages = []
        cin = stem_width
        for i, (width, depth) in enumerate(zip(widths, blocks)):
            layers = [BasicBlock(cin, width, stride=1 if i == 0 else 2)]
            layers += [BasicBlock(width, width) for _ in range(depth - 1)]
            stages.append(nn.Sequential(*layers))
            cin = width
        self.stages = nn.ModuleList(stages)
        self.out_channels = list(widths)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        """(B, C, S, S) -> [c2, c3, c4, c5] at strides 4, 8, 16, 32."""
        x = self.stem(images)
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        return feats


class SkipDecoder(nn.Module):
    """Upsample the stride-32 map to strides 16, 8, 4, fusing the backbone skip at each.

    Each step: bilinear x2 upsampling, concatenation with the backbone map of that stride,
    3x3 conv -> BN -> ReLU.
    """

    def __init__(self, backbone_channels: Sequence[int], widths: Sequence[int]):
        super().__init__()
        c2, c3, c4, c5 = backbone_channels
        d16, d8, d4 = widths
        self.fuse16 = conv_bn_relu(c5 + c4, d16)
        self.fuse8 = conv_bn_relu(d16 + c3, d8)
        self.fuse4 = conv_bn_relu(d8 + c2, d4)
        self.out_channels = {16: d16, 8: d8, 4: d4}

    @staticmethod
    def _up_cat(x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return torch.cat([x, skip], dim=1)

    def forward(self, feats: Sequence[torch.Tensor]) -> dict[int, torch.Tensor]:
        """[c2, c3, c4, c5] -> {16: (B, d16, S/16, S/16), 8: ..., 4: (B, d4, S/4, S/4)}."""
        c2, c3, c4, c5 = feats
        p16 = self.fuse16(self._up_cat(c5, c4))
        p8 = self.fuse8(self._up_cat(p16, c3))
        p4 = self.fuse4(self._up_cat(p8, c2))
        return {16: p16, 8: p8, 4: p4}
