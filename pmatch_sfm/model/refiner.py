"""Depth-wise convolutional refiners R (DKM style) and the local correlation they consume.

Each block is a ``k x k`` grouped conv (groups = input channels), BatchNorm, ReLU and a 1x1
conv. Because the spatial kernels act per channel, the pMIM pretext refiner R' (single-view
input) is a sub-graph of R, which makes the paper's weight transfer possible. In eval mode each
BatchNorm is folded into its grouped conv, and the last block's 1x1 conv into the refiner's 1x1
output conv (:func:`run_blocks`): the same function with fewer passes over the feature maps.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from ..coordinates import normalized_grid


class DepthwiseBlock(nn.Sequential):
    """``k x k`` depth-wise conv (``out_dim`` a multiple of ``in_dim``), BN, ReLU, 1x1 conv.

    In eval mode the BatchNorm is folded into the depth-wise convolution on the fly (the same
    function, one pass over the feature map less).
    """

    def __init__(self, in_dim: int, out_dim: int, kernel_size: int) -> None:
        if out_dim % in_dim:
            raise ValueError(f"depth-wise block needs out_dim ({out_dim}) to be a multiple of "
                             f"in_dim ({in_dim})")
        super().__init__(
            nn.Conv2d(in_dim, out_dim, kernel_size, padding=kernel_size // 2, groups=in_dim),
            nn.BatchNorm2d(out_dim),
            nn.ReLU(inplace=True),
            nn.Conv2d(out_dim, out_dim, 1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C_in, H, W)`` -> ``(B, C_out, H, W)``."""
        return self[3](self.spatial(x))

    def spatial(self, x: torch.Tensor) -> torch.Tensor:
        """The block before its 1x1 conv (depth-wise conv, BN, ReLU): ``(B, C_in, H, W)`` -> ``(B, C_out, H, W)``."""
        conv, norm, relu, _ = self
        if self.training or not isinstance(norm, nn.BatchNorm2d):  # pMIM swaps in per-view norms
            return relu(norm(conv(x)))
        scale = norm.weight * torch.rsqrt(norm.running_var + norm.eps)
        weight = conv.weight * scale.view(-1, 1, 1, 1)
        bias = (conv.bias - norm.running_mean) * scale + norm.bias
        x = F.conv2d(x, weight, bias, padding=conv.padding, groups=conv.groups)
        return F.relu(x, inplace=True)


def run_blocks(blocks: Sequence[DepthwiseBlock], head: nn.Conv2d, x: torch.Tensor) -> torch.Tensor:
    """``head(blocks(x))`` for a 1x1-conv ``head``: ``(B, C_in, H, W)`` -> ``(B, head.out_channels, H, W)``.

    In eval mode the last block's 1x1 conv and the head, two linear maps in a row, are applied
    as their product: the same function, without the widest map of the stack's end (a
    ``C x C`` product per pixel, then ``3 x C``, become one ``3 x C``).
    """
    *first, last = blocks
    for block in first:
        x = block(x)
    if last.training:
        return head(last(x))
    pointwise = last[3]
    head_weight = head.weight.flatten(1)
    weight = (head_weight @ pointwise.weight.flatten(1))[:, :, None, None]
    return F.conv2d(last.spatial(x), weight, head_weight @ pointwise.bias + head.bias)


def concatenate_channels_last(parts: Sequence[torch.Tensor]) -> torch.Tensor:
    """``torch.cat(parts, dim=1)`` of ``(B, C_i, H, W)`` maps, laid out channels-last, written once.

    The convolutions that read it run channels-last; concatenating maps of mixed layouts gives a
    channels-first tensor, which the first convolution would then copy whole. The dtype is the
    parts' promoted one, as for ``torch.cat``.

    Raises:
        ValueError: the parts differ in batch or spatial size.
    """
    first = parts[0]
    if any(part.shape[:1] + part.shape[2:] != first.shape[:1] + first.shape[2:] for part in parts):
        shapes = [tuple(part.shape) for part in parts]
        raise ValueError(f"maps to concatenate must share batch and spatial sizes, got {shapes}")
    channels = sum(part.shape[1] for part in parts)
    dtype = functools.reduce(torch.promote_types, (part.dtype for part in parts))
    out = torch.empty((first.shape[0], channels, *first.shape[2:]), dtype=dtype, device=first.device,
                      memory_format=torch.channels_last)
    start = 0
    for part in parts:
        out[:, start:start + part.shape[1]] = part
        start += part.shape[1]
    return out


def local_correlation(source: torch.Tensor, support: torch.Tensor, warp: torch.Tensor,
                      radius: int) -> torch.Tensor:
    """Correlation of each source feature with a window of support features around its warp.

    Equal to ``<source, grid_sample(support, warp + offset)> / sqrt(C)`` (bilinear, zero padding,
    ``align_corners=False``) for every integer pixel offset of the window. Because bilinear
    sampling is linear and the offsets are whole pixels, the four interpolation weights are the
    same for every offset: the dot products are taken once on the ``(2r+2)^2`` integer lattice
    around the warp and then interpolated, which reads the support 3x less than sampling each
    offset.

    Args:
        source: ``(B, C, H, W)`` source features.
        support: ``(B, C, Hs, Ws)`` support features.
        warp: ``(B, 2, H, W)`` normalised support coordinates of each source pixel.
        radius: the window spans ``(2r+1)^2`` support pixels (of the support feature map).

    Returns:
        ``(B, (2r+1)^2, H, W)``, offsets in row-major order (dy outer, dx inner).
    """
    b, c, h, w = source.shape
    hs, ws = support.shape[-2:]
    # Support pixel coordinates (0 = centre of the first pixel) and bilinear weights.
    u = ((warp[:, 0] + 1) * ws - 1) / 2
    v = ((warp[:, 1] + 1) * hs - 1) / 2
    u0, v0 = u.floor(), v.floor()
    fu, fv = (u - u0).flatten(1), (v - v0).flatten(1)  # (B, HW)
    u0, v0 = u0.long().flatten(1), v0.long().flatten(1)
    # One row per support pixel of every batch item, plus a zero row per item that stands for
    # all out-of-image lattice points.
    rows_per_item = hs * ws + 1
    table = torch.cat([support.flatten(2).transpose(1, 2), support.new_zeros(b, 1, c)], dim=1)
    table = table.reshape(b * rows_per_item, c)
    first_row = (torch.arange(b, device=warp.device) * rows_per_item)[:, None]
    queries = (source.flatten(2).transpose(1, 2) * c ** -0.5).reshape(b * h * w, c)
    side = 2 * radius + 2
    lattice = []
    for dy in range(-radius, radius + 2):
        for dx in range(-radius, radius + 2):
            x, y = u0 + dx, v0 + dy
            valid = (x >= 0) & (x < ws) & (y >= 0) & (y < hs)
            index = first_row + torch.where(valid, y * ws + x, hs * ws)
            lattice.append(_rowwise_dot(table.index_select(0, index.flatten()), queries).view(b, h * w))
    dots = torch.stack(lattice, dim=1).view(b, side, side, h * w)
    fu, fv = fu[:, None, None], fv[:, None, None]
    top = dots[:, :-1, :-1] * (1 - fu) + dots[:, :-1, 1:] * fu
    bottom = dots[:, 1:, :-1] * (1 - fu) + dots[:, 1:, 1:] * fu
    corr = top * (1 - fv) + bottom * fv
    return corr.reshape(b, (side - 1) ** 2, h, w)


def _rowwise_dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``(P, C), (P, C) -> (P,)``.

    A batched matmul is fastest without autograd; with autograd, multiply-and-sum has a much
    cheaper backward (both measured on CPU).
    """
    if torch.is_grad_enabled() and (a.requires_grad or b.requires_grad):
        return (a * b).sum(-1)
    return torch.bmm(a.unsqueeze(1), b.unsqueeze(2)).view(-1)


class ConvRefiner(nn.Module):
    """R at one stride: ``(source, support, warp) -> (certainty delta, displacement)``.

    Input to the blocks: concat[source feature, support feature sampled at the warp (no grad),
    1x1-conv embedding of (warp - source grid), local correlation if ``corr_radius > 0``].
    """

    def __init__(self, in_dim: int, hidden_dim: int, displacement_dim: int, corr_radius: int,
                 hidden_blocks: int, kernel_size: int) -> None:
        super().__init__()
        self.corr_radius = corr_radius
        self.block1 = DepthwiseBlock(in_dim, hidden_dim, kernel_size)
        self.hidden_blocks = nn.Sequential(
            *(DepthwiseBlock(hidden_dim, hidden_dim, kernel_size) for _ in range(hidden_blocks))
        )
        self.out_conv = nn.Conv2d(hidden_dim, 3, 1)
        self.disp_emb = nn.Conv2d(2, displacement_dim, 1)

    def forward(self, source: torch.Tensor, support: torch.Tensor,
                warp: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Certainty delta and displacement of each source pixel.

        Args:
            source: ``(B, C, H, W)`` source features.
            support: ``(B, C, Hs, Ws)`` support features.
            warp: ``(B, 2, H, W)`` current normalised support coordinates (treated as constant).

        Returns:
            certainty logit delta ``(B, 1, H, W)`` and displacement ``(B, 2, H, W)`` (in units
            that the caller scales by ``stride / (4 * support size)``).
        """
        b, _, h, w = source.shape
        warp = warp.detach()
        with torch.no_grad():
            warped = F.grid_sample(support, warp.permute(0, 2, 3, 1), mode="bilinear",
                                   align_corners=False)
        grid = normalized_grid(h, w, device=warp.device, dtype=warp.dtype).permute(2, 0, 1)
        parts = [source, warped, self.disp_emb(warp - grid)]
        if self.corr_radius:
            parts.append(local_correlation(source, support, warp, self.corr_radius))
        out = run_blocks([self.block1, *self.hidden_blocks], self.out_conv, concatenate_channels_last(parts))
        return out[:, :1], out[:, 1:]


class PretextRefiner(nn.Module):
    """R' of pMIM: the depth-wise stack of a :class:`ConvRefiner` on one view's feature alone.

    ``feature (B, C, H, W) -> (B, 3, H, W)`` residual RGB. Its blocks are the sub-graph of
    ``ConvRefiner`` that reads the source-feature channels, which is what makes the paper's
    weight transfer (duplicating the kernels for the warped support feature) possible.
    """

    def __init__(self, in_dim: int, hidden_multiplier: int, hidden_blocks: int, kernel_size: int) -> None:
        super().__init__()
        hidden_dim = in_dim * hidden_multiplier
        self.block1 = DepthwiseBlock(in_dim, hidden_dim, kernel_size)
        self.hidden_blocks = nn.Sequential(
            *(DepthwiseBlock(hidden_dim, hidden_dim, kernel_size) for _ in range(hidden_blocks))
        )
        self.out_conv = nn.Conv2d(hidden_dim, 3, 1)

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        """``(B, C, H, W)`` -> ``(B, 3, H, W)``."""
        return run_blocks([self.block1, *self.hidden_blocks], self.out_conv, feature)
