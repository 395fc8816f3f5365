"""Model outputs -> global-frame `Boxes` with multimodal trajectories (what plugins publish)."""

from __future__ import annotations

import numpy as np
import torch

from ..boxes import Boxes
from ..classes import ATTRIBUTE_INDEX, DETECTION_CLASSES, MOVING_ATTRIBUTE
from .heads import attribute_mask, decode_code
from .outputs import FrameOutput

# per class: the index of its in-motion attribute, -1 for classes that never move
_MOVING_INDEX = torch.tensor([ATTRIBUTE_INDEX[a] if (a := MOVING_ATTRIBUTE[c]) else -1
                              for c in DETECTION_CLASSES])


def moving_probability(label: torch.Tensor, attr_logits: torch.Tensor,
                       mask: torch.Tensor) -> torch.Tensor:
    """P(in motion) of each box (n,) from its attribute logits among those its class may
    carry (`mask` (n, A)); 0 for classes that never move (cones, barriers)."""
    moving = _MOVING_INDEX.to(label.device)[label]
    prob = attr_logits.masked_fill(~mask, -torch.inf).softmax(-1).nan_to_num(0.0)
    return prob.gather(-1, moving.clamp(min=0)[:, None])[:, 0] * (moving >= 0)


def decoded_queries(out: FrameOutput, batch_index: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """The query indices item `batch_index` decodes boxes from (its valid queries given
    trajectories, in `traj_index` order), and which of `traj_index` they are."""
    idx = out.traj_index[batch_index]
    keep_valid = out.query_valid[batch_index, idx]
    return idx[keep_valid], keep_valid


def ranked_queries(out: FrameOutput, batch_index: int = 0, score_threshold: float = 0.0
                   ) -> torch.Tensor:
    """The query index of each box `decode_boxes` returns, in its order (best first)."""
    idx, _ = decoded_queries(out, batch_index)
    score = out.logits[-1, batch_index, idx].float().sigmoid().amax(-1)
    order = torch.argsort(score, descending=True)
    return idx[order[score[order] >= score_threshold]]


def decode_boxes(
    out: FrameOutput,
    traj_times: tuple[float, ...],
    batch_index: int = 0,
    score_threshold: float = 0.0,
    max_boxes: int | None = None,
    ego_to_global: np.ndarray | None = None,
    motion_gate: bool = False,
) -> Boxes:
    """One item's boxes in the global frame, best first, one per query with trajectories.

    The ego pose defaults to the frame's own (`out.ego_to_global`); attributes are
    chosen among those the predicted class may carry (-1 for cones and barriers).
    `motion_gate`: a box its attribute head calls not moving (parked, stopped,
    standing, no rider; cones and barriers always) gets zero velocity and a trajectory
    that stays where it is. Per-frame jitter of a standing box's velocity is otherwise
    extrapolated by every compensator over the whole detection age (~0.3 s).
    """
    b = batch_index
    idx, keep_valid = decoded_queries(out, b)
    logits = out.logits[-1, b, idx].float()
    prob = logits.sigmoid()
    score, label = prob.max(-1)
    boxes = decode_code(out.code[-1, b, idx].float())
    attr_logits = out.attr[-1, b, idx].float()
    mask = attribute_mask(logits.shape[-1], attr_logits.shape[-1]).to(attr_logits.device)[label]
    attr = attr_logits.masked_fill(~mask, -torch.inf).argmax(-1)
    attr = torch.where(mask.any(-1), attr, torch.full_like(attr, -1))
    traj = out.traj[-1, b][keep_valid]  # (n, K, S, 2) ego
    velocity = boxes.velocity
    if motion_gate:
        still = moving_probability(label, attr_logits, mask) < 0.5
        velocity = velocity.masked_fill(still[:, None], 0.0)
        traj = torch.where(still[:, None, None, None],
                           boxes.center[:, None, None, :2].to(traj.dtype), traj)
    traj_prob = out.traj_logits[-1, b][keep_valid].float().softmax(-1)

    order = torch.argsort(score, descending=True)
    order = order[score[order] >= score_threshold]
    if max_boxes is not None:
        order = order[:max_boxes]

    def np64(x: torch.Tensor) -> np.ndarray:
        return x[order].detach().cpu().double().numpy()

    pose = (out.ego_to_global[b].detach().cpu().double().numpy()
            if ego_to_global is None else np.asarray(ego_to_global, np.float64))
    rot, trans = pose[:3, :3], pose[:3, 3]
    heading = np.arctan2(rot[1, 0], rot[0, 0])
    centre = np64(boxes.center)
    n = len(centre)
    vel = np.concatenate([np64(velocity), np.zeros((n, 1))], 1) @ rot.T
    tr = np64(traj.float())  # (n, K, S, 2)
    tz = np.broadcast_to(centre[:, None, None, 2:3], (*tr.shape[:-1], 1))
    tr_g = np.concatenate([tr, tz], -1) @ rot.T + trans
    yaw = np64(boxes.yaw) + heading
    return Boxes(
        center=centre @ rot.T + trans, size=np64(boxes.size),
        yaw=np.arctan2(np.sin(yaw), np.cos(yaw)), velocity=vel[:, :2],
        label=np64(label).astype(np.int64), score=np64(score),
        attribute=np64(attr).astype(np.int64), traj=np.ascontiguousarray(tr_g[..., :2]),
        traj_prob=np64(traj_prob), traj_times=np.asarray(traj_times, np.float64),
    )
