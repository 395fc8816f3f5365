"""The training objective: set-prediction losses per decoder layer, denoising, trajectories,
auxiliary dense supervision.

- classification: sigmoid focal loss over every valid query (matched -> its class),
- boxes: weighted L1 on the box code of matched queries (velocity where known),
- attributes: cross-entropy where the class has attributes,
- denoising queries: the same class and box losses against their known GT,
- trajectories: winner-take-all L1 on the mode whose intention anchor is nearest
  the GT future, plus mode classification towards it, at every trajectory layer,
- dense: CenterNet Gaussian focal loss on projected centres + L1 on log depth
  (+ L1 on the sub-cell offset when the model has the offset head).
All normalised by the number of GT boxes in the batch (DETR convention); under data
parallelism every count that normalises a loss (boxes, denoising queries, trajectories,
heatmap peaks, depth cells) is that of the whole batch over every process
(`LASPCriterion.counts`), so a split batch gives the gradient of the whole one, and a
term with nothing to supervise on one process is an empty sum (a zero gradient, every
parameter still in the graph) rather than a skipped term. The weights,
focal parameters and matching costs are the training recipe's (RecipeConfig); the
network's config (ModelConfig) gives the classes, attributes and feature stride.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F

from ..model.config import ModelConfig
from ..model.heads import attribute_mask
from ..model.inputs import FrameTargets
from ..model.outputs import FrameOutput
from .matching import hungarian_match
from .recipe import RecipeConfig


def sigmoid_focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 0.25,
                       gamma: float = 2.0, class_weight: torch.Tensor | None = None
                       ) -> torch.Tensor:
    """Summed focal loss; target is one-hot (…, C). alpha < 0 disables the positive/negative
    balance; `class_weight` (C,) scales each class's column (rare classes count more)."""
    p = logits.sigmoid()
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p_t = p * target + (1 - p) * (1 - target)
    loss = ce * (1 - p_t).pow(gamma)
    if alpha >= 0:
        loss = loss * (alpha * target + (1 - alpha) * (1 - target))
    if class_weight is not None:
        loss = loss * class_weight
    return loss.sum()


def local_count(count: torch.Tensor) -> torch.Tensor:
    """A loss normaliser from this process's count alone (one process: the batch's)."""
    return count.clamp(min=1)


def gaussian_focal_loss(logits: torch.Tensor, heat: torch.Tensor, alpha: float = 2.0,
                        gamma: float = 4.0,
                        counts: Callable[[torch.Tensor], torch.Tensor] = local_count
                        ) -> torch.Tensor:
    """CenterNet's focal loss on a Gaussian target heatmap, per peak (cells equal to 1)."""
    p = logits.sigmoid().clamp(1e-4, 1 - 1e-4)
    pos = heat.eq(1).float()
    pos_loss = -(1 - p).pow(alpha) * p.log() * pos
    neg_loss = -(1 - heat).pow(gamma) * p.pow(alpha) * (1 - p).log() * (1 - pos)
    return (pos_loss.sum() + neg_loss.sum()) / counts(pos.sum())


def dense_targets(
    targets: Sequence[FrameTargets], intrinsics: torch.Tensor, sensor_to_ego: torch.Tensor,
    feat_hw: tuple[int, int], stride: int, num_classes: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """GT centres projected into every camera: heatmaps (B, N, C, h, w), depth (B, N, h, w)
    and sub-cell offsets (B, N, 2, h, w) (projected pixel / stride - cell, in [-0.5, 0.5]).

    Depth and offset are NaN where no centre falls (the nearest box wins a shared cell).
    """
    b, n = intrinsics.shape[:2]
    h, w = feat_hw
    dev = intrinsics.device
    heat = torch.zeros(b, n * num_classes, h * w, device=dev)
    depth = torch.full((b, n * h * w), float("inf"), device=dev)
    offset = torch.full((b, 2, n * h * w), float("nan"), device=dev)
    ii, jj = torch.meshgrid(torch.arange(h, device=dev), torch.arange(w, device=dev),
                            indexing="ij")
    for i, t in enumerate(targets):
        if len(t) == 0:
            continue
        rot, trans = sensor_to_ego[i, :, :3, :3], sensor_to_ego[i, :, :3, 3]  # (N, 3, 3)
        cam = torch.einsum("nji,nkj->nki", rot, t.center[None] - trans[:, None])  # (N, G, 3)
        z = cam[..., 2]
        uvw = torch.einsum("nij,nkj->nki", intrinsics[i], cam)
        uv = uvw[..., :2] / z.clamp(min=1e-3)[..., None]
        cell = torch.round(uv / stride).long()  # cell j is centred on pixel stride * j
        ok = (z > 0.5) & (cell[..., 0] >= 0) & (cell[..., 0] < w) & (cell[..., 1] >= 0) \
            & (cell[..., 1] < h)
        cam_i, box_i = ok.nonzero(as_tuple=True)
        if len(cam_i) == 0:
            continue
        cu, cv = cell[cam_i, box_i, 0], cell[cam_i, box_i, 1]
        zz = z[cam_i, box_i]
        focal = intrinsics[i, cam_i, 0, 0]
        radius = focal * t.size[box_i].amax(-1) / (2 * zz * stride)
        sigma = (radius / 3).clamp(min=0.4)
        g = torch.exp(-((jj[None] - cu[:, None, None]) ** 2 + (ii[None] - cv[:, None, None]) ** 2)
                      / (2 * sigma[:, None, None] ** 2))
        slot = cam_i * num_classes + t.labels[box_i]
        g = g.flatten(1)
        heat[i].scatter_reduce_(0, slot[:, None].expand_as(g), g, "amax")
        flat = cam_i * h * w + cv * w + cu
        depth[i].scatter_reduce_(0, flat, zz, "amin")
        nearest = depth[i, flat] == zz  # the box that won its cell
        sub = uv[cam_i, box_i] / stride - cell[cam_i, box_i]
        offset[i][:, flat[nearest]] = sub[nearest].T
    depth = torch.where(torch.isinf(depth), torch.nan, depth)
    offset = offset.view(b, 2, n, h, w).transpose(1, 2)
    return heat.view(b, n, num_classes, h, w), depth.view(b, n, h, w), offset


MOVING_SPEED_CAP_MPS = 5.0  # speeds above this get the full moving-object weight


def nearest_mode(pred: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor,
                 steps: int = 0) -> torch.Tensor:
    """(Lt, n) index of the mode whose waypoints are nearest the GT (mean L2 over the valid
    ones among the first `steps`, 0: all): the mode a compensator should have followed.

    pred (Lt, n, K, S, 2), gt (n, S, 2), valid (n, S)."""
    v = valid.clone()
    if steps > 0:
        v[:, steps:] = False
    v = torch.where(v.any(-1, keepdim=True), v, valid)  # no valid step early: use them all
    dist = (pred - gt[None, :, None]).norm(dim=-1)  # (Lt, n, K, S)
    w = v[None, :, None].float()
    ade = (dist * w).sum(-1) / w.sum(-1).clamp(min=1)
    return ade.argmin(-1)


class LASPCriterion:
    """The loss of one frame (`__call__`) or a clip (`clip`); training builds and holds it.

    It has no parameters or buffers, so checkpoints (the model's state dict) never held it.
    `cfg` is the network's config, `recipe` the loss weights, focal and matching costs.
    `counts` turns a count of this process (a 0-d float tensor) into the normaliser of a
    loss: `local_count` alone, or (distributed.DistContext.normalizer) the count of the
    whole batch over the processes divided by their number, which DDP's gradient mean
    undoes.
    """

    def __init__(self, cfg: ModelConfig, recipe: RecipeConfig,
                 counts: Callable[[torch.Tensor], torch.Tensor] = local_count) -> None:
        recipe.check(cfg)
        self.cfg = cfg
        self.recipe = recipe
        self.counts = counts
        self.code_weights = torch.tensor(recipe.code_weights)
        self.class_weights = torch.tensor(recipe.class_weights) if recipe.class_weights else None
        self.attr_mask = attribute_mask(cfg.num_classes, cfg.num_attributes)

    def clip(self, outputs: Sequence[FrameOutput], targets: Sequence[Sequence[FrameTargets]]
             ) -> dict[str, torch.Tensor]:
        """Loss parts and their weighted sum `loss`, averaged over the clip's frames."""
        parts = [self(o, t) for o, t in zip(outputs, targets, strict=True)]
        return {k: torch.stack([p[k] for p in parts]).mean() for k in parts[0]}

    def _box_l1(self, pred: torch.Tensor, gt_code: torch.Tensor, gt_vel: torch.Tensor,
                gt_label: torch.Tensor) -> torch.Tensor:
        w = self.code_weights.to(pred.device)
        diff = (pred - gt_code).abs() * w
        known = torch.isfinite(gt_vel).all(-1)
        weight = known.to(diff.dtype)
        if self.recipe.loss_vel_moving > 0:
            speed = torch.nan_to_num(gt_vel).norm(dim=-1).clamp(max=MOVING_SPEED_CAP_MPS)
            weight = weight * (1 + self.recipe.loss_vel_moving * speed / MOVING_SPEED_CAP_MPS)
        diff[..., 8:] = diff[..., 8:] * weight[..., None]
        if self.class_weights is not None:
            diff = diff * self.class_weights.to(pred.device)[gt_label][:, None]
        return diff.sum()

    def _set_losses(self, logits: torch.Tensor, code: torch.Tensor, attr: torch.Tensor | None,
                    pred_idx: list[torch.Tensor], gt_idx: list[torch.Tensor],
                    targets: Sequence[FrameTargets], valid: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Focal, L1 and attribute sums for one layer given an assignment per item."""
        rc = self.recipe
        onehot = torch.zeros_like(logits)
        box = logits.new_zeros(())
        attr_logits, attr_gt = [], []
        for b, t in enumerate(targets):
            q, g = pred_idx[b], gt_idx[b]
            onehot[b, q, t.labels[g]] = 1.0
            box = box + self._box_l1(code[b, q], t.code()[g], t.velocity[g], t.labels[g])
            if attr is not None:  # rows of boxes with an attribute (none: an empty sum)
                has = t.attribute[g] >= 0
                attr_logits.append(attr[b, q[has]].masked_fill(
                    ~self.attr_mask.to(attr.device)[t.labels[g[has]]], -1e4))
                attr_gt.append(t.attribute[g[has]])
        class_weight = None if self.class_weights is None else self.class_weights.to(logits)
        cls = sigmoid_focal_loss(logits[valid], onehot[valid], rc.focal_alpha, rc.focal_gamma,
                                 class_weight)
        attr_sum = (F.cross_entropy(torch.cat(attr_logits), torch.cat(attr_gt), reduction="sum")
                    if attr_logits else logits.new_zeros(()))
        return cls, box, attr_sum

    def __call__(self, out: FrameOutput, targets: Sequence[FrameTargets]
                 ) -> dict[str, torch.Tensor]:
        rc = self.recipe
        dev = out.logits.device
        targets = [t.to(dev) for t in targets]
        num_gt = self.counts(out.logits.new_tensor(float(sum(len(t) for t in targets))))
        # counted on every frame, with or without denoising queries: under DDP each count is
        # a collective that every process must call alike
        num_dn = self.counts(out.logits.new_tensor(0.0) if out.dn is None
                             else out.dn.valid.sum().to(out.logits.dtype))
        w = self.code_weights.to(dev)
        zero = out.logits.new_zeros(())
        parts = {"cls": zero, "box": zero, "attr": zero, "dn_cls": zero, "dn_box": zero}
        layers = out.logits.shape[0]
        final_match: list[tuple[torch.Tensor, torch.Tensor]] = []
        for layer in range(layers):
            matches = [
                hungarian_match(out.logits[layer, b], out.code[layer, b], t.labels, t.code(), w,
                                rc.match_cls, rc.match_box, rc.focal_alpha, rc.focal_gamma,
                                out.query_valid[b])
                for b, t in enumerate(targets)
            ]
            cls, box, attr = self._set_losses(
                out.logits[layer], out.code[layer], out.attr[layer],
                [m[0] for m in matches], [m[1] for m in matches], targets, out.query_valid,
            )
            parts["cls"] = parts["cls"] + cls / num_gt
            parts["box"] = parts["box"] + box / num_gt
            parts["attr"] = parts["attr"] + attr / num_gt
            if out.dn is not None and out.dn_logits is not None and out.dn_code is not None:
                dn = out.dn
                ar = torch.arange(dn.size, device=dev)
                q_idx = [ar[dn.valid[b]] for b in range(len(targets))]
                g_idx = [dn.gt_index[b, dn.valid[b]] for b in range(len(targets))]
                dcls, dbox, _ = self._set_losses(out.dn_logits[layer], out.dn_code[layer], None,
                                                 q_idx, g_idx, targets, dn.valid)
                parts["dn_cls"] = parts["dn_cls"] + dcls / num_dn
                parts["dn_box"] = parts["dn_box"] + dbox / num_dn
            final_match = matches
        for k in parts:
            parts[k] = parts[k] / layers
        parts["traj"], parts["mode"] = self._trajectory(out, targets, final_match)
        parts["dense"] = self._dense(out, targets) if out.dense is not None else zero
        parts["loss"] = (
            rc.loss_cls * (parts["cls"] + parts["dn_cls"])
            + rc.loss_box * (parts["box"] + parts["dn_box"])
            + rc.loss_attr * parts["attr"] + rc.loss_traj * parts["traj"]
            + rc.loss_mode * parts["mode"] + rc.loss_dense * parts["dense"]
        )
        return parts

    def _trajectory(self, out: FrameOutput, targets: Sequence[FrameTargets],
                    matches: list[tuple[torch.Tensor, torch.Tensor]]
                    ) -> tuple[torch.Tensor, torch.Tensor]:
        """WTA L1 + mode CE over matched queries that have trajectories and a GT future."""
        m = out.query_valid.shape[1]
        dev = out.traj.device
        preds, logits, anchors, gts, valids = [], [], [], [], []
        for b, t in enumerate(targets):
            q, g = matches[b]
            slot = torch.full((m,), -1, dtype=torch.long, device=dev)
            slot[out.traj_index[b]] = torch.arange(out.traj_index.shape[1], device=dev)
            pos = slot[q]
            keep = (pos >= 0) & t.traj_valid[g].any(-1)
            pos, g = pos[keep], g[keep]
            preds.append(out.traj[:, b, pos])  # (Lt, n, K, S, 2)
            logits.append(out.traj_logits[:, b, pos])
            anchors.append(out.traj_anchor[b, pos])
            gts.append(t.traj[g])
            valids.append(t.traj_valid[g])
        pred, logit = torch.cat(preds, 1), torch.cat(logits, 1)
        anchor, gt, valid = torch.cat(anchors), torch.cat(gts), torch.cat(valids)
        n = gt.shape[0]
        # (Lt x) the trajectories supervised over every process; none here: empty sums below
        norm = self.counts(pred.new_tensor(float(n))) * pred.shape[0]
        # winner: the anchor nearest the GT at its last valid step
        steps = torch.arange(valid.shape[1], device=dev)
        last = torch.where(valid, steps, -1).amax(-1)  # (n,)
        gt_last = gt[torch.arange(n, device=dev), last]  # (n, 2)
        anchor_last = anchor[torch.arange(n, device=dev), :, last]  # (n, K, 2)
        winner = (anchor_last - gt_last[:, None]).norm(dim=-1).argmin(-1)  # (n,)
        best = pred[:, torch.arange(n, device=dev), winner]  # (Lt, n, S, 2)
        err = (best - gt[None]).abs().sum(-1) * valid[None]  # (Lt, n, S)
        reg = (err.sum(-1) / valid.sum(-1).clamp(min=1)).sum() / norm
        target = winner.repeat(logit.shape[0])
        if self.recipe.mode_target == "nearest":
            target = nearest_mode(pred.detach(), gt, valid, self.recipe.mode_target_steps).flatten()
        mode = F.cross_entropy(logit.flatten(0, 1), target, reduction="sum") / norm
        return reg, mode

    def _dense(self, out: FrameOutput, targets: Sequence[FrameTargets]) -> torch.Tensor:
        dense = out.dense
        assert dense is not None
        h, w = dense.heat.shape[-2:]
        heat_t, depth_t, offset_t = dense_targets(
            targets, out.intrinsics.float(), out.sensor_to_ego.float(), (h, w), self.cfg.stride,
            self.cfg.num_classes,
        )
        loss = gaussian_focal_loss(dense.heat, heat_t, counts=self.counts)
        # means over the cells a centre falls in (none on this process: an empty sum)
        known = torch.isfinite(depth_t)
        loss = loss + ((dense.depth[known] - depth_t[known].log()).abs().sum()
                       / self.counts(known.sum().to(loss.dtype)))
        if dense.offset is not None:
            has = known[:, :, None].expand_as(offset_t)
            loss = loss + ((dense.offset[has] - offset_t[has]).abs().sum()
                           / self.counts(has.sum().to(loss.dtype)))
        return loss
