"""Intention-guided trajectory prediction: per-class intention points and the predictive head.

Intention points are k-means centres of where ground-truth agents of each
class actually end up after the horizon, in the agent's own frame (x forward).
Each point seeds one mode query, so K modes start spread over plausible
futures (go straight, turn, stop, …) instead of collapsing onto one. A light
decoder fuses the mode queries with the detection queries and refines the
trajectories layer by layer, re-encoding each layer's endpoints.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from ..classes import DETECTION_CLASSES
from .config import ModelConfig
from .decoder import Attention
from .heads import mlp
from .position import normalize_points, sine_embed

if TYPE_CHECKING:
    from ..data.reader import Dataset

AGENT_EXTENT_M = 60.0  # agent-frame coordinates are coded over ±this
SPEED_SCALE_MPS = 10.0  # agent-frame velocities enter the head in these units


def kmeans(points: np.ndarray, k: int, seed: int, iters: int = 100) -> np.ndarray:
    """k centres (k, 2) of points (n, 2), k-means++ initialised; deterministic by seed.

    With fewer distinct points than k, the missing centres repeat existing ones.
    """
    pts = np.asarray(points, np.float64)
    distinct = np.unique(pts, axis=0)
    if len(distinct) <= k:
        reps = np.resize(np.arange(len(distinct)), k)
        return distinct[reps]
    from scipy.cluster.vq import kmeans2  # only a run from scratch needs it (not gpu.sh's)

    with warnings.catch_warnings():
        # a centre left without points keeps its place, which is what we want
        warnings.filterwarnings("ignore", "One of the clusters is empty")
        c, _ = kmeans2(pts, k, iter=iters, minit="++", rng=np.random.default_rng(seed))
    # a stable order: by distance travelled, then angle (modes comparable across seeds)
    order = np.lexsort((np.arctan2(c[:, 1], c[:, 0]), np.round(np.hypot(c[:, 0], c[:, 1]), 3)))
    return c[order]


def default_intention_points(num_classes: int, k: int, horizon_s: float) -> np.ndarray:
    """A generic fan (stop, slow and fast straight, left and right turns) before any data."""
    speeds = np.array([0.0, 2.0, 8.0, 8.0, 8.0, 14.0])[:k]
    angles = np.array([0.0, 0.0, 0.0, 0.35, -0.35, 0.0])[:k]
    pts = np.stack([np.cos(angles), np.sin(angles)], -1) * (speeds * horizon_s)[:, None]
    pts = np.resize(pts, (k, 2)) if len(pts) < k else pts
    return np.broadcast_to(pts, (num_classes, k, 2)).astype(np.float32).copy()


def compute_intention_points(
    dataset: Dataset,
    num_modes: int = 6,
    horizon_s: float = 2.0,
    seed: int = 0,
    frame_stride: int = 1,
) -> np.ndarray:
    """(classes, K, 2) k-means centres of GT endpoints at the horizon, in each agent's frame.

    Give it the training split (`Dataset(root, split="train")`); classes without
    any endpoint fall back to `default_intention_points`.
    """
    per_class: list[list[np.ndarray]] = [[] for _ in DETECTION_CLASSES]
    for frame in dataset.frames[::frame_stride]:
        gt = dataset.ground_truth(frame)
        if len(gt.boxes) == 0:
            continue
        xy, valid, _ = dataset.future_trajectories(frame, gt.instance, horizon_s, horizon_s)
        ok = valid[:, -1]
        if not ok.any():
            continue
        b = gt.boxes
        rel = xy[ok, -1] - b.center[ok, :2]
        c, s = np.cos(b.yaw[ok]), np.sin(b.yaw[ok])
        local = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], -1)
        for label in np.unique(b.label[ok]):
            per_class[label].append(local[b.label[ok] == label])
    fallback = default_intention_points(len(DETECTION_CLASSES), num_modes, horizon_s)
    out = fallback.copy()
    for label, chunks in enumerate(per_class):
        if chunks:
            out[label] = kmeans(np.concatenate(chunks), num_modes, seed + label)
    return out.astype(np.float32)


def to_ego(local: torch.Tensor, centre_xy: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """Agent-frame points (B, P, K, ..., 2) -> ego frame, by each agent's centre and yaw (B, P)."""
    extra = local.dim() - 3
    shape = (*yaw.shape, *[1] * extra)
    c, s = yaw.cos().view(shape), yaw.sin().view(shape)
    x, y = local[..., 0], local[..., 1]
    out = torch.stack([c * x - s * y, s * x + c * y], -1)
    return out + centre_xy.view(*centre_xy.shape[:2], *[1] * extra, 2)


class TrajectoryLayer(nn.Module):
    """Modes of one agent talk to each other, then to all detection queries of the frame."""

    def __init__(self, dims: int, heads: int, ffn: int, steps: int) -> None:
        super().__init__()
        self.mode_attn = Attention(dims, heads)
        self.agent_attn = Attention(dims, heads)
        self.ffn = mlp(dims, ffn, dims)
        self.norms = nn.ModuleList(nn.LayerNorm(dims) for _ in range(3))
        self.traj = mlp(dims, dims, steps * 2)
        self.mode = mlp(dims, dims, 1)

    def forward(
        self, q: torch.Tensor, pos: torch.Tensor, det: torch.Tensor, det_valid: torch.Tensor
    ) -> torch.Tensor:
        b, p, k, c = q.shape
        x = (q + pos).view(b * p, k, c)
        q = self.norms[0](q + self.mode_attn(x, x, q.view(b * p, k, c)).view(b, p, k, c))
        allowed = det_valid[:, None, :].expand(b, p * k, -1)
        y = self.agent_attn((q + pos).view(b, p * k, c), det, det, allowed)
        q = self.norms[1](q + y.view(b, p, k, c))
        return self.norms[2](q + self.ffn(q))


class IntentionHead(nn.Module):
    """Detection queries + boxes -> K trajectories per query at every layer, with mode logits."""

    def __init__(self, cfg: ModelConfig, intention_points: np.ndarray | None = None) -> None:
        super().__init__()
        c, self.k, self.steps = cfg.embed_dims, cfg.num_modes, cfg.traj_steps
        self.pc_range = cfg.pc_range
        pts = (default_intention_points(cfg.num_classes, cfg.num_modes, cfg.traj_horizon_s)
               if intention_points is None else np.asarray(intention_points, np.float32))
        if pts.shape != (cfg.num_classes, cfg.num_modes, 2):
            raise ValueError(f"intention points {pts.shape}, expected "
                             f"{(cfg.num_classes, cfg.num_modes, 2)}")
        self.register_buffer("intention_points", torch.from_numpy(pts.copy()))
        times = torch.tensor(cfg.traj_times, dtype=torch.float32)
        self.register_buffer("time_frac", times / times[-1], persistent=False)
        self.register_buffer("times", times, persistent=False)
        self.velocity_anchor = cfg.traj_velocity_anchor
        self.feats = c // 2
        self.intent_mlp = mlp(2 * self.feats, c, c)  # intention point, agent frame
        self.pos_mlp = mlp(3 * self.feats, c, c)  # endpoint, ego frame
        self.det_proj = nn.Linear(c, c)
        # the box's velocity in its own frame: how far along each intention it already goes
        # (zero-initialised, so a checkpoint trained without it starts where it was)
        self.vel_proj = mlp(2, c, c) if cfg.velocity_cue else None
        if self.vel_proj is not None:
            nn.init.zeros_(self.vel_proj[-1].weight)
            nn.init.zeros_(self.vel_proj[-1].bias)
        self.layers = nn.ModuleList(
            TrajectoryLayer(c, cfg.num_heads, cfg.ffn_dims, cfg.traj_steps)
            for _ in range(cfg.traj_layers)
        )

    def _pos(self, end_local: torch.Tensor, centre: torch.Tensor, yaw: torch.Tensor
             ) -> torch.Tensor:
        end_ego = to_ego(end_local, centre[..., :2], yaw)
        z = centre[..., 2:3, None].expand(*end_ego.shape[:-1], 1)
        u = normalize_points(torch.cat([end_ego, z], -1), self.pc_range).clamp(0, 1)
        return self.pos_mlp(sine_embed(u, self.feats))

    def forward(
        self, det: torch.Tensor, det_valid: torch.Tensor, index: torch.Tensor,
        centre: torch.Tensor, yaw: torch.Tensor, label: torch.Tensor,
        velocity: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Trajectories for the queries det[b, index[b]].

        det (B, Q, C) decoder output, det_valid (B, Q), index (B, P); centre (B, P, 3),
        yaw (B, P), label (B, P) and velocity (B, P, 2) of those queries' boxes (ego
        frame, no gradient; velocity is used only by models with `velocity_cue`).
        Returns ego-frame xy (L, B, P, K, S, 2), mode logits (L, B, P, K) and the
        anchors (B, P, K, S, 2): straight lines to each intention point, ego frame,
        which decide the winning mode in the loss (MTR-style, stable from step one).
        """
        b, p = index.shape
        sel = det.gather(1, index[..., None].expand(-1, -1, det.shape[-1]))  # (B, P, C)
        pts = self.intention_points[label]  # (B, P, K, 2) agent frame
        q = self.intent_mlp(sine_embed((pts / (2 * AGENT_EXTENT_M) + 0.5).clamp(0, 1), self.feats))
        q = q + self.det_proj(sel)[:, :, None]
        v_local = None
        if velocity is not None:
            c, s = yaw.cos(), yaw.sin()  # ego axes -> agent frame (x forward)
            v = velocity.detach()
            v_local = torch.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]],
                                  -1)
        if self.vel_proj is not None and v_local is not None:
            q = q + self.vel_proj(v_local / SPEED_SCALE_MPS)[:, :, None]
        local = pts[..., None, :] * self.time_frac[:, None]  # straight to the point: (B,P,K,S,2)
        anchor = to_ego(local, centre[..., :2], yaw)
        if self.velocity_anchor and v_local is not None:  # constant velocity, every mode
            cv = v_local[:, :, None, None, :] * self.times[:, None]  # (B, P, 1, S, 2)
            local = cv.expand_as(local)
        trajs, logits = [], []
        for layer in self.layers:
            pos = self._pos(local[..., -1, :].detach(), centre, yaw)
            q = layer(q, pos, det, det_valid)
            local = local.detach() + layer.traj(q).view(b, p, self.k, self.steps, 2)
            trajs.append(to_ego(local, centre[..., :2], yaw))
            logits.append(layer.mode(q)[..., 0])
        return torch.stack(trajs), torch.stack(logits), anchor
