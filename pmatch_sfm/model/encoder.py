"""ResNet-FPN encoder E (LoFTR style): features at strides 2, 4 and 8.

Submodule names follow the released checkpoint (``conv1``, ``layer1`` ... ``layer1_outconv2``)
so that the official weights load through a prefix rename only.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import EncoderConfig


class BasicBlock(nn.Module):
    """Two 3x3 conv-BN layers with a residual connection (1x1 conv-BN shortcut on stride)."""

    def __init__(self, in_dim: int, out_dim: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_dim, out_dim, 3, stride=stride, padding=1, bias=False)
        self.conv2 = nn.Conv2d(out_dim, out_dim, 3, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_dim)
        self.bn2 = nn.BatchNorm2d(out_dim)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_dim != out_dim:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_dim, out_dim, 1, stride=stride, bias=False), nn.BatchNorm2d(out_dim)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C_in, H, W)`` -> ``(B, C_out, H / stride, W / stride)``."""
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        shortcut = x if self.downsample is None else self.downsample(x)
        return F.relu(shortcut + y)


def _fpn_merge(width: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(width, width, 3, padding=1, bias=False),
        nn.BatchNorm2d(width),
        nn.LeakyReLU(),
        nn.Conv2d(width, out_dim, 3, padding=1, bias=False),
    )


class ResNetFPN(nn.Module):
    """Encoder E: ``image (B,3,H,W) -> {2: (B,w2,H/2,W/2), 4: (B,w4,H/4,W/4), 8: (B,w8,H/8,W/8)}``.

    H and W must be multiples of 8. The stem output (stride 2, before ``layer1``) is where pMIM
    applies its mask: :meth:`stem` and :meth:`pyramid` split the forward pass there.
    """

    def __init__(self, config: EncoderConfig) -> None:
        super().__init__()
        w2, w4, w8 = config.widths
        k = config.stem_kernel
        self.conv1 = nn.Conv2d(3, w2, k, stride=2, padding=k // 2, bias=False)
        self.bn1 = nn.BatchNorm2d(w2)
        self.layer1 = self._stage(w2, w2, 1, config.blocks_per_stage)
        self.layer2 = self._stage(w2, w4, 2, config.blocks_per_stage)
        self.layer3 = self._stage(w4, w8, 2, config.blocks_per_stage)
        self.layer3_outconv = nn.Conv2d(w8, w8, 1, bias=False)
        self.layer2_outconv = nn.Conv2d(w4, w8, 1, bias=False)
        self.layer2_outconv2 = _fpn_merge(w8, w4)
        self.layer1_outconv = nn.Conv2d(w2, w4, 1, bias=False)
        self.layer1_outconv2 = _fpn_merge(w4, w2)

    @staticmethod
    def _stage(in_dim: int, out_dim: int, stride: int, blocks: int) -> nn.Sequential:
        layers = [BasicBlock(in_dim, out_dim, stride)]
        layers += [BasicBlock(out_dim, out_dim, 1) for _ in range(blocks - 1)]
        return nn.Sequential(*layers)

    def stem(self, image: torch.Tensor) -> torch.Tensor:
        """Stride-2 stem features ``(B, w2, H/2, W/2)`` of a normalised image."""
        return F.relu(self.bn1(self.conv1(image)))

    def pyramid(self, stem: torch.Tensor) -> dict[int, torch.Tensor]:
        """Residual stages and FPN top-down pathway on stem features."""
        x2 = self.layer1(stem)
        x4 = self.layer2(x2)
        x8 = self.layer3(x4)
        out8 = self.layer3_outconv(x8)
        out4 = self.layer2_outconv2(self.layer2_outconv(x4) + _upsample2x(out8))
        out2 = self.layer1_outconv2(self.layer1_outconv(x2) + _upsample2x(out4))
        return {2: out2, 4: out4, 8: out8}

    def forward(self, image: torch.Tensor) -> dict[int, torch.Tensor]:
        """Features ``{2, 4, 8: (B, C_s, H / s, W / s)}`` of normalised images ``(B, 3, H, W)``."""
        return self.pyramid(self.stem(image))


def _upsample2x(x: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=True)
