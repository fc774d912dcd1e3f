"""Sparse, spatially balanced sampling of confident matches from a dense result.

The official code estimates the density of candidate matches with a ``(4N)^2`` kernel matrix
(1.6 GB at N=5000). Here the density of a candidate is the number of candidates that share its
4-D cell (source cell x target cell on a regular grid), computed with a hash in ``O(candidates)``
memory; sampling without replacement with weights ``1 / density`` spreads the matches over both
images.
"""

from __future__ import annotations

import torch

from .result import MatchResult, SparseMatches


def _candidates(result: MatchResult) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """All dense correspondences of a one-pair result: pixels ``(M,2)``, ``(M,2)``, scores ``(M,)``."""
    src, dst = result.pixels("0to1")
    kpts0, kpts1, scores = [src.reshape(-1, 2)], [dst.reshape(-1, 2)], [result.certainty0to1.reshape(-1)]
    if result.symmetric:
        src, dst = result.pixels("1to0")
        kpts0.append(dst.reshape(-1, 2))
        kpts1.append(src.reshape(-1, 2))
        scores.append(result.certainty1to0.reshape(-1))
    return torch.cat(kpts0), torch.cat(kpts1), torch.cat(scores)


def _cell_density(kpts0: torch.Tensor, kpts1: torch.Tensor, size0: tuple[int, int],
                  size1: tuple[int, int], bins: int) -> torch.Tensor:
    """Number of candidates sharing each candidate's 4-D grid cell, ``(M,)``."""
    def cell(points: torch.Tensor, size_hw: tuple[int, int]) -> torch.Tensor:
        wh = points.new_tensor([size_hw[1], size_hw[0]])
        q = (points / wh * bins).long().clamp_(0, bins - 1)
        return q[:, 0] * bins + q[:, 1]
    key = cell(kpts0, size0) * (bins * bins) + cell(kpts1, size1)
    _, inverse, counts = torch.unique(key, return_inverse=True, return_counts=True)
    return counts[inverse]


def sample_matches(result: MatchResult, num: int, *, threshold: float = 0.05, balanced: bool = True,
                   bins: int = 32, seed: int = 0) -> SparseMatches:
    """Sample up to ``num`` matches of one pair.

    Args:
        result: a single-pair :class:`MatchResult` (index a batch with ``result[i]``).
        num: number of matches wanted; fewer are returned when fewer candidates pass the
            threshold.
        threshold: candidates with certainty below this are never sampled.
        balanced: weight candidates by the inverse density of their 4-D cell (``bins`` cells per
            image side); otherwise sample uniformly among confident candidates.
        seed: seed of the sampling generator; the same seed gives the same matches.
    Returns:
        :class:`SparseMatches` on the CPU, pixel coordinates of the original images.
    """
    if result.batch_size != 1:
        raise ValueError(f"sample needs a single pair, got a batch of {result.batch_size}; "
                         "use result[i] to pick one")
    if num <= 0:
        raise ValueError(f"num must be positive, got {num}")
    kpts0, kpts1, scores = (t.float().cpu() for t in _candidates(result))
    keep = (scores >= threshold) & (scores > 0)  # certainty 0: the warp leaves the other image
    kpts0, kpts1, scores = kpts0[keep], kpts1[keep], scores[keep]
    if scores.numel() > num:
        weights = torch.ones_like(scores)
        if balanced:
            weights = weights / _cell_density(kpts0, kpts1, result.size0, result.size1, bins)
        # Weighted sampling without replacement as Gumbel top-k: equivalent to multinomial, with no
        # limit on the number of candidates (torch.multinomial stops at 2^24).
        generator = torch.Generator().manual_seed(seed)
        uniform = torch.rand(weights.shape, generator=generator).clamp_(min=1e-12)
        index = torch.topk(weights.log() - torch.log(-torch.log(uniform)), num).indices
        kpts0, kpts1, scores = kpts0[index], kpts1[index], scores[index]
    return SparseMatches(kpts0, kpts1, scores)
