"""Ground truth at the model's scales, and the coarse matches of the global matching loss."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ..coordinates import normalized_grid


@dataclass(frozen=True)
class DenseTruth:
    """Ground truth of one direction at one resolution.

    Attributes:
        warp: ``(B, H, W, 2)`` normalised target coordinates of each source pixel centre.
        valid: ``(B, H, W)`` bool, the pixel is co-visible.
        plane: ``(B, H, W)`` int64 plane id (pixels with one id are co-planar).
    """

    warp: torch.Tensor
    valid: torch.Tensor
    plane: torch.Tensor


def at_resolution(truth: DenseTruth, size_hw: tuple[int, int]) -> DenseTruth:
    """Ground truth at the pixel centres of a coarser grid.

    The warp is interpolated bilinearly; a coarse pixel is valid only if every full-resolution
    pixel the interpolation reads is valid and all lie on one plane (zero variance of the
    interpolated plane ids), so that no interpolation crosses an occlusion boundary.
    """
    if tuple(truth.warp.shape[1:3]) == tuple(size_hw):
        return truth
    b = truth.warp.shape[0]
    grid = normalized_grid(*size_hw, device=truth.warp.device).expand(b, -1, -1, -1)

    def sample(x: torch.Tensor) -> torch.Tensor:
        return F.grid_sample(x, grid.to(x.dtype), mode="bilinear", align_corners=False)

    warp = sample(truth.warp.permute(0, 3, 1, 2)).permute(0, 2, 3, 1)
    valid = sample(truth.valid[:, None].float())[:, 0] > 0.999
    plane = truth.plane[:, None].double()
    mean, mean_sq = sample(plane)[:, 0], sample(plane * plane)[:, 0]
    valid &= (mean_sq - mean * mean) < 1e-6
    return DenseTruth(warp, valid, mean.round().long())


def coarse_match_targets(truth: DenseTruth, support_hw: tuple[int, int]) -> torch.Tensor:
    """Index of the support stride-8 cell matched by each source stride-8 cell, ``(B, N0)``.

    ``truth`` must be at the source's stride-8 resolution; invalid cells get -1.
    """
    h, w = support_hw
    col = ((truth.warp[..., 0] + 1) * 0.5 * w).floor().long().clamp_(0, w - 1)
    row = ((truth.warp[..., 1] + 1) * 0.5 * h).floor().long().clamp_(0, h - 1)
    target = row * w + col
    return torch.where(truth.valid, target, torch.full_like(target, -1)).flatten(1)
