"""Cross-frame global matching (CFGM): coarse warp and certainty at stride 8.

``C = <f0, f1> / n / gamma`` over all stride-8 positions (``n = sqrt(d)`` for the weights trained
here, ``n = d`` in the release); ``softmax(C)`` over support
positions weights a learnable Fourier embedding ``M(X)`` of the support grid; the decoder D turns
that embedding (with the source feature) into absolute support coordinates and a certainty logit.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ..coordinates import normalized_grid
from .config import GlobalMatcherConfig


def similarity_logits(tokens0: torch.Tensor, tokens1: torch.Tensor, temperature: float,
                      normalizer: str = "sqrt_dim") -> torch.Tensor:
    """Correlation volume ``<t0, t1> / n / temperature``, ``(B, N0, N1)``.

    Args:
        tokens0: ``(B, N0, D)`` query tokens.
        tokens1: ``(B, N1, D)`` support tokens.
        temperature: gamma.
        normalizer: ``"sqrt_dim"`` (``n = sqrt(D)``) or ``"dim"`` (``n = D``).
    """
    dim = tokens0.shape[-1]
    scale = 1.0 / ((math.sqrt(dim) if normalizer == "sqrt_dim" else dim) * temperature)
    # float32 even under autocast: with gamma = 0.1 the logits reach tens, where bfloat16's 8-bit
    # mantissa would perturb the softmax weights by up to ~20%.
    with torch.autocast(tokens0.device.type, enabled=False):
        logits = torch.einsum("bnd,bmd->bnm", tokens0.float(), tokens1.float()) * scale
    return flush_tiny_gradients(logits)


class _FlushTinyGradients(torch.autograd.Function):
    """Identity whose backward zeroes gradient entries below 1e-30 in magnitude.

    The gradient of softmax-weighted sums over the correlation volume is full of denormal
    floats; zeroing them (they are 1e8 times below anything that moves a weight) keeps the
    backward matrix products at normal speed.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return x.view_as(x)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return grad.masked_fill(grad.abs() < 1e-30, 0.0)


def flush_tiny_gradients(x: torch.Tensor) -> torch.Tensor:
    """``x`` unchanged; in backward, gradient entries below 1e-30 become exactly 0."""
    return _FlushTinyGradients.apply(x) if x.requires_grad else x


class FourierEmbedding(nn.Module):
    """M(X) = cos(f * pi * conv1x1(X)) of a normalised pixel grid X, ``(B, E, H, W)``."""

    def __init__(self, dim: int, frequency: float) -> None:
        super().__init__()
        self.frequency = frequency
        self.proj = nn.Conv2d(2, dim, 1)

    def forward(self, batch: int, height: int, width: int) -> torch.Tensor:
        """The embedding ``(batch, E, height, width)`` of a ``height x width`` grid."""
        grid = normalized_grid(height, width, device=self.proj.weight.device,
                               dtype=self.proj.weight.dtype)
        grid = grid.permute(2, 0, 1).unsqueeze(0).expand(batch, -1, -1, -1)
        return torch.cos(self.frequency * math.pi * self.proj(grid))


class RRB(nn.Module):
    """Residual refinement block: 1x1 conv, then a 3x3-BN-ReLU-3x3 residual, then ReLU."""

    def __init__(self, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_dim, out_dim, 1)
        self.conv2 = nn.Conv2d(out_dim, out_dim, 3, padding=1)
        self.bn = nn.BatchNorm2d(out_dim)
        self.conv3 = nn.Conv2d(out_dim, out_dim, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(B, C_in, H, W)`` -> ``(B, C_out, H, W)``."""
        x = self.conv1(x)
        return F.relu(x + self.conv3(F.relu(self.bn(self.conv2(x)))))


class CAB(nn.Module):
    """Channel attention block: a global-pooled gate on ``new`` added to ``context``."""

    def __init__(self, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_dim, out_dim, 1)
        self.conv2 = nn.Conv2d(out_dim, out_dim, 1)

    def forward(self, context: torch.Tensor, new: torch.Tensor) -> torch.Tensor:
        """``context + gate * new``, both ``(B, C, H, W)``, the gate ``(B, C, 1, 1)``."""
        pooled = torch.cat([context, new], dim=1).mean(dim=(2, 3), keepdim=True)
        gate = torch.sigmoid(self.conv2(F.relu(self.conv1(pooled))))
        return context + gate * new


class CoarseDecoder(nn.Module):
    """Decoder D: ``(source feature (B,C,H,W), embedding (B,E,H,W)) -> certainty, warp``.

    Returns the certainty logit ``(B,1,H,W)`` and absolute support coordinates ``(B,2,H,W)``
    (normalised, not clamped). The channel-attention context starts at zero.
    """

    def __init__(self, feature_dim: int, embedding_dim: int, hidden_dim: int) -> None:
        super().__init__()
        self.hidden_dim = hidden_dim
        self.feat_input_module = nn.Conv2d(feature_dim, embedding_dim, 1)
        self.rrb_d = RRB(2 * embedding_dim, hidden_dim)
        self.cab = CAB(2 * hidden_dim, hidden_dim)
        self.rrb_u = RRB(hidden_dim, hidden_dim)
        self.terminal_module = nn.Conv2d(hidden_dim, 3, 1)

    def forward(self, feature: torch.Tensor, embedding: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Certainty logit ``(B, 1, H, W)`` and warp ``(B, 2, H, W)`` of ``feature`` and ``embedding``."""
        x = self.rrb_d(torch.cat([self.feat_input_module(feature), embedding], dim=1))
        x = self.rrb_u(self.cab(torch.zeros_like(x), x))
        out = self.terminal_module(x)
        return out[:, :1], out[:, 1:]


SOFTMAX_SLICE_ELEMENTS = 2**19
"""Logits per slice of :func:`_softmax_weighted_sum` on a CPU without autograd (2 MB of float32,
over the whole batch): each slice's exponentials are still in the cache when the matrix product
reads them (the same result up to float rounding; ``scripts/experiments/network_fast_paths.py``
times it with the refiners' fast paths). A GPU takes the logits whole."""


def _softmax_weighted_sum(logits: torch.Tensor, values: torch.Tensor, dim: int) -> torch.Tensor:
    """``softmax(logits, dim)`` applied to ``values`` along ``dim`` of ``(B, N0, N1)`` logits.

    ``dim=2``: ``values (B, E, N1)`` -> ``(B, E, N0)``; ``dim=1``: ``values (B, E, N0)`` ->
    ``(B, E, N1)``. The normaliser rides along as an extra row of ones, so the big matrix is
    exponentiated once and never divided. Exponents are floored at -60: with gamma = 0.1 most
    terms of a plain softmax underflow into denormal floats, which make the matrix product 100x
    slower on CPUs; the floor changes each weight by less than 1e-26. On a CPU without autograd
    the logits are taken in slices along the other axis (:data:`SOFTMAX_SLICE_ELEMENTS`), each
    softmaxed and summed on its own.
    """
    values = torch.cat([values, values.new_ones(values.shape[0], 1, values.shape[2])], dim=1)
    kept = 3 - dim  # the axis whose entries get one softmax each
    length = logits.shape[kept]
    sliced = logits.device.type == "cpu" and not logits.requires_grad
    step = max(1, SOFTMAX_SLICE_ELEMENTS // max(1, logits.shape[0] * logits.shape[dim])) if sliced else length
    sums = []
    for start in range(0, max(length, 1), max(step, 1)):
        piece = logits.narrow(kept, start, min(step, length - start))
        weights = piece.sub(piece.amax(dim=dim, keepdim=True).detach()).clamp_(min=-60.0).exp_()
        sums.append(torch.bmm(weights, values.transpose(1, 2)).transpose(1, 2) if dim == 2
                    else torch.bmm(values, weights))
    summed = torch.cat(sums, dim=2)
    return summed[:, :-1] / summed[:, -1:]


class GlobalMatcher(nn.Module):
    """CFGM head shared by both matching directions."""

    def __init__(self, config: GlobalMatcherConfig, feature_dim: int) -> None:
        super().__init__()
        self.temperature = config.temperature
        self.normalizer = config.similarity_normalizer
        self.support_embedding = FourierEmbedding(config.embedding_dim, config.embedding_frequency)
        self.decoder = CoarseDecoder(feature_dim, config.embedding_dim, config.decoder_dim)

    def similarity(self, tokens0: torch.Tensor, tokens1: torch.Tensor) -> torch.Tensor:
        """:func:`similarity_logits` ``(B, N0, N1)`` of query ``(B, N0, D)`` and support ``(B, N1, D)`` tokens."""
        return similarity_logits(tokens0, tokens1, self.temperature, self.normalizer)

    def embeddings(self, similarity: torch.Tensor, hw0: tuple[int, int], hw1: tuple[int, int],
                   symmetric: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``softmax(C) @ M(X)`` for 0 -> 1 and, if ``symmetric``, for 1 -> 0.

        Args:
            similarity: ``(B, N0, N1)`` logits of :func:`similarity_logits`.
            hw0: stride-8 grid size ``(h0, w0)`` of image 0.
            hw1: stride-8 grid size ``(h1, w1)`` of image 1.
            symmetric: also embed image 1's grid (softmax over image 0's positions).

        Returns:
            ``(B, E, h0, w0)`` and ``(B, E, h1, w1)`` (or ``None``) coarse embeddings.
        """
        with torch.autocast(similarity.device.type, enabled=False):  # float32, see similarity_logits
            return self._embeddings(similarity.float(), hw0, hw1, symmetric)

    def _embeddings(self, similarity: torch.Tensor, hw0: tuple[int, int], hw1: tuple[int, int],
                    symmetric: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        b = similarity.shape[0]
        grid1 = self.support_embedding(b, *hw1).flatten(2).float()  # (B, E, N1)
        emb01 = _softmax_weighted_sum(similarity, grid1, dim=2).reshape(b, -1, *hw0)
        if not symmetric:
            return emb01, None
        grid0 = self.support_embedding(b, *hw0).flatten(2).float()  # (B, E, N0)
        emb10 = _softmax_weighted_sum(similarity, grid0, dim=1).reshape(b, -1, *hw1)
        return emb01, emb10

    def forward(self, feature: torch.Tensor, embedding: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Decoder D: coarse certainty logit ``(B,1,h,w)`` and warp ``(B,2,h,w)`` of each source position.

        Args:
            feature: source coarse feature ``(B, C, h, w)``.
            embedding: its coarse embedding ``(B, E, h, w)`` from :meth:`embeddings`.
        """
        return self.decoder(feature, embedding)
