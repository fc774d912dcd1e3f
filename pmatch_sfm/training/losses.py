"""The paper's finetuning losses (Sec. 3.3), each a pure function of tensors.

Warps are normalised coordinates (see :mod:`pmatch_sfm.coordinates`), as in DKM, whose
refinement and certainty losses PMatch follows. Every mean over an empty set is 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ..model.global_matcher import log_dual_softmax
from .supervision import DenseTruth


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    count = mask.sum()
    return (values * mask).sum() / count.clamp(min=1)


def global_matching_loss(similarity: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """BCE on the dual-softmax matrix with ground-truth coarse matches.

    Args:
        similarity: ``(B, N0, N1)`` correlation logits.
        targets: ``(B, N0)`` index of the matched support cell, or -1 for no match.
    Returns:
        ``-mean_{M+} log P - mean_{M-} log(1 - P)`` with ``P`` the dual-softmax matrix, ``M+`` the
        ground-truth matches and ``M-`` every other entry.
    """
    log_p = log_dual_softmax(similarity)
    positive = torch.zeros_like(log_p, dtype=torch.bool)
    b, n0 = torch.nonzero(targets >= 0, as_tuple=True)
    positive[b, n0, targets[b, n0]] = True
    # exp of a log-probability below -80 is a denormal float (slow) and log(1 - p) ~ 0 there.
    log_not_p = torch.log1p(-log_p.clamp(min=-80.0).exp().clamp(max=1 - 1e-6))
    return -_masked_mean(log_p, positive) - _masked_mean(log_not_p, ~positive)


def refinement_loss(warp: torch.Tensor, truth_warp: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean L2 end-point error ``|T - T_gt|_2`` over ``mask``.

    Args:
        warp: ``(B, H, W, 2)`` prediction; truth_warp: ``(B, H, W, 2)``; mask: ``(B, H, W)`` bool.
    """
    return _masked_mean((warp - truth_warp).norm(dim=-1), mask)


def refinement_masks(warps: dict[int, torch.Tensor], truths: dict[int, DenseTruth],
                     radius: dict[int, float]) -> dict[int, torch.Tensor]:
    """Pixels supervised by the refinement loss at each scale (DKM's rule).

    At the coarsest scale every valid pixel; at a finer scale ``s``, valid pixels whose error at
    the previous (coarser) scale, upsampled, is below ``radius[s]`` (normalised units).
    """
    masks, previous = {}, None
    for scale in sorted(warps, reverse=True):
        truth = truths[scale]
        mask = truth.valid
        if previous is not None and scale in radius:
            prev_error = F.interpolate(previous[:, None], size=mask.shape[-2:], mode="nearest")[:, 0]
            mask = mask & (prev_error < radius[scale])
        masks[scale] = mask
        previous = (warps[scale] - truth.warp).norm(dim=-1).detach()
    return masks


def certainty_loss(logits: torch.Tensor, valid: torch.Tensor, known: torch.Tensor | None = None) -> torch.Tensor:
    """Balanced BCE: ``-mean_{P+} log p - mean_{P-} log(1 - p)``; ``logits, valid: (B, H, W)``.

    ``known`` (default: everywhere) restricts both sets to pixels whose validity is known.
    """
    known = torch.ones_like(valid) if known is None else known
    positive, negative = valid & known, ~valid & known
    return (_masked_mean(-F.logsigmoid(logits), positive)
            + _masked_mean(-F.logsigmoid(-logits), negative))


def homography_loss(warp: torch.Tensor, truth_warp: torch.Tensor, valid: torch.Tensor, plane: torch.Tensor,
                    num_samples: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Penalty on correspondence differences of co-planar point pairs.

    For ``K`` anchors ``p`` and ``K`` candidates ``q`` drawn among valid pixels of each batch
    item, ``mean over co-planar (p, q) of |(T_p - T_q) - (T_gt_p - T_gt_q)|_1``; co-planar means
    one plane id >= 0 (-1 marks an unknown plane).

    Args:
        warp, truth_warp: ``(B, H, W, 2)``; valid: ``(B, H, W)`` bool; plane: ``(B, H, W)`` ids.
        num_samples: ``K`` (600 in the paper).
        generator: source of randomness for the samples.
    """
    error = (warp - truth_warp).flatten(1, 2)  # (B, HW, 2)
    total, count = warp.new_zeros(()), 0
    for item in range(warp.shape[0]):
        index = torch.nonzero(valid[item].flatten(), as_tuple=True)[0]
        if index.numel() < 2:
            continue
        draws = torch.randint(index.numel(), (2, num_samples), generator=generator, device=index.device)
        anchors, candidates = index[draws[0]], index[draws[1]]
        ids = plane[item].flatten()
        coplanar = (ids[anchors][:, None] == ids[candidates][None, :]) & (ids[anchors] >= 0)[:, None]
        diff = (error[item, anchors][:, None] - error[item, candidates][None, :]).abs().sum(-1)
        total = total + (diff * coplanar).sum()
        count += int(coplanar.sum())
    return total / max(count, 1)


@dataclass(frozen=True)
class LossWeights:
    """Weights of the total loss (paper: w_g = 0.7, w_h = 0.02; DKM's w_c = 0.01)."""

    certainty: float = 0.01
    global_matching: float = 0.7
    homography: float = 0.02
    homography_samples: int = 600


def total_loss(refinement: dict[int, torch.Tensor], certainty: dict[int, torch.Tensor], global_matching: torch.Tensor,
               homography: dict[int, torch.Tensor], weights: LossWeights) -> torch.Tensor:
    """``1/4 sum_s (L_r + w_c L_c) + w_g L_g + 1/4 w_h sum_s L_h`` over the scales given."""
    per_scale = sum(refinement[s] + weights.certainty * certainty[s] for s in refinement)
    plane_term = sum(homography.values()) if homography else 0.0
    return per_scale / 4 + weights.global_matching * global_matching + weights.homography * plane_term / 4
