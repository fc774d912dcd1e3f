"""The paper's finetuning losses (Sec. 3.3), each a pure function of tensors.

Warps are normalised coordinates (see :mod:`pmatch_sfm.coordinates`), as in DKM, whose
refinement and certainty losses PMatch follows. Every mean over an empty set is 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .supervision import DenseTruth


def _masked_mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    count = mask.sum()
    return (values * mask).sum() / count.clamp(min=1)


def global_matching_loss(similarity: torch.Tensor, targets0: torch.Tensor,
                         targets1: torch.Tensor | None = None) -> torch.Tensor:
    """BCE on the dual-softmax matrix with ground-truth coarse matches, averaged over directions.

    ``P = softmax_rows(C) * softmax_cols(C)`` is the matrix of both matching directions (that of
    image 1 -> image 0 is its transpose), so one pass over it serves both.

    Args:
        similarity: ``(B, N0, N1)`` correlation logits ``C``.
        targets0: ``(B, N0)`` index of the support cell matched by each cell of image 0, or -1
            for no match.
        targets1: optional ``(B, N1)``, the same for the cells of image 1 (indices into N0).

    Returns:
        For each direction ``-mean_{M+} log P - mean_{M-} log(1 - P)``, with ``M+`` its ground-truth
        matches and ``M-`` every other entry; the mean over the directions given.
    """
    b, n0, n1 = similarity.shape
    positives = [_flat_matches(targets0, n1, n0 * n1, transposed=False)]
    if targets1 is not None:
        positives.append(_flat_matches(targets1, n1, n0 * n1, transposed=True))
    return _DualSoftmaxBCE.apply(similarity, *positives)


def _flat_matches(targets: torch.Tensor, n1: int, per_item: int, transposed: bool) -> torch.Tensor:
    """Flat indices into ``(B, N0, N1)`` of the matches ``targets`` lists (``-1``: none)."""
    item, cell = torch.nonzero(targets >= 0, as_tuple=True)
    other = targets[item, cell]
    row, col = (other, cell) if transposed else (cell, other)
    return item * per_item + row * n1 + col


class _DualSoftmaxBCE(torch.autograd.Function):
    """:func:`global_matching_loss` with a hand-written backward.

    Autograd through ``log_softmax`` twice, ``exp`` and ``log1p`` keeps a dozen ``(B, N0, N1)``
    temporaries and runs once per direction; here the forward makes the two softmaxes and ``P``
    once, and the backward is ``dC = 2G - p_row * sum_row(G) - p_col * sum_col(G)`` with ``G`` the
    gradient with respect to ``log P``. Exponents are floored (softmaxes at -60, ``log P`` at -80,
    changing any term by less than 1e-26) so that no denormal float, 10-100x slower on CPUs,
    is ever made.
    """

    @staticmethod
    def forward(ctx, logits: torch.Tensor, *positives: torch.Tensor) -> torch.Tensor:  # noqa: D102
        logits = logits.detach().float()
        row_max, col_max = logits.amax(2, keepdim=True), logits.amax(1, keepdim=True)
        p_row = (logits - row_max).clamp_(min=-60.0).exp_()
        row_norm = p_row.sum(2, keepdim=True)
        p_row /= row_norm
        p_col = (logits - col_max).clamp_(min=-60.0).exp_()
        col_norm = p_col.sum(1, keepdim=True)
        p_col /= col_norm
        row_log_norm, col_log_norm = row_max + row_norm.log(), col_max + col_norm.log()
        # log P = 2C - log Z_row - log Z_col, exact where it is read at the matches.
        log_p = (2 * logits - row_log_norm - col_log_norm).flatten()
        p = log_p.clamp(min=-80.0).exp_().clamp_(max=1 - 1e-6)
        log_not_p = torch.log1p(-p)
        total_log_not_p = log_not_p.sum()
        loss = logits.new_zeros(())
        for matches in positives:
            negatives = p.numel() - matches.numel()
            loss -= _mean(log_p[matches]) + (total_log_not_p - log_not_p[matches].sum()) / max(negatives, 1)
        ctx.save_for_backward(p_row, p_col, p, *positives)
        return loss / len(positives)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:  # noqa: D102
        p_row, p_col, p, *positives = ctx.saved_tensors
        # G / s with s = sum_d 1 / (D n-_d): every entry is a negative of every direction but
        # those that match it; dividing by s keeps G's entries (>= P >= e^-80) normal floats.
        inverse_negatives = [1.0 / max(p.numel() - m.numel(), 1) for m in positives]
        scale = sum(inverse_negatives) / len(positives)
        g = p / (1 - p)  # the gradient of -log(1 - P) with respect to log P
        corrections = [(matches, (-g[matches] * inverse - 1.0 / max(matches.numel(), 1)) / (len(positives) * scale))
                       for matches, inverse in zip(positives, inverse_negatives, strict=True)]
        for matches, correction in corrections:  # a direction's matches are not its negatives
            g.index_add_(0, matches, correction)
        g = g.view_as(p_row)
        d_logits = 2 * g
        d_logits.addcmul_(p_row, g.sum(2, keepdim=True), value=-1.0)
        d_logits.addcmul_(p_col, g.sum(1, keepdim=True), value=-1.0)
        factor = float(grad) * scale
        # Entries that the factor would make denormal are far below anything that moves a weight.
        d_logits.masked_fill_(d_logits.abs() < 1e-30 / max(abs(factor), 1e-300), 0.0).mul_(factor)
        return (d_logits, *([None] * len(positives)))


def _mean(values: torch.Tensor) -> torch.Tensor:
    return values.sum() / max(values.numel(), 1)


def refinement_loss(warp: torch.Tensor, truth_warp: torch.Tensor, mask: torch.Tensor,
                    pixels_hw: tuple[int, int] | None = None) -> torch.Tensor:
    """Mean L2 end-point error ``|T - T_gt|_2`` over ``mask``.

    Args:
        warp: ``(B, H, W, 2)`` predicted warp, normalised support coordinates.
        truth_warp: ``(B, H, W, 2)`` ground-truth warp.
        mask: ``(B, H, W)`` bool, the pixels that count.
        pixels_hw: ``(H, W)`` of the support image to measure the error in its pixels; ``None``:
            in normalised units (the paper).
    """
    error = warp - truth_warp
    if pixels_hw is not None:
        error = error * error.new_tensor([pixels_hw[1] / 2, pixels_hw[0] / 2])
    return _masked_mean(error.norm(dim=-1), mask)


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
        warp: ``(B, H, W, 2)`` predicted warp.
        truth_warp: ``(B, H, W, 2)`` ground-truth warp.
        valid: ``(B, H, W)`` bool, pixels with ground truth.
        plane: ``(B, H, W)`` plane ids (-1: unknown).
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
    """Weights of the total loss (paper: w_g = 0.7, w_h = 0.02; DKM's w_c = 0.01).

    ``certainty_max_error_px`` (not in the paper; ``None``: off) changes the certainty target at
    the finest scale from co-visibility to correctness: a co-visible pixel whose predicted match
    is farther than this from the truth (pixels of the training image) is a negative, so that
    certainty learns where the warp is wrong (occlusion boundaries above all), not only where
    the two views overlap.

    ``refinement_in_pixels`` (not in the paper, which measures the end-point error in normalised
    units) measures the refinement loss in pixels of the training image. Each refiner learns from
    its own scale's refinement and certainty terms only; in normalised units the certainty term's
    gradient outweighs the refinement term's at the fine strides (by an order of magnitude at
    stride 1 for the shipped weights at 384x512; ``python -m scripts.experiments.loss_gradients``),
    so their displacement output hardly learns. In pixels the refinement term leads at every
    stride. It also outweighs the global matching loss, so it is meant for finetuning the refiners
    alone (``FinetuneConfig.trainable``).
    """

    certainty: float = 0.01
    global_matching: float = 0.7
    homography: float = 0.02
    homography_samples: int = 600
    certainty_max_error_px: float | None = None
    refinement_in_pixels: bool = False


def total_loss(refinement: dict[int, torch.Tensor], certainty: dict[int, torch.Tensor], global_matching: torch.Tensor,
               homography: dict[int, torch.Tensor], weights: LossWeights) -> torch.Tensor:
    """``1/4 sum_s (L_r + w_c L_c) + w_g L_g + 1/4 w_h sum_s L_h`` over the scales given."""
    per_scale = sum(refinement[s] + weights.certainty * certainty[s] for s in refinement)
    plane_term = sum(homography.values()) if homography else 0.0
    return per_scale / 4 + weights.global_matching * global_matching + weights.homography * plane_term / 4
