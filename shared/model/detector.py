"""`LASPDetector`: the assembled model, frame by frame with a memory queue.

One frame: cameras -> backbone -> features + 3D PE; queries = [denoising (training)
| new learnable | propagated from memory, temporally aligned] -> decoder -> heads per
layer -> trajectories for the final layer's queries -> memory push. Training and the
streaming `step` run the same `forward_frame`.

The network is `cfg` (ModelConfig); it knows nothing of how it is trained. What a
training frame adds comes in as arguments of `forward_frame`, read in training mode
only: the denoising queries (`DenoisingQueries`, built from the frame's targets by
shared/training/denoising.py) and the queries given trajectories (`train_traj_topk`);
`detach_memory` keeps the memory's embeddings out of the graph. The training side
(`shared.training.denoising.forward_clip`) fills them from its recipe; in eval mode
none of them changes an output.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from .backbone import pooled_tokens
from .config import ModelConfig
from .decoder import Decoder, attention_allowed
from .encoders import make_backbone
from .heads import DenseHead, DetectionHead, MotionCue, decode_code
from .inputs import FrameBatch
from .intention import IntentionHead
from .memory import MemoryQueue, gather_rows
from .outputs import DenoisingQueries, FrameOutput
from .position import PositionEmbedding3D, QueryPositionEmbedding, normalize_points
from .precision import compute_precision, outputs_to_float
from .proposals import ProposalQueries
from .temporal import AgeEmbedding, make_temporal, motion_features, propagate_reference

# query groups a diagnostic run may switch off (LASPDetector.ablate): the dense proposals,
# the propagated queries (the memory stays as keys), the older memory entries as keys
ABLATIONS = ("proposals", "propagated", "temporal-keys")


def suppressed_proposals(ref_norm: torch.Tensor, anchors: torch.Tensor, owner: torch.Tensor,
                         pc_range: tuple[float, ...], radius_m: float) -> torch.Tensor:
    """(B, P) True where a proposal (normalised reference (B, P, 3)) lies within radius_m
    (BEV) of an anchor (B, M, 3) metres of a propagated query that owns its object (B, M)."""
    lo = ref_norm.new_tensor(pc_range[:2])
    hi = ref_norm.new_tensor(pc_range[3:5])
    xy = lo + ref_norm[..., :2] * (hi - lo)
    near = torch.cdist(xy.float(), anchors[..., :2].float()) < radius_m  # (B, P, M)
    return (near & owner[:, None, :]).any(-1)


class LASPDetector(nn.Module):
    def __init__(self, cfg: ModelConfig, intention_points: np.ndarray | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        c = cfg.embed_dims
        self.backbone = make_backbone(cfg)
        self.pe = PositionEmbedding3D(cfg)
        self.query_pos = QueryPositionEmbedding(c)
        self.reference_points = nn.Embedding(cfg.num_queries, 3)
        nn.init.uniform_(self.reference_points.weight, 0.0, 1.0)  # spread over the range
        self.temporal = make_temporal(cfg)
        self.decoder = Decoder(c, cfg.num_heads, cfg.ffn_dims, cfg.num_layers, cfg.dropout)
        self.heads = nn.ModuleList(DetectionHead(cfg) for _ in range(cfg.num_layers))
        self.intention = IntentionHead(cfg, intention_points)
        self.dense = DenseHead(cfg) if cfg.aux_dense else None
        self.proposals = ProposalQueries(cfg) if cfg.num_proposals > 0 else None
        self.dn_label = nn.Embedding(cfg.num_classes, c)
        self.age = AgeEmbedding(c) if cfg.age_embedding else None
        # diagnostics only (lasp eval --ablate): query groups masked out of every frame
        self.ablate: frozenset[str] = frozenset()

    # -- state
    @property
    def intention_points(self) -> np.ndarray:
        return self.intention.intention_points.detach().cpu().numpy().copy()

    def set_intention_points(self, points: np.ndarray) -> None:
        pts = torch.as_tensor(np.asarray(points, np.float32))
        if pts.shape != self.intention.intention_points.shape:
            raise ValueError(f"intention points {tuple(pts.shape)}, expected "
                             f"{tuple(self.intention.intention_points.shape)}")
        self.intention.intention_points.copy_(pts)

    def init_memory(self, batch: int = 1, device: torch.device | str | None = None) -> MemoryQueue:
        dev = device if device is not None else self.reference_points.weight.device
        return MemoryQueue.empty(batch, self.cfg.memory_len, self.cfg.embed_dims, dev)

    # -- one frame
    def forward_frame(
        self,
        batch: FrameBatch,
        memory: MemoryQueue | None = None,
        denoising: DenoisingQueries | None = None,
        traj_index: torch.Tensor | None = None,
        *,
        train_traj_topk: int = 0,
        detach_memory: bool = True,
    ) -> tuple[FrameOutput, MemoryQueue]:
        """One frame for B items.

        In training mode, `denoising` queries (None: none) join the decoder's, and the
        `train_traj_topk` best-scoring matching queries get trajectories (0: every one);
        in eval mode both are ignored and `cfg.traj_topk` queries get them. An explicit
        `traj_index` (B, P) picks them in either mode. `detach_memory` pushes the
        frame's embeddings into the memory without their gradient.
        """
        cfg = self.cfg
        b = batch.batch
        feats = self.backbone(batch.images)  # (B, N, C, h, w)
        keys = pooled_tokens(feats, cfg.token_pool)
        feat_pos = self.pe(batch.intrinsics.float(), batch.sensor_to_ego.float(),
                           keys.shape[-2:], cfg.token_pool)
        tokens = keys.permute(0, 1, 3, 4, 2).reshape(b, -1, cfg.embed_dims)
        feat_pos = feat_pos.reshape(b, -1, cfg.embed_dims)

        memory = (self.init_memory(b, feats.device) if memory is None else memory)
        memory = memory.reset(batch.reset)
        dt, rel, usable = memory.motion(batch.timestamp, batch.ego_to_global, cfg.memory_max_age_s)
        anchor_m, _ = propagate_reference(memory.ref, memory.velocity, dt, rel,
                                          self.temporal.use_velocity)
        ref_m = normalize_points(anchor_m, cfg.pc_range).clamp(0, 1)
        emb_m, pos_m = self.temporal.memory(
            memory.embed, self.query_pos(ref_m), motion_features(rel, memory.velocity, dt), dt
        )
        p = cfg.num_propagated
        age_offset = None
        if self.age is not None:  # the newest usable entry's age is the frame interval
            interval = dt.masked_fill(~usable, torch.inf).amin(1)
            interval = interval.masked_fill(~torch.isfinite(interval), 0.0)
            pos_m = pos_m + self.age(dt, interval)

            def age_offset(n: int) -> torch.Tensor:  # current queries: age 0
                return self.age(dt.new_zeros(b, n), interval)
        cue = None
        if cfg.velocity_cue:  # where the memory's objects were, moved by ego motion only
            prev_c, prev_v = propagate_reference(memory.ref, memory.velocity, dt, rel, False)
            cue = MotionCue(prev_c, prev_v, dt,
                            usable & (memory.score >= cfg.velocity_cue_min_score))

        ref_new = self.reference_points.weight.clamp(0, 1)[None].expand(b, -1, -1)
        emb_new = feats.new_zeros(b, cfg.num_queries, cfg.embed_dims)
        dense = None
        if self.dense is not None and (self.training or self.proposals is not None):
            dense = self.dense(feats)
        if self.proposals is not None:
            assert dense is not None
            emb_prop, ref_prop = self.proposals(feats, dense, batch.intrinsics.float(),
                                                batch.sensor_to_ego.float())
            emb_new, ref_new = torch.cat([emb_new, emb_prop], 1), torch.cat([ref_new, ref_prop], 1)
        emb_new, pos_new = self.temporal.current(emb_new, self.query_pos(ref_new))
        if age_offset is not None:
            pos_new = pos_new + age_offset(pos_new.shape[1])
        dn = denoising if self.training else None
        embs, poss, refs = [emb_new, emb_m[:, :p]], [pos_new, pos_m[:, :p]], [ref_new, ref_m[:, :p]]
        if dn is not None:
            emb_dn, pos_dn = self.temporal.current(self.dn_label(dn.labels),
                                                   self.query_pos(dn.ref_norm))
            if age_offset is not None:
                pos_dn = pos_dn + age_offset(pos_dn.shape[1])
            embs, poss, refs = [emb_dn, *embs], [pos_dn, *poss], [dn.ref_norm, *refs]
        query, pos, ref = torch.cat(embs, 1), torch.cat(poss, 1), torch.cat(refs, 1)
        current_valid = usable.new_ones(b, cfg.num_current)
        # no propagated query owns an object while they are masked out (--ablate propagated)
        if (self.proposals is not None and cfg.proposal_suppress_m > 0
                and "propagated" not in self.ablate):
            owner = usable[:, :p] & (memory.score[:, :p] >= cfg.proposal_suppress_score)
            current_valid[:, cfg.num_queries:] = ~suppressed_proposals(
                ref_new[:, cfg.num_queries:], anchor_m[:, :p], owner, cfg.pc_range,
                cfg.proposal_suppress_m)
        propagated_valid, key_valid = usable[:, :p], usable[:, p:]
        if self.ablate:
            current_valid[:, cfg.num_queries:] &= "proposals" not in self.ablate
            propagated_valid = propagated_valid & ("propagated" not in self.ablate)
            key_valid = key_valid & ("temporal-keys" not in self.ablate)
        matching_valid = torch.cat([current_valid, propagated_valid], 1)
        allowed = attention_allowed(dn, matching_valid, key_valid)
        hs = self.decoder(query, pos, tokens, feat_pos, emb_m[:, p:], pos_m[:, p:], allowed)

        d = 0 if dn is None else dn.size
        outs = [head(hs[i], ref, cue) for i, head in enumerate(self.heads)]
        logits, code, attr = (torch.stack([o[j] for o in outs]) for j in range(3))
        final = hs[-1][:, d:]
        m_logits, m_code = logits[:, :, d:], code[:, :, d:]
        score = m_logits[-1].detach().sigmoid().amax(-1).masked_fill(~matching_valid, -1.0)
        if traj_index is None:
            k = train_traj_topk if self.training else cfg.traj_topk
            if k <= 0 or k >= final.shape[1]:
                traj_index = torch.arange(final.shape[1], device=feats.device).expand(b, -1)
            else:
                traj_index = score.topk(k, dim=1).indices
        boxes = decode_code(m_code[-1].detach())

        def pick(x: torch.Tensor) -> torch.Tensor:
            return gather_rows(x, traj_index)

        traj, traj_logits, anchor = self.intention(
            final, matching_valid, traj_index, pick(boxes.center), pick(boxes.yaw),
            pick(m_logits[-1].detach().argmax(-1)), pick(boxes.velocity),
        )
        new_memory = memory.push(
            final.detach() if detach_memory else final, boxes.center, boxes.velocity,
            score, batch.timestamp, batch.ego_to_global, cfg.memory_topk, matching_valid,
        )
        out = FrameOutput(
            logits=m_logits, code=m_code, attr=attr[:, :, d:], ref_norm=ref[:, d:],
            query_valid=matching_valid, traj=traj, traj_logits=traj_logits, traj_anchor=anchor,
            traj_index=traj_index, timestamp=batch.timestamp, ego_to_global=batch.ego_to_global,
            intrinsics=batch.intrinsics, sensor_to_ego=batch.sensor_to_ego, dn=dn,
            dn_logits=None if dn is None else logits[:, :, :d],
            dn_code=None if dn is None else code[:, :, :d], dense=dense,
        )
        return out, new_memory

    def forward(self, batch: FrameBatch, memory: MemoryQueue | None = None
                ) -> tuple[FrameOutput, MemoryQueue]:
        return self.forward_frame(batch, memory)

    # -- streaming
    def step(self, batch: FrameBatch, memory: MemoryQueue | None = None,
             precision: str = "fp32") -> tuple[FrameOutput, MemoryQueue]:
        """One streaming frame without autograd; call `eval()` once beforehand.

        `precision` "bf16" computes under bf16 autocast; output and memory come back fp32.
        """
        with torch.inference_mode(), compute_precision(precision, batch.images.device):
            out, memory = self.forward_frame(batch, memory)
        return outputs_to_float(out), outputs_to_float(memory)
