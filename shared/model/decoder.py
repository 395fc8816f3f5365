"""The sparse query decoder: self-attention over queries (+ temporal memory) and
cross-attention to every camera's features, L layers, outputs of each layer kept.

Keeping each layer's output lets every layer be supervised (DETR auxiliary
losses), which is much of what makes these detectors converge. `attention_allowed`
is the self-attention's mask: which query may see which (the denoising queries of a
training frame, DN-DETR, hidden from the matching queries and from each other's groups).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .outputs import DenoisingQueries


class Attention(nn.Module):
    """Multi-head attention on scaled_dot_product_attention with a per-batch boolean mask."""

    def __init__(self, dims: int, heads: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dims, dims)
        self.k = nn.Linear(dims, dims)
        self.v = nn.Linear(dims, dims)
        self.out = nn.Linear(dims, dims)
        self.dropout = dropout

    def forward(
        self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, allowed: torch.Tensor | None = None
    ) -> torch.Tensor:
        """q (B, L, C), k and v (B, S, C); allowed (B, L, S) True where i may attend to j."""
        b, length, c = q.shape
        h = self.heads

        def split(x: torch.Tensor) -> torch.Tensor:
            return x.view(b, x.shape[1], h, c // h).transpose(1, 2)

        mask = None if allowed is None else allowed[:, None]
        out = F.scaled_dot_product_attention(
            split(self.q(q)), split(self.k(k)), split(self.v(v)), attn_mask=mask,
            dropout_p=self.dropout if self.training else 0.0,
        )
        return self.out(out.transpose(1, 2).reshape(b, length, c))


class DecoderLayer(nn.Module):
    def __init__(self, dims: int, heads: int, ffn: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = Attention(dims, heads, dropout)
        self.cross_attn = Attention(dims, heads, dropout)
        self.ffn = nn.Sequential(
            nn.Linear(dims, ffn), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(ffn, dims)
        )
        self.norms = nn.ModuleList(nn.LayerNorm(dims) for _ in range(3))
        self.drop = nn.Dropout(dropout)

    def forward(
        self,
        x: torch.Tensor,
        pos: torch.Tensor,
        feat: torch.Tensor,
        feat_pos: torch.Tensor,
        mem: torch.Tensor,
        mem_pos: torch.Tensor,
        allowed: torch.Tensor | None,
    ) -> torch.Tensor:
        qk = x + pos
        keys = torch.cat([qk, mem + mem_pos], 1)
        values = torch.cat([x, mem], 1)
        x = self.norms[0](x + self.drop(self.self_attn(qk, keys, values, allowed)))
        x = self.norms[1](x + self.drop(self.cross_attn(x + pos, feat + feat_pos, feat)))
        return self.norms[2](x + self.drop(self.ffn(x)))


class Decoder(nn.Module):
    """Queries (B, Q, C) -> per-layer outputs (L, B, Q, C)."""

    def __init__(self, dims: int, heads: int, ffn: int, layers: int, dropout: float) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            DecoderLayer(dims, heads, ffn, dropout) for _ in range(layers)
        )

    def forward(
        self,
        query: torch.Tensor,
        query_pos: torch.Tensor,
        feat: torch.Tensor,
        feat_pos: torch.Tensor,
        mem: torch.Tensor,
        mem_pos: torch.Tensor,
        allowed: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """`mem` (B, T, C) are temporal keys only (may be T = 0); `allowed` (B, Q, Q + T)."""
        outs = []
        x = query
        for layer in self.layers:
            x = layer(x, query_pos, feat, feat_pos, mem, mem_pos, allowed)
            outs.append(x)
        return torch.stack(outs)


def attention_allowed(
    dn: DenoisingQueries | None, matching_valid: torch.Tensor, memory_valid: torch.Tensor
) -> torch.Tensor:
    """(B, D + M, D + M + T) True where query i may attend to key j.

    Keys are [denoising D | matching M | temporal memory T]. Invalid keys are
    never seen; matching queries never see denoising ones; groups see only
    themselves (and the matching queries and memory, as in DN-DETR).
    """
    b = matching_valid.shape[0]
    d = 0 if dn is None else dn.size
    parts = [matching_valid, memory_valid] if dn is None else [dn.valid, matching_valid,
                                                                memory_valid]
    key_valid = torch.cat(parts, 1)
    rows = d + matching_valid.shape[1]
    allowed = key_valid[:, None, :].expand(b, rows, -1).clone()
    if dn is not None:
        allowed[:, d:, :d] = False
        group = torch.arange(d, device=key_valid.device) // dn.per_group
        allowed[:, :d, :d] &= group[:, None] == group[None, :]
    return allowed
