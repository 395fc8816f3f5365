"""Per-layer prediction heads (class, box, velocity, attribute) and the auxiliary dense head.

The box code is (x, y, z, log w, log l, log h, sin yaw, cos yaw, vx, vy) in the
ego frame, metres: log sizes and sin/cos keep the regression smooth (no wrap at
±π, no negative sizes). Centres are predicted as offsets from each query's
reference point in inverse-sigmoid space, so a query stays near its anchor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from ..classes import ATTRIBUTE_INDEX, CLASS_ATTRIBUTES, DETECTION_CLASSES
from .config import ModelConfig
from .outputs import DenseOutput
from .position import denormalize_points, inverse_sigmoid

PRIOR_BIAS = -math.log((1 - 0.01) / 0.01)  # focal-loss prior: start at p = 0.01


def attribute_mask(num_classes: int, num_attributes: int) -> torch.Tensor:
    """(classes, attributes) True where the class may carry the attribute: the attribute
    head's valid outputs, for the loss and for decoding alike."""
    mask = torch.zeros(num_classes, num_attributes, dtype=torch.bool)
    for c, name in enumerate(DETECTION_CLASSES[:num_classes]):
        for a in CLASS_ATTRIBUTES[name]:
            mask[c, ATTRIBUTE_INDEX[a]] = True
    return mask


def mlp(cin: int, hidden: int, cout: int, layers: int = 2) -> nn.Sequential:
    mods: list[nn.Module] = []
    for i in range(layers - 1):
        mods += [nn.Linear(cin if i == 0 else hidden, hidden), nn.ReLU(inplace=True)]
    mods.append(nn.Linear(hidden if layers > 1 else cin, cout))
    return nn.Sequential(*mods)


def encode_boxes(
    center: torch.Tensor, size: torch.Tensor, yaw: torch.Tensor, velocity: torch.Tensor
) -> torch.Tensor:
    """Box code (..., 10) from ego-frame centre (..., 3), size w,l,h (..., 3), yaw, velocity."""
    return torch.cat(
        [center, size.clamp(min=1e-3).log(), yaw.sin()[..., None], yaw.cos()[..., None], velocity],
        dim=-1,
    )


@dataclass(frozen=True)
class DecodedBoxes:
    center: torch.Tensor  # (..., 3) m, ego frame
    size: torch.Tensor  # (..., 3) w, l, h
    yaw: torch.Tensor  # (...)
    velocity: torch.Tensor  # (..., 2)


def decode_code(code: torch.Tensor) -> DecodedBoxes:
    return DecodedBoxes(
        center=code[..., :3], size=code[..., 3:6].exp(),
        yaw=torch.atan2(code[..., 6], code[..., 7]), velocity=code[..., 8:10],
    )


@dataclass(frozen=True)
class MotionCue:
    """Where objects were: the memory entries a query may be the same object as.

    prev_center (B, M, 3): each entry's box centre moved into the current ego frame by
    the ego motion only (not by its velocity); prev_velocity (B, M, 2) the entry's
    velocity (current ego axes); dt (B, M) s since its frame; valid (B, M) usable entries.
    """

    prev_center: torch.Tensor
    prev_velocity: torch.Tensor
    dt: torch.Tensor
    valid: torch.Tensor


MOTION_CUE_MIN_DT_S = 0.04  # below half a 12 Hz sweep a displacement says nothing about speed
MOTION_CUE_MAX_DT_S = 0.7  # older entries: the object may have turned, stopped or left
ASSOCIATION_SPEED_MPS = 12.0  # an entry farther than this x its Δt is another object ...
ASSOCIATION_RADIUS_M = (1.0, 4.0)  # ... within these bounds (m)
MOTION_CUE_DIMS = 7  # observed v (2), previous v (2), |difference| (1), dt (1), associated (1)


def associate(centre_xy: torch.Tensor, cue: MotionCue, max_dt_s: float | None = None,
              prefer_longest: bool = False, radius_max_m: float | None = None,
              gate_on_prediction: bool = False,
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The memory entry (BEV) of each query centre (B, Q, 2) within its radius.

    By default the nearest one. With `prefer_longest` the cost is the distance as a
    fraction of the entry's radius minus its age as a fraction of `max_dt_s`: among
    entries of one object the oldest wins, because per-frame jitter (~0.5 m) divided
    by a longer baseline is a smaller velocity error; the distance term still keeps a
    moving object from taking a neighbour's older entry. `max_dt_s` defaults to
    MOTION_CUE_MAX_DT_S (read at call time, so a bench can widen the window).

    The reach is ASSOCIATION_SPEED_MPS x Δt within ASSOCIATION_RADIUS_M, whose upper
    bound `radius_max_m` replaces: at Orin's 556 ms gaps a 4 m bound loses every object
    faster than ~7 m/s. With `gate_on_prediction` the distance is taken to where the
    entry's own velocity puts it now (a tracker's gate), not to where it was, so a fast
    object is near its own entry and far from a standing neighbour's; the displacement
    the cue measures is still from where the entry was.

    Returns the entry's centre (B, Q, 2), velocity (B, Q, 2), Δt (B, Q) and whether one
    was found (B, Q).
    """
    max_dt = MOTION_CUE_MAX_DT_S if max_dt_s is None else max_dt_s
    dt = cue.dt.float()
    where = cue.prev_center[..., :2].float()
    if gate_on_prediction:
        where = where + cue.prev_velocity.float() * dt[..., None]
    dist = torch.cdist(centre_xy.float(), where)  # (B, Q, M)
    lo, hi = ASSOCIATION_RADIUS_M
    radius = (ASSOCIATION_SPEED_MPS * dt).clamp(lo, hi if radius_max_m is None else radius_max_m)
    ok = (cue.valid & (dt >= MOTION_CUE_MIN_DT_S) & (dt <= max_dt))[:, None, :]
    ok = ok & (dist <= radius[:, None, :])
    cost = dist / radius[:, None, :] - dt[:, None, :] / max_dt if prefer_longest else dist
    best = cost.masked_fill(~ok, float("inf")).argmin(-1)  # (B, Q)
    found = ok.any(-1)

    def take(x: torch.Tensor) -> torch.Tensor:
        idx = best.view(*best.shape, *[1] * (x.dim() - 2))
        return x.float().gather(1, idx.expand(-1, -1, *x.shape[2:]))

    return take(cue.prev_center[..., :2]), take(cue.prev_velocity), take(dt), found


class VelocityFromMotion(nn.Module):
    """Velocity = gated blend of the observed displacement rate and the matched entry's own
    velocity, plus a residual from the query content.

    Each query's box is associated with the nearest memory entry of the last frames
    (ego-motion compensated): if it is the same object, the centre now minus the
    centre then, over Δt, *measures* the velocity, whether the query was propagated
    or proposed afresh this frame. Regressing velocity from one frame's appearance
    alone collapses to the median (0 m/s in a mostly static world). The blend is an
    alpha filter whose gain the network learns from the content and the cue (a long
    Δt, a large disagreement with the entry's velocity); queries with no entry in
    reach get only the residual.
    """

    def __init__(self, dims: int, max_dt_s: float = MOTION_CUE_MAX_DT_S,
                 prefer_longest: bool = False, residual_max: float = 0.0,
                 radius_max_m: float | None = None, gate_on_prediction: bool = False) -> None:
        super().__init__()
        self.gate = mlp(dims + MOTION_CUE_DIMS, dims // 2, 1)
        nn.init.zeros_(self.gate[-1].weight)
        nn.init.zeros_(self.gate[-1].bias)  # start at an even blend
        self.max_dt_s = max_dt_s
        self.prefer_longest = prefer_longest
        self.residual_max = residual_max
        self.radius_max_m = radius_max_m
        self.gate_on_prediction = gate_on_prediction

    def forward(self, x: torch.Tensor, centre: torch.Tensor, residual: torch.Tensor,
                cue: MotionCue) -> torch.Tensor:
        c = centre.detach()[..., :2].float()
        prev_c, prev_v, dt, found = associate(c, cue, self.max_dt_s, self.prefer_longest,
                                              self.radius_max_m, self.gate_on_prediction)
        if self.residual_max > 0:  # a bounded correction: it cannot invent 26 m/s outliers
            residual = self.residual_max * torch.tanh(residual / self.residual_max)
        has = found[..., None].float()
        observed = (c - prev_c) / dt.clamp(min=MOTION_CUE_MIN_DT_S)[..., None] * has
        prev = prev_v * has
        feats = torch.cat([observed / 10.0, prev / 10.0,
                           (observed - prev).norm(dim=-1, keepdim=True) / 10.0,
                           dt[..., None] * has, has], -1)
        gain = torch.sigmoid(self.gate(torch.cat([x, feats.to(x.dtype)], -1))).float()
        return (has * (gain * observed + (1 - gain) * prev)).to(residual.dtype) + residual


class DetectionHead(nn.Module):
    """One decoder layer's heads: logits (…, classes), box code (…, 10), attribute logits."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        c = cfg.embed_dims
        self.pc_range = cfg.pc_range
        self.cls = mlp(c, c, cfg.num_classes)
        self.reg = mlp(c, c, 10, layers=3)
        self.attr = mlp(c, c, cfg.num_attributes)
        self.motion = (VelocityFromMotion(c, cfg.velocity_cue_max_dt_s,
                                          cfg.velocity_cue_prefer_longest,
                                          cfg.velocity_residual_max,
                                          cfg.velocity_cue_radius_max_m,
                                          cfg.velocity_cue_gate_predicted)
                       if cfg.velocity_cue else None)
        nn.init.constant_(self.cls[-1].bias, PRIOR_BIAS)

    def forward(
        self, x: torch.Tensor, ref_norm: torch.Tensor, cue: MotionCue | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        raw = self.reg(x)
        centre = denormalize_points(
            (inverse_sigmoid(ref_norm) + raw[..., :3]).sigmoid(), self.pc_range
        )
        velocity = raw[..., 8:10]
        if self.motion is not None and cue is not None:
            velocity = self.motion(x, centre, velocity, cue)
        code = torch.cat([centre, raw[..., 3:8], velocity], dim=-1)
        return self.cls(x), code, self.attr(x)


class DenseHead(nn.Module):
    """Per-pixel outputs: a class heatmap of projected box centres, log depth, sub-cell offset.

    In training it gives the image encoder a direct, dense signal (where objects
    are, how far) long before the sparse decoder matches anything; with
    `num_proposals` its peaks, lifted to 3D, also seed queries (see proposals.py),
    which is why the offset head exists only then (a stride-16 cell is ~1 m wide at 20 m).
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        c = cfg.embed_dims
        self.body = nn.Sequential(nn.Conv2d(c, c, 3, padding=1), nn.ReLU(inplace=True))
        self.heat = nn.Conv2d(c, cfg.num_classes, 1)
        self.depth = nn.Conv2d(c, 1, 1)
        self.offset = nn.Conv2d(c, 2, 1) if cfg.num_proposals > 0 else None
        nn.init.constant_(self.heat.bias, PRIOR_BIAS)

    def forward(self, feats: torch.Tensor) -> DenseOutput:
        b, n = feats.shape[:2]
        h = self.body(feats.flatten(0, 1))
        heat, depth = self.heat(h), self.depth(h)
        offset = None if self.offset is None else self.offset(h)

        def per_camera(x: torch.Tensor) -> torch.Tensor:
            return x.view(b, n, *x.shape[1:])

        return DenseOutput(
            heat=per_camera(heat), depth=per_camera(depth)[:, :, 0],
            offset=None if offset is None else per_camera(offset),
        )
