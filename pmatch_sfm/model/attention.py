"""Stride-8 attention: sine positional encoding, LoFTR encoder layers, self/cross stacks.

Used twice in PMatch: as T (the pMIM completion block) and as L (the LoFTR matching block).
Tokens are ``(B, N, D)`` with ``N = (H/8) * (W/8)`` in row-major order.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def sine_positional_encoding(dim: int, height: int, width: int, *, device: torch.device | None = None,
                             dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Fixed 2-D sine encoding ``(dim, height, width)`` (LoFTR's, with 1-based positions).

    Channel ``4k`` is ``sin(x w_k)``, ``4k+1`` ``cos(x w_k)``, ``4k+2`` ``sin(y w_k)`` and
    ``4k+3`` ``cos(y w_k)`` with ``w_k = 10000^(-2k / (dim/2))``. ``dim`` must be a multiple of 4.
    """
    if dim % 4:
        raise ValueError(f"positional encoding dimension must be a multiple of 4, got {dim}")
    freqs = torch.exp(torch.arange(0, dim // 2, 2, device=device, dtype=torch.float32)
                      * (-math.log(10000.0) / (dim // 2)))[:, None, None]
    y = torch.arange(1, height + 1, device=device, dtype=torch.float32)[None, :, None]
    x = torch.arange(1, width + 1, device=device, dtype=torch.float32)[None, None, :]
    enc = torch.empty(dim, height, width, device=device, dtype=torch.float32)
    enc[0::4] = torch.sin(x * freqs).expand(-1, height, -1)
    enc[1::4] = torch.cos(x * freqs).expand(-1, height, -1)
    enc[2::4] = torch.sin(y * freqs).expand(-1, -1, width)
    enc[3::4] = torch.cos(y * freqs).expand(-1, -1, width)
    return enc.to(dtype)


def linear_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Linear attention with the elu(x)+1 feature map. ``q: (B,L,H,D)``, ``k, v: (B,S,H,D)``."""
    q = F.elu(q) + 1
    k = F.elu(k) + 1
    length = v.shape[1]
    kv = torch.einsum("bshd,bshv->bhdv", k, v / length)
    normaliser = 1.0 / (torch.einsum("blhd,bhd->blh", q, k.sum(dim=1)) + eps)
    return torch.einsum("blhd,bhdv,blh->blhv", q, kv, normaliser) * length


def full_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Softmax attention. ``q: (B,L,H,D)``, ``k, v: (B,S,H,D)`` -> ``(B,L,H,D)``."""
    out = F.scaled_dot_product_attention(q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2))
    return out.transpose(1, 2)


class EncoderLayer(nn.Module):
    """One LoFTR encoder layer: attention of ``x`` over ``source``, merge, norm, MLP, residual."""

    def __init__(self, dim: int, num_heads: int, attention: str) -> None:
        super().__init__()
        self.num_heads = num_heads
        self.attend = linear_attention if attention == "linear" else full_attention
        self.q_proj = nn.Linear(dim, dim, bias=False)
        self.k_proj = nn.Linear(dim, dim, bias=False)
        self.v_proj = nn.Linear(dim, dim, bias=False)
        self.merge = nn.Linear(dim, dim, bias=False)
        self.mlp = nn.Sequential(
            nn.Linear(2 * dim, 2 * dim, bias=False), nn.ReLU(), nn.Linear(2 * dim, dim, bias=False)
        )
        self.norm1 = nn.LayerNorm(dim)
        self.norm2 = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor, source: torch.Tensor) -> torch.Tensor:
        """``x: (B, L, D)``, ``source: (B, S, D)`` -> ``(B, L, D)``."""
        b, _, d = x.shape
        heads = (b, -1, self.num_heads, d // self.num_heads)
        message = self.attend(self.q_proj(x).view(heads), self.k_proj(source).view(heads),
                              self.v_proj(source).view(heads))
        message = self.norm1(self.merge(message.reshape(b, -1, d)))
        message = self.norm2(self.mlp(torch.cat([x, message], dim=-1)))
        return x + message


class FeatureTransformer(nn.Module):
    """A stack of self/cross encoder layers over the tokens of two images.

    A ``"cross"`` layer updates image 0 from image 1, then image 1 from the updated image 0.
    """

    def __init__(self, dim: int, num_heads: int, layer_types: tuple[str, ...], attention: str) -> None:
        super().__init__()
        self.layer_types = layer_types
        self.layers = nn.ModuleList(EncoderLayer(dim, num_heads, attention) for _ in layer_types)

    def forward(self, tokens0: torch.Tensor, tokens1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``tokens0: (B, N0, D)``, ``tokens1: (B, N1, D)`` -> the same shapes."""
        for layer, kind in zip(self.layers, self.layer_types, strict=True):
            if kind == "self" and tokens0.shape == tokens1.shape:
                both = torch.cat([tokens0, tokens1])
                tokens0, tokens1 = layer(both, both).chunk(2)
            elif kind == "self":
                tokens0, tokens1 = layer(tokens0, tokens0), layer(tokens1, tokens1)
            else:
                tokens0 = layer(tokens0, tokens1)
                tokens1 = layer(tokens1, tokens0)
        return tokens0, tokens1
