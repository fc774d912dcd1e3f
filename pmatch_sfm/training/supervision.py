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
        plane: ``(B, H, W)`` int64 plane id: pixels with one id >= 0 are co-planar; -1 = unknown.
        known: ``(B, H, W)`` bool, whether ``valid`` is known there (sparse ground truth knows
            only its observations; ``None``: everywhere); the certainty loss sees only known pixels.
    """

    warp: torch.Tensor
    valid: torch.Tensor
    plane: torch.Tensor
    known: torch.Tensor | None = None


def at_resolution(truth: DenseTruth, size_hw: tuple[int, int]) -> DenseTruth:
    """Ground truth at the pixel centres of a coarser grid.

    The warp is interpolated bilinearly; a coarse pixel is valid (known) only if every
    full-resolution pixel the interpolation reads is valid (known) and all carry one plane id
    (zero variance of the interpolated ids; all -1 counts as one), so that no interpolation
    crosses an occlusion boundary.
    """
    if tuple(truth.warp.shape[1:3]) == tuple(size_hw):
        return truth
    b = truth.warp.shape[0]
    grid = normalized_grid(*size_hw, device=truth.warp.device).expand(b, -1, -1, -1)

    def sample(x: torch.Tensor) -> torch.Tensor:
        return F.grid_sample(x, grid.to(x.dtype), mode="bilinear", align_corners=False)

    warp = sample(truth.warp.permute(0, 3, 1, 2)).permute(0, 2, 3, 1)
    valid = sample(truth.valid[:, None].float())[:, 0] > 0.999
    known = None if truth.known is None else sample(truth.known[:, None].float())[:, 0] > 0.999
    plane = truth.plane[:, None].double()
    mean, mean_sq = sample(plane)[:, 0], sample(plane * plane)[:, 0]
    valid &= (mean_sq - mean * mean) < 1e-6
    return DenseTruth(warp, valid, mean.round().long(), known)


SCALES = (8, 4, 2, 1)


def truths_from_sample(sample: dict[str, torch.Tensor], side: str, size_hw: tuple[int, int]) -> dict[int, DenseTruth]:
    """Per-scale ground truth of direction ``side`` -> other (``side`` is "0" or "1").

    A batch (or one sample, without the batch dimension) holds ``warp{side}to{other}``,
    ``valid{side}``, ``plane{side}`` and optionally ``known{side}`` at full resolution; keys with
    an ``@{s}`` suffix, where present, give the truth at stride ``s`` directly (sparse data) and
    are used instead of :func:`at_resolution`.
    """
    other = "1" if side == "0" else "0"

    def truth(suffix: str) -> DenseTruth:
        return DenseTruth(sample[f"warp{side}to{other}{suffix}"], sample[f"valid{side}{suffix}"],
                          sample[f"plane{side}{suffix}"], sample.get(f"known{side}{suffix}"))

    full = truth("")
    return {s: truth(f"@{s}") if f"valid{side}@{s}" in sample
            else at_resolution(full, (size_hw[0] // s, size_hw[1] // s)) for s in SCALES}


def with_scales(sample: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """``sample`` (one pair, no batch dimension) with ``@{s}`` truth keys for s = 8, 4, 2.

    ``known`` maps are added too, so that samples of any source batch together.
    """
    out = dict(sample)
    size_hw = tuple(sample["image0"].shape[-2:])
    batched = {k: v[None] for k, v in sample.items() if not k.startswith("image")}
    for side in ("0", "1"):
        other = "1" if side == "0" else "0"
        out.setdefault(f"known{side}", torch.ones_like(sample[f"valid{side}"]))
        batched[f"known{side}"] = out[f"known{side}"][None]
        for scale, truth in truths_from_sample(batched, side, size_hw).items():
            if scale == 1:
                continue
            out[f"warp{side}to{other}@{scale}"] = truth.warp[0]
            out[f"valid{side}@{scale}"] = truth.valid[0]
            out[f"plane{side}@{scale}"] = truth.plane[0]
            out[f"known{side}@{scale}"] = (torch.ones_like(truth.valid) if truth.known is None else truth.known)[0]
    return out


def coarse_match_targets(truth: DenseTruth, support_hw: tuple[int, int]) -> torch.Tensor:
    """Index of the support stride-8 cell matched by each source stride-8 cell, ``(B, N0)``.

    ``truth`` must be at the source's stride-8 resolution; invalid cells get -1.
    """
    h, w = support_hw
    col = ((truth.warp[..., 0] + 1) * 0.5 * w).floor().long().clamp_(0, w - 1)
    row = ((truth.warp[..., 1] + 1) * 0.5 * h).floor().long().clamp_(0, h - 1)
    target = row * w + col
    return torch.where(truth.valid, target, torch.full_like(target, -1)).flatten(1)
