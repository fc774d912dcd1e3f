"""Sparse, spatially balanced sampling of confident matches from a dense result.

The official code estimates the density of candidate matches with a ``(4N)^2`` kernel matrix
(1.6 GB at N=5000). Here the density of a candidate is the number of candidates that share its
4-D cell (source cell x target cell on a regular grid), computed with a hash in ``O(candidates)``
memory; sampling without replacement with weights ``1 / density`` spreads the matches over both
images.

Before sampling, matches of a symmetric result can be checked for forward-backward consistency
(not in the paper, which samples by certainty alone): following the other direction's warp
from a match's target must lead back to its source.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..coordinates import normalized_grid
from .result import MatchResult, SparseMatches

# Pixels of the working resolution. With small-v0.4 it took the matches within 3 px from 13.5% to
# 35.5% on the Middlebury motorcycle pair and from 6.9% to 28.5% on graf1 -> graf3
# (benchmark_results/cycle_check_small-v0.4_2026-12-14.md); 1.0 was a little more precise but
# starts to thin out the candidates.
DEFAULT_MAX_CYCLE_ERROR = 2.0
DEFAULT_NUM_MATCHES = 5000
"""Matches sampled per pair unless asked otherwise."""
DEFAULT_THRESHOLD = 0.05
"""Certainty below which a dense match is never sampled, unless asked otherwise."""


def check_max_cycle_error(value: float | None) -> None:
    """Raise ``ValueError`` unless ``value`` is a positive number of pixels or ``None`` (check off)."""
    if value is not None and not value > 0:
        raise ValueError(f"max_cycle_error must be positive or None, got {value}")


def cycle_errors(result: MatchResult) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward-backward error of every dense match of a symmetric result.

    For a source pixel ``p`` with match ``q = W01(p)``, the error is ``|W10(q) - p|`` with ``W10``
    sampled bilinearly at ``q``; likewise for image 1 -> image 0.

    Returns:
        ``(B, h0, w0)`` and ``(B, h1, w1)`` errors in pixels of the source image's dense grid
        (the working resolution the warps were computed at).
    """
    if not result.symmetric:
        raise ValueError("the forward-backward check needs a symmetric result: match with symmetric=True")

    def error(forward: torch.Tensor, backward: torch.Tensor) -> torch.Tensor:
        back = F.grid_sample(backward.permute(0, 3, 1, 2), forward, mode="bilinear", padding_mode="border",
                             align_corners=False).permute(0, 2, 3, 1)
        h, w = forward.shape[1:3]
        grid = normalized_grid(h, w, device=forward.device, dtype=forward.dtype)
        offset = (back - grid) * forward.new_tensor([w / 2, h / 2])
        return torch.hypot(offset[..., 0], offset[..., 1])  # Tensor.norm is 100 times slower on these strides

    warp0to1, warp1to0 = result.warp0to1.float(), result.warp1to0.float()
    return error(warp0to1, warp1to0), error(warp1to0, warp0to1)


def _candidates(result: MatchResult, max_cycle_error: float | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """All dense correspondences of a one-pair result: pixels ``(M,2)``, ``(M,2)``, scores ``(M,)``.

    Scores of matches that fail the forward-backward check are 0.
    """
    directions = ["0to1", "1to0"] if result.symmetric else ["0to1"]
    certainties = [result.certainty0to1, result.certainty1to0][:len(directions)]
    if result.symmetric and max_cycle_error is not None:
        certainties = [c * (e <= max_cycle_error) for c, e in zip(certainties, cycle_errors(result), strict=True)]
    kpts0, kpts1 = [], []
    for direction in directions:
        src, dst = result.pixels(direction)
        first, second = (src, dst) if direction == "0to1" else (dst, src)
        kpts0.append(first.reshape(-1, 2))
        kpts1.append(second.reshape(-1, 2))
    return torch.cat(kpts0), torch.cat(kpts1), torch.cat([c.reshape(-1) for c in certainties])


def grid_cells(points: torch.Tensor, size_hw: tuple[int, int], bins: int) -> torch.Tensor:
    """``(N,)`` cell index in ``[0, bins^2)`` of each of ``(N, 2)`` pixels.

    The cells are a ``bins x bins`` grid over an image of ``size_hw``; points outside it take the
    nearest cell.
    """
    wh = points.new_tensor([size_hw[1], size_hw[0]])
    q = (points / wh * bins).long().clamp_(0, bins - 1)
    return q[:, 0] * bins + q[:, 1]


def _cell_density(kpts0: torch.Tensor, kpts1: torch.Tensor, size0: tuple[int, int],
                  size1: tuple[int, int], bins: int) -> torch.Tensor:
    """Number of candidates sharing each candidate's 4-D grid cell, ``(M,)``."""
    key = grid_cells(kpts0, size0, bins) * (bins * bins) + grid_cells(kpts1, size1, bins)
    _, inverse, counts = torch.unique(key, return_inverse=True, return_counts=True)
    return counts[inverse]


def sample_matches(result: MatchResult, num: int, *, threshold: float = DEFAULT_THRESHOLD,
                   max_cycle_error: float | None = DEFAULT_MAX_CYCLE_ERROR, balanced: bool = True,
                   bins: int = 32, seed: int = 0) -> SparseMatches:
    """Sample up to ``num`` matches of one pair.

    Args:
        result: a single-pair :class:`MatchResult` (index a batch with ``result[i]``).
        num: number of matches wanted; fewer are returned when fewer candidates pass the
            threshold.
        threshold: candidates with certainty below this are never sampled.
        max_cycle_error: candidates whose forward-backward error (:func:`cycle_errors`) exceeds
            this many pixels of the result's grid (the working resolution, or the larger one of
            an ``upsample_size`` pass, which makes the same value stricter) are never sampled;
            ``None`` turns the check off. A one-direction result has no check.
        balanced: weight candidates by the inverse density of their 4-D cell; otherwise sample
            uniformly among confident candidates. Balancing favours the regions where few
            candidates pass, so it is less precise, but the spread matters more for poses
            (small-v0.10: 5 points of pose AUC@5; see the model card).
        bins: cells per image side of the balancing.
        seed: seed of the sampling generator; the same seed gives the same matches.

    Returns:
        :class:`SparseMatches` on the CPU, pixel coordinates of the original images.
    """
    if result.batch_size != 1:
        raise ValueError(f"sample needs a single pair, got a batch of {result.batch_size}; "
                         "use result[i] to pick one")
    if num <= 0:
        raise ValueError(f"num must be positive, got {num}")
    check_max_cycle_error(max_cycle_error)
    kpts0, kpts1, scores = (t.float().cpu() for t in _candidates(result, max_cycle_error))
    keep = (scores >= threshold) & (scores > 0)  # certainty 0: the warp leaves the other image
    kpts0, kpts1, scores = kpts0[keep], kpts1[keep], scores[keep]
    if scores.numel() > num:
        # One random number per grid point, drawn before the threshold: a point that crosses it (by
        # a float rounding of the network) changes no other point's draw.
        generator = torch.Generator().manual_seed(seed)
        uniform = torch.rand(keep.shape, generator=generator).clamp_(min=1e-12)[keep]
        weights = torch.ones_like(scores)
        if balanced:
            weights = weights / _cell_density(kpts0, kpts1, result.size0, result.size1, bins)
        # Weighted sampling without replacement as Gumbel top-k: equivalent to multinomial, with no
        # limit on the number of candidates (torch.multinomial stops at 2^24).
        index = torch.topk(weights.log() - torch.log(-torch.log(uniform)), num).indices
        kpts0, kpts1, scores = kpts0[index], kpts1[index], scores[index]
    return SparseMatches(kpts0, kpts1, scores)
