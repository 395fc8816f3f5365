"""Temporal alignment of propagated queries: `none`, `mln` (StreamPETR) or `ode` (LASP).

All three move the reference centres into the current ego frame (else a query
from 0.3 s ago would point at the wrong place); `mln` and `ode` also add the
box's own motion (velocity x Δt) and re-condition the query *content* on the
motion m = (ego transform, velocity, Δt). `ode` does it in continuous time:

    z = φ(x),   z(t) = E · exp(Δt · Σ_k α_k(m) D_k(m)) · Eᵀ · z(τ),   x' = x + ψ(z(t))

with E orthogonal by construction (matrix exponential of a skew-symmetric
parameter), α a softmax and D_k = −softplus(·) ≤ 0, so exp is element-wise,
stable, and any irregular Δt is one closed-form step. Current queries go
through the same map with Δt = 0, so old and new queries share one feature space.
"""

from __future__ import annotations

import torch
from torch import nn

from .config import ModelConfig

MOTION_DIMS = 15  # rotation (9), translation / 10 m (3), velocity / 10 m/s (2), Δt (1)


def motion_features(rel_pose: torch.Tensor, velocity: torch.Tensor, dt: torch.Tensor
                    ) -> torch.Tensor:
    """m = (ego transform then -> now, velocity, Δt) as (..., 15) features of order one."""
    rot = rel_pose[..., :3, :3].flatten(-2)
    trans = rel_pose[..., :3, 3] / 10.0
    return torch.cat([rot, trans, velocity / 10.0, dt[..., None]], dim=-1)


def propagate_reference(
    ref: torch.Tensor, velocity: torch.Tensor, dt: torch.Tensor, rel_pose: torch.Tensor,
    use_velocity: bool,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Centres (…, 3) and velocities (…, 2) of entries moved into the current ego frame.

    With use_velocity the centre first moves by velocity·Δt in its own frame.
    """
    if use_velocity:
        ref = ref + torch.cat([velocity * dt[..., None], torch.zeros_like(ref[..., :1])], -1)
    rot = rel_pose[..., :3, :3]
    moved = torch.einsum("...ij,...j->...i", rot, ref) + rel_pose[..., :3, 3]
    v3 = torch.cat([velocity, torch.zeros_like(velocity[..., :1])], -1)
    return moved, torch.einsum("...ij,...j->...i", rot, v3)[..., :2]


def nerf_encoding(x: torch.Tensor, freqs: int = 4) -> torch.Tensor:
    """x, sin(2^i x), cos(2^i x): a smooth code MLN can condition on (StreamPETR)."""
    scales = 2.0 ** torch.arange(freqs, device=x.device, dtype=x.dtype)
    ang = x[..., None] * scales
    return torch.cat([x, ang.sin().flatten(-2), ang.cos().flatten(-2)], dim=-1)


class NoAlign(nn.Module):
    """Ego transform of the centres only; query content untouched."""

    use_velocity = False

    def memory(self, embed: torch.Tensor, pos: torch.Tensor, motion: torch.Tensor,
               dt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return embed, pos

    def current(self, embed: torch.Tensor, pos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return embed, pos


class MotionLayerNorm(nn.Module):
    """LayerNorm whose scale and shift are predicted from a condition (StreamPETR's MLN)."""

    def __init__(self, dims: int, cond_dims: int, hidden: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dims, elementwise_affine=False)
        self.reduce = nn.Sequential(nn.Linear(cond_dims, hidden), nn.ReLU(inplace=True))
        self.gamma = nn.Linear(hidden, dims)
        self.beta = nn.Linear(hidden, dims)
        nn.init.zeros_(self.gamma.weight)
        nn.init.ones_(self.gamma.bias)
        nn.init.zeros_(self.beta.weight)
        nn.init.zeros_(self.beta.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.reduce(cond)
        return self.gamma(h) * self.norm(x) + self.beta(h)


class MLNAlign(nn.Module):
    use_velocity = True

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        cond = MOTION_DIMS * 9  # nerf_encoding with 4 frequencies
        self.embed_ln = MotionLayerNorm(cfg.embed_dims, cond, cfg.embed_dims)
        self.pos_ln = MotionLayerNorm(cfg.embed_dims, cond, cfg.embed_dims)
        eye = torch.eye(4)
        self.register_buffer(
            "still", nerf_encoding(motion_features(eye, torch.zeros(2), torch.zeros(()))),
            persistent=False,
        )

    def memory(self, embed: torch.Tensor, pos: torch.Tensor, motion: torch.Tensor,
               dt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cond = nerf_encoding(motion)
        return self.embed_ln(embed, cond), self.pos_ln(pos, cond)

    def current(self, embed: torch.Tensor, pos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cond = self.still.expand(*embed.shape[:-1], -1)
        return self.embed_ln(embed, cond), self.pos_ln(pos, cond)


class ODEAlign(nn.Module):
    use_velocity = True

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d, k, c = cfg.ode_state_dims, cfg.ode_bases, cfg.embed_dims
        self.dims, self.bases = d, k
        self.paper = cfg.ode_form == "paper"
        self.encode = nn.Sequential(nn.Linear(c, d), nn.Tanh())  # φ
        # ψ: linear for the residual form; the paper maps back by a nonlinear layer
        self.decode = (nn.Sequential(nn.Linear(d, c), nn.ReLU(inplace=True), nn.Linear(c, c))
                       if self.paper else nn.Linear(d, c))
        self.skew = nn.Parameter(torch.randn(d, d) * 0.05)  # E = exp(A - Aᵀ)
        self.motion_mlp = nn.Sequential(
            nn.Linear(MOTION_DIMS, c), nn.ReLU(inplace=True), nn.Linear(c, c),
            nn.ReLU(inplace=True),
        )
        self.alpha = nn.Linear(c, k)
        self.diag = nn.Linear(c, k * d)
        # basis rates spread over time scales (softplus^-1 of 0.1 .. 3 per second)
        base = torch.logspace(-1, 0.5, d).expm1().log()
        self.diag_bias = nn.Parameter(base.repeat(k, 1) + 0.1 * torch.randn(k, d))

    def eigenbasis(self) -> torch.Tensor:
        """E (d, d), orthogonal for any parameter value: exp of a skew-symmetric matrix."""
        return torch.linalg.matrix_exp(self.skew - self.skew.T)

    def rates(self, motion: torch.Tensor) -> torch.Tensor:
        """Eigenvalues Σ_k α_k(m) D_k(m) (..., d), all <= 0, from motion features (..., 15)."""
        h = self.motion_mlp(motion)
        alpha = self.alpha(h).softmax(-1)  # (..., K)
        diag = -nn.functional.softplus(self.diag(h).unflatten(-1, (self.bases, self.dims))
                                       + self.diag_bias)  # (..., K, d)
        return (alpha[..., None] * diag).sum(-2)

    @staticmethod
    def advance(z: torch.Tensor, rates: torch.Tensor, dt: torch.Tensor,
                basis: torch.Tensor) -> torch.Tensor:
        """z(τ + Δt) = E exp(Δt Λ) Eᵀ z(τ) for z (..., d), rates (..., d), dt (...)."""
        y = z @ basis  # Eᵀ z as row vectors
        y = y * torch.exp(dt[..., None] * rates)
        return y @ basis.T

    def memory(self, embed: torch.Tensor, pos: torch.Tensor, motion: torch.Tensor,
               dt: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.advance(self.encode(embed), self.rates(motion), dt, self.eigenbasis())
        if self.paper:
            return self.decode(z), pos
        return embed + self.decode(z), pos

    def current(self, embed: torch.Tensor, pos: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.paper:  # the paper aligns the propagated queries only
            return embed, pos
        # Δt = 0: exp(0 · Λ) = I whatever m is, so the rates need not be computed
        return embed + self.decode(self.encode(embed)), pos


class AgeEmbedding(nn.Module):
    """Position offsets from time: each memory entry's age and the current frame's interval.

    Both go through a sinusoidal code over time scales of 0.1–3 s (the ages a 2 s memory
    holds) and a two-layer MLP; its last layer starts at zero, so a model trained without
    it is unchanged until training moves it.
    """

    SCALES_S = (0.1, 0.25, 0.5, 1.0, 2.0, 3.0)

    def __init__(self, dims: int) -> None:
        super().__init__()
        self.register_buffer("freq", 1.0 / torch.tensor(self.SCALES_S), persistent=False)
        n = 2 * (1 + 2 * len(self.SCALES_S))
        self.mlp = nn.Sequential(nn.Linear(n, dims), nn.ReLU(inplace=True), nn.Linear(dims, dims))
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)

    def code(self, t: torch.Tensor) -> torch.Tensor:
        ang = t[..., None] * self.freq
        return torch.cat([t[..., None], ang.sin(), ang.cos()], -1)

    def forward(self, age_s: torch.Tensor, interval_s: torch.Tensor) -> torch.Tensor:
        """age (B, M) s, interval (B,) s -> (B, M, C) offsets of the position embedding."""
        iv = interval_s[:, None].expand_as(age_s)
        return self.mlp(torch.cat([self.code(age_s), self.code(iv)], -1))


def make_temporal(cfg: ModelConfig) -> nn.Module:
    if cfg.temporal == "none":
        return NoAlign()
    if cfg.temporal == "mln":
        return MLNAlign(cfg)
    return ODEAlign(cfg)
