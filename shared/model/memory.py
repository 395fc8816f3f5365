"""The memory queue: the top-k object queries of past frames with what aligning them needs.

Fixed length with a validity mask, so batch shapes never change and a scene
change is a mask flip. Each entry keeps its own timestamp and ego pose: frames
may come at any interval, and every entry is aligned from *its* time to now
(which the ODE's semigroup property makes equivalent to stepping frame by frame).
Positions are stored in the entry's own ego frame so no float32 tensor ever
holds large global coordinates; poses are float64.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch


def gather_rows(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, M, ...) at per-item indices idx (B, K) -> (B, K, ...)."""
    view = idx.view(*idx.shape, *[1] * (x.dim() - 2))
    return x.gather(1, view.expand(-1, -1, *x.shape[2:]))


@dataclass(frozen=True)
class MemoryQueue:
    embed: torch.Tensor  # (B, M, C) decoder output of the query
    ref: torch.Tensor  # (B, M, 3) box centre, metres, ego frame at the entry's time
    velocity: torch.Tensor  # (B, M, 2) m/s, ego axes at the entry's time
    score: torch.Tensor  # (B, M) max class probability
    timestamp: torch.Tensor  # (B, M) int64 us
    ego_pose: torch.Tensor  # (B, M, 4, 4) float64 ego_to_global at the entry's time
    valid: torch.Tensor  # (B, M) bool

    @classmethod
    def empty(
        cls, batch: int, length: int, dims: int, device: torch.device | str = "cpu"
    ) -> MemoryQueue:
        eye = torch.eye(4, dtype=torch.float64, device=device).expand(batch, length, 4, 4)
        return cls(
            embed=torch.zeros(batch, length, dims, device=device),
            ref=torch.zeros(batch, length, 3, device=device),
            velocity=torch.zeros(batch, length, 2, device=device),
            score=torch.zeros(batch, length, device=device),
            timestamp=torch.zeros(batch, length, dtype=torch.int64, device=device),
            ego_pose=eye.clone(),
            valid=torch.zeros(batch, length, dtype=torch.bool, device=device),
        )

    @property
    def batch(self) -> int:
        return self.embed.shape[0]

    @property
    def length(self) -> int:
        return self.embed.shape[1]

    def reset(self, mask: torch.Tensor | None = None) -> MemoryQueue:
        """Forget everything for the batch items where mask (B,) is True (all if None)."""
        if mask is None:
            return replace(self, valid=torch.zeros_like(self.valid))
        return replace(self, valid=self.valid & ~mask.to(self.valid.device)[:, None])

    def detach(self) -> MemoryQueue:
        return replace(self, embed=self.embed.detach(), ref=self.ref.detach(),
                       velocity=self.velocity.detach(), score=self.score.detach())

    def motion(
        self, now_us: torch.Tensor, now_pose: torch.Tensor, max_age_s: float
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Per entry: Δt to now (B, M) s, entry-ego -> now-ego transform (B, M, 4, 4), usable mask.

        An entry is usable if valid, not from the future and at most max_age_s old.
        Empty slots get Δt 0 and the identity transform: their timestamp 0 would
        otherwise put Δt ≈ 1.7e9 s into the motion features (masked, but garbage).
        """
        dt = (now_us[:, None] - self.timestamp).double() * 1e-6
        rel = torch.linalg.solve(now_pose.double()[:, None], self.ego_pose)  # inv(now) @ then
        usable = self.valid & (dt >= 0) & (dt <= max_age_s)
        dt = dt.masked_fill(~self.valid, 0.0)
        eye = torch.eye(4, dtype=rel.dtype, device=rel.device)
        rel = torch.where(self.valid[..., None, None], rel, eye)
        return dt.float(), rel.float(), usable

    def push(
        self,
        embed: torch.Tensor,
        ref: torch.Tensor,
        velocity: torch.Tensor,
        score: torch.Tensor,
        timestamp: torch.Tensor,
        ego_pose: torch.Tensor,
        topk: int,
        candidate: torch.Tensor | None = None,
    ) -> MemoryQueue:
        """Prepend the top-k candidates (by score) of a frame; keep the newest valid entries.

        embed (B, Q, C), ref (B, Q, 3) and velocity (B, Q, 2) in the frame's ego frame,
        score (B, Q), timestamp (B,) us, ego_pose (B, 4, 4); candidate (B, Q) bool marks
        queries allowed in (e.g. not padding).
        """
        if candidate is not None:
            score = score.masked_fill(~candidate, -1.0)
        k = min(topk, score.shape[1])
        top_score, idx = score.topk(k, dim=1)

        def take(x: torch.Tensor) -> torch.Tensor:
            return gather_rows(x, idx)

        b = self.batch
        new = MemoryQueue(
            embed=take(embed), ref=take(ref), velocity=take(velocity), score=top_score.clamp(min=0),
            timestamp=timestamp.to(self.timestamp.device).view(b, 1).expand(b, k),
            ego_pose=ego_pose.double().to(self.ego_pose.device).view(b, 1, 4, 4).expand(b, k, 4, 4),
            valid=top_score >= 0,
        )
        cat = {f: torch.cat([getattr(new, f), getattr(self, f)], 1)
               for f in self.__dataclass_fields__}
        # valid entries first, newest first among them (stable sort keeps the order)
        order = torch.sort((~cat["valid"]).to(torch.uint8), dim=1, stable=True).indices
        order = order[:, : self.length]
        return MemoryQueue(**{f: gather_rows(x, order) for f, x in cat.items()})
