"""Backbone, 3D position embedding, decoder masking, heads; the training side's matching,
losses, denoising and recipe."""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from lasp.shared.model.backbone import Backbone
from lasp.shared.model.config import ModelConfig, tiny_config
from lasp.shared.model.decoder import Decoder, attention_allowed
from lasp.shared.model.heads import DetectionHead, decode_code, encode_boxes
from lasp.shared.model.inputs import FrameTargets, scale_intrinsics
from lasp.shared.model.outputs import DenseOutput
from lasp.shared.model.position import (
    PositionEmbedding3D,
    frustum_points,
    inverse_sigmoid,
    lid_depths,
    normalize_points,
)
from lasp.shared.model.proposals import lift_cells, select_peaks
from lasp.shared.training.denoising import make_denoising
from lasp.shared.training.losses import (
    LASPCriterion,
    dense_targets,
    gaussian_focal_loss,
    nearest_mode,
    sigmoid_focal_loss,
)
from lasp.shared.training.matching import hungarian_match
from lasp.shared.training.recipe import RECIPE_FIELDS, RecipeConfig, split_config, tiny_recipe

K = torch.tensor([[100.0, 0.0, 80.0], [0.0, 100.0, 45.0], [0.0, 0.0, 1.0]])
# camera z forward = ego x, camera x right = ego -y, camera y down = ego -z, 1.5 m up, 1 m ahead
FRONT = torch.tensor([[0.0, 0.0, 1.0, 1.0], [-1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 1.5],
                      [0.0, 0.0, 0.0, 1.0]])


def yawed(cam: torch.Tensor, yaw: float) -> torch.Tensor:
    r = torch.eye(4)
    r[:2, :2] = torch.tensor([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    return r @ cam


def targets(center: list[list[float]], labels: list[int], size: list[float] | None = None,
            ) -> FrameTargets:
    n = len(labels)
    c = torch.tensor(center, dtype=torch.float32).view(n, 3)
    return FrameTargets(
        labels=torch.tensor(labels, dtype=torch.long), center=c,
        size=torch.tensor(size or [2.0, 4.0, 1.6]).expand(n, 3).clone(),
        yaw=torch.zeros(n), velocity=torch.zeros(n, 2),
        attribute=torch.full((n,), -1, dtype=torch.long), traj=torch.zeros(n, 4, 2),
        traj_valid=torch.zeros(n, 4, dtype=torch.bool),
    )


def test_config_json_round_trip_and_validation(tmp_path) -> None:
    cfg = ModelConfig(temporal="mln", stage_channels=(8, 8, 16, 16), extra={"seed": 3})
    assert ModelConfig.from_json(cfg.to_json()) == cfg
    cfg.save(tmp_path / "c.json")
    assert ModelConfig.load(tmp_path / "c.json") == cfg
    assert cfg.stride == 16 and cfg.traj_times == (0.5, 1.0, 1.5, 2.0)
    with pytest.raises(ValueError, match="temporal"):
        ModelConfig(temporal="lstm")
    with pytest.raises(ValueError, match="unknown"):
        ModelConfig.from_dict({"no_such_field": 1})
    recipe = RecipeConfig(loss_traj=0.5, code_weights=(1.0,) * 10, class_weights=(2.0,) * 10)
    assert RecipeConfig.from_json(recipe.to_json()) == recipe
    assert isinstance(RecipeConfig.from_json(recipe.to_json()).code_weights, tuple)
    with pytest.raises(ValueError, match="unknown RecipeConfig"):
        RecipeConfig.from_dict({"embed_dims": 8})
    with pytest.raises(ValueError, match="code_weights"):
        RecipeConfig(code_weights=(1.0,) * 9)


def test_a_flat_config_splits_into_the_same_model_config_and_recipe_as_the_new_form() -> None:
    """Configs and checkpoints of before the split hold the recipe's fields among the
    model's (61 fields in one mapping): they give what the split form gives."""
    cfg = tiny_config(temporal="mln", num_proposals=4, velocity_cue=True, extra={"seed": 3})
    recipe = tiny_recipe(loss_vel_moving=1.5, traj_train_topk=100, forecast=True,
                         forecast_tau_s=0.556, class_weights=(0.5,) * 10, detach_memory=False)
    flat = json.loads(json.dumps(cfg.to_dict() | recipe.to_dict()))  # as a JSON file has it
    assert len(flat) == len(cfg.to_dict()) + len(recipe.to_dict())
    assert set(recipe.to_dict()) == RECIPE_FIELDS
    assert split_config(flat) == (cfg, recipe)
    assert split_config(cfg.to_dict(), recipe.to_dict()) == (cfg, recipe)
    # the network knows none of the recipe's keys: it hands them back untouched ...
    assert ModelConfig.split(flat) == (cfg, json.loads(json.dumps(recipe.to_dict())))
    with pytest.raises(ValueError, match="unknown ModelConfig fields"):
        ModelConfig.from_dict(flat)
    assert RecipeConfig.from_flat(flat) == recipe  # ... and the recipe picks them out
    some = {k: v for k, v in flat.items() if k not in ("loss_cls", "dn_groups")}
    assert split_config(some, {"loss_cls": 3.0}) == (cfg, replace(recipe, loss_cls=3.0,
                                                                   dn_groups=3))
    with pytest.raises(ValueError, match="both"):
        split_config(flat, {"loss_traj": 0.2})
    with pytest.raises(ValueError, match="embed_dimz"):
        split_config(flat | {"embed_dimz": 3})


@pytest.mark.parametrize("hw", [(90, 160), (96, 176), (180, 320)])
def test_backbone_batches_cameras_at_stride_16(hw: tuple[int, int]) -> None:
    cfg = tiny_config()
    net = Backbone(cfg).eval()
    imgs = torch.randint(0, 255, (2, 3, 3, *hw), dtype=torch.uint8)
    out = net(imgs)
    assert out.shape == (2, 3, cfg.embed_dims, math.ceil(hw[0] / 16), math.ceil(hw[1] / 16))
    # cameras are independent: each image's features are its own
    single = net(imgs[1:2, 2:3])
    assert torch.allclose(out[1:2, 2:3], single, atol=1e-4)


def test_frustum_points_lie_on_each_pixel_ray_in_the_ego_frame() -> None:
    depths = lid_depths(5, 1.0, 50.0)
    assert depths[0] == 1.0 and (depths.diff() > 0).all() and (depths.diff().diff() > 0).all()
    ext = torch.stack([FRONT, yawed(FRONT, 2.0)])[None]  # (1, 2, 4, 4)
    pts = frustum_points(K.expand(1, 2, 3, 3), ext, (6, 10), 16, depths)
    assert pts.shape == (1, 2, 6, 10, 5, 3)
    # back into each camera and through K: pixel (16 j, 16 i) at the bin's depth
    for cam in range(2):
        r, t = ext[0, cam, :3, :3], ext[0, cam, :3, 3]
        local = (pts[0, cam] - t) @ r  # R^T (p - t)
        uvw = local @ K.T
        uv = uvw[..., :2] / uvw[..., 2:]
        jj, ii = torch.meshgrid(torch.arange(10.0), torch.arange(6.0), indexing="xy")
        assert torch.allclose(uv[..., 0], (jj * 16)[..., None].expand_as(uv[..., 0]), atol=1e-3)
        assert torch.allclose(uv[..., 1], (ii * 16)[..., None].expand_as(uv[..., 1]), atol=1e-3)
        assert torch.allclose(local[..., 2], depths.expand_as(local[..., 2]), atol=1e-4)
    # the principal ray of the front camera points along ego +x, of the turned one 2 rad left
    k2 = K.clone()
    k2[0, 2], k2[1, 2] = 0.0, 0.0
    centre = frustum_points(k2.expand(1, 2, 3, 3), ext, (1, 1), 16, torch.tensor([10.0]))
    assert torch.allclose(centre[0, 0, 0, 0, 0], torch.tensor([11.0, 0.0, 1.5]), atol=1e-4)
    c2 = centre[0, 1, 0, 0, 0]
    assert math.isclose(math.atan2(c2[1], c2[0]), 2.0, abs_tol=1e-4)


def test_pooled_cells_average_the_features_and_sit_on_the_mean_ray_of_their_cells() -> None:
    from lasp.shared.model.backbone import pooled_tokens

    feats = torch.randn(1, 2, 4, 6, 10)
    pooled = pooled_tokens(feats, 2)
    assert pooled.shape == (1, 2, 4, 3, 5)
    assert torch.allclose(pooled[..., 1, 2], feats[..., 2:4, 4:6].mean((-2, -1)))
    assert pooled_tokens(feats, 1) is feats
    odd = pooled_tokens(torch.ones(1, 1, 1, 5, 5), 2)  # partial edge windows: their own mean
    assert odd.shape[-2:] == (3, 3) and torch.allclose(odd, torch.ones_like(odd))
    ext = FRONT[None, None]
    depth = torch.tensor([10.0])
    fine = frustum_points(K[None, None], ext, (6, 10), 16, depth)[0, 0, ..., 0, :]
    coarse = frustum_points(K[None, None], ext, (3, 5), 32, depth, offset=8.0)[0, 0, ..., 0, :]
    # a pooled cell's ray passes through the mean pixel of its 2 x 2 cells (same depth)
    block_mean = fine.view(3, 2, 5, 2, 3).mean((1, 3))
    assert torch.allclose(coarse, block_mean, atol=1e-4)
    cfg = tiny_config()
    pe = PositionEmbedding3D(cfg)
    expect = pe.mlp(inverse_sigmoid(normalize_points(frustum_points(
        K[None, None], ext, (3, 5), 2 * cfg.stride, pe.depths, cfg.stride / 2), cfg.pc_range))
        .flatten(-2))
    assert torch.allclose(pe(K[None, None], ext, (3, 5), pool=2), expect)


def test_position_embedding_shape_and_dependence_on_extrinsics() -> None:
    cfg = tiny_config()
    pe = PositionEmbedding3D(cfg)
    ext = torch.stack([FRONT, yawed(FRONT, 1.0)])[None]
    out = pe(K.expand(1, 2, 3, 3), ext, (6, 10))
    assert out.shape == (1, 2, 6, 10, cfg.embed_dims)
    assert (out[0, 0] - out[0, 1]).abs().max() > 1e-3  # same pixels, different rays


def test_intrinsics_scale_with_resizing() -> None:
    # a point seen at pixel centre u in the full image is seen at s (u + 0.5) - 0.5 at scale s
    k = np.array([[120.0, 0, 81.5], [0, 120.0, 44.5], [0, 0, 1]])
    p = np.array([1.2, -0.7, 9.0])
    u = k @ p / p[2]
    ks = scale_intrinsics(k, 0.5, 0.25)
    us = ks @ p / p[2]
    assert np.allclose(us[0], 0.5 * (u[0] + 0.5) - 0.5)
    assert np.allclose(us[1], 0.25 * (u[1] + 0.5) - 0.5)


def test_decoder_masked_keys_cannot_influence_queries() -> None:
    torch.manual_seed(0)
    dec = Decoder(16, 2, 32, 2, 0.0).eval()
    q, pos = torch.randn(1, 4, 16), torch.randn(1, 4, 16)
    feat, fpos = torch.randn(1, 30, 16), torch.randn(1, 30, 16)
    mem, mpos = torch.randn(1, 3, 16), torch.randn(1, 3, 16)
    allowed = torch.ones(1, 4, 7, dtype=torch.bool)
    allowed[:, :2, 2:4] = False  # queries 0, 1 never see queries 2, 3
    allowed[:, :, 6] = False  # nobody sees memory slot 2
    out = dec(q, pos, feat, fpos, mem, mpos, allowed)
    assert out.shape == (2, 1, 4, 16)
    q2, mem2 = q.clone(), mem.clone()
    q2[:, 2:] += 5.0
    mem2[:, 2] += 5.0
    out2 = dec(q2, pos, feat, fpos, mem2, mpos, allowed)
    assert torch.allclose(out[:, :, :2], out2[:, :, :2], atol=1e-5)
    assert (out[:, :, 2:] - out2[:, :, 2:]).abs().max() > 1e-3


def test_box_code_round_trip_and_heads_anchor_on_reference_points() -> None:
    centre = torch.tensor([[3.0, -4.0, 0.5]])
    size = torch.tensor([[1.9, 4.5, 1.6]])
    yaw = torch.tensor([2.9])
    vel = torch.tensor([[1.0, -2.0]])
    dec = decode_code(encode_boxes(centre, size, yaw, vel))
    assert torch.allclose(dec.center, centre) and torch.allclose(dec.size, size, atol=1e-5)
    assert torch.allclose(dec.yaw, yaw, atol=1e-5) and torch.allclose(dec.velocity, vel)
    cfg = tiny_config()
    head = DetectionHead(cfg)
    torch.nn.init.zeros_(head.reg[-1].weight)
    torch.nn.init.zeros_(head.reg[-1].bias)
    ref = torch.tensor([[[0.25, 0.5, 0.75]]])
    logits, code, attr = head(torch.randn(1, 1, cfg.embed_dims), ref)
    assert logits.shape == (1, 1, 10) and code.shape == (1, 1, 10) and attr.shape == (1, 1, 8)
    assert torch.allclose(code[0, 0, :3], torch.tensor([-25.6, 0.0, 1.0]), atol=1e-4)
    assert math.isclose(float(logits.detach().sigmoid().mean()), 0.01, rel_tol=0.5)  # prior
    assert torch.allclose(inverse_sigmoid(torch.tensor([0.5])), torch.zeros(1))


def test_hungarian_matching_is_optimal_and_recovers_a_permutation() -> None:
    gen = torch.Generator().manual_seed(0)
    weights = torch.ones(10)
    for _ in range(5):
        logits = torch.randn(5, 10, generator=gen)
        code = torch.randn(5, 10, generator=gen)
        labels = torch.randint(0, 10, (3,), generator=gen)
        gt = torch.randn(3, 10, generator=gen)
        rows, cols = hungarian_match(logits, code, labels, gt, weights, 2.0, 0.25)
        p = logits.sigmoid()
        neg = 0.75 * p**2 * -torch.log(1 - p + 1e-8)
        pos = 0.25 * (1 - p) ** 2 * -torch.log(p + 1e-8)
        cost = 2.0 * (pos - neg)[:, labels] + 0.25 * torch.cdist(code[:, :8], gt[:, :8], p=1)
        best = min(sum(float(cost[q, g]) for g, q in enumerate(perm))
                   for perm in itertools.permutations(range(5), 3))
        assert math.isclose(float(cost[rows, cols].sum()), best, rel_tol=1e-5)
    # predictions that are a permutation of the GT are matched back exactly
    gt = torch.randn(4, 10, generator=gen) * 5
    labels = torch.tensor([0, 3, 5, 9])
    perm = torch.tensor([2, 0, 3, 1])
    logits = torch.full((4, 10), -6.0)
    logits[torch.arange(4), labels[perm]] = 6.0
    rows, cols = hungarian_match(logits, gt[perm], labels, gt, weights, 2.0, 0.25)
    assert torch.equal(cols[torch.argsort(rows)], perm)
    # invalid queries are never matched
    valid = torch.tensor([True, False, True, True])
    rows, cols = hungarian_match(logits, gt[perm], labels, gt, weights, 2.0, 0.25, valid=valid)
    assert 1 not in rows.tolist() and len(rows) == 3


def test_focal_loss_is_bce_without_focusing_and_down_weights_easy_examples() -> None:
    gen = torch.Generator().manual_seed(1)
    logits = torch.randn(20, 10, generator=gen) * 3
    target = (torch.rand(20, 10, generator=gen) > 0.8).float()
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="sum")
    assert torch.allclose(sigmoid_focal_loss(logits, target, alpha=-1, gamma=0.0), bce)
    easy = torch.tensor([[4.0]])
    hard = torch.tensor([[-1.0]])
    one = torch.ones(1, 1)
    ratio_easy = sigmoid_focal_loss(easy, one, -1, 2.0) / F.binary_cross_entropy_with_logits(
        easy, one, reduction="sum")
    ratio_hard = sigmoid_focal_loss(hard, one, -1, 2.0) / F.binary_cross_entropy_with_logits(
        hard, one, reduction="sum")
    assert ratio_easy < 0.01 < 0.3 < ratio_hard


def test_class_weights_scale_the_class_column_and_the_box_loss_of_that_class() -> None:
    """A weight w on class 1 multiplies class 1's focal column and its matched boxes' L1 by
    w and leaves class 0's terms as they were."""
    cfg = tiny_config()
    weights = tuple(3.0 if c == 1 else 1.0 for c in range(cfg.num_classes))
    gen = torch.Generator().manual_seed(3)
    logits = torch.randn(1, 5, cfg.num_classes, generator=gen)
    code = torch.randn(1, 5, 10, generator=gen)
    t = targets([[5.0, 0.0, 0.0], [9.0, 2.0, 0.0]], [0, 1])
    idx = ([torch.tensor([0, 1])], [torch.tensor([0, 1])])
    valid = torch.ones(1, 5, dtype=torch.bool)

    def parts(w: tuple[float, ...], only: int) -> tuple[torch.Tensor, torch.Tensor]:
        crit = LASPCriterion(cfg, tiny_recipe(class_weights=w))
        q = [idx[0][0][only:only + 1]]
        g = [idx[1][0][only:only + 1]]
        cls, box, _ = crit._set_losses(logits, code, None, q, g, [t], valid)
        return cls, box

    for gt, factor in ((0, 1.0), (1, 3.0)):
        _, box_plain = parts((), gt)
        _, box_weighted = parts(weights, gt)
        assert torch.allclose(box_weighted, factor * box_plain)
    onehot = torch.zeros(5, cfg.num_classes)
    onehot[1, 1] = 1.0
    col = sigmoid_focal_loss(logits[0, :, 1:2], onehot[:, 1:2])
    rest = sigmoid_focal_loss(logits[0], onehot) - col
    cls_weighted = sigmoid_focal_loss(logits[0], onehot, class_weight=torch.tensor(weights))
    assert torch.allclose(cls_weighted, rest + 3.0 * col)
    with pytest.raises(ValueError, match="class_weights"):
        LASPCriterion(cfg, tiny_recipe(class_weights=(1.0, 2.0)))  # one per class
    with pytest.raises(ValueError, match="class_weights"):
        tiny_recipe(class_weights=(0.0,) * 10)


def test_dense_targets_put_the_centre_peak_and_depth_where_the_box_projects() -> None:
    ext = torch.stack([FRONT, yawed(FRONT, math.pi)])[None]  # front and back camera
    t = targets([[21.0, -1.0, 1.0]], [4])
    heat, depth, offset = dense_targets([t], K.expand(1, 2, 3, 3), ext, (6, 10), 16, 10)
    assert heat.shape == (1, 2, 10, 6, 10) and depth.shape == (1, 2, 6, 10)
    assert offset.shape == (1, 2, 2, 6, 10)
    # in the camera: (1, 0.5, 20) -> pixel (85, 47.5) -> cell (5, 3)
    assert heat[0, 0, 4, 3, 5] == 1.0 and heat[0, 0, 4].sum() > 1.0  # a Gaussian around it
    assert heat[0, 0, :4].sum() == 0 and heat[0, 1].sum() == 0  # other classes, back camera
    assert math.isclose(float(depth[0, 0, 3, 5]), 20.0, rel_tol=1e-5)
    assert int(torch.isfinite(depth).sum()) == 1
    assert torch.allclose(offset[0, 0, :, 3, 5], torch.tensor([85 / 16 - 5, 47.5 / 16 - 3]))
    assert int(torch.isfinite(offset).sum()) == 2
    # the loss rewards the right heatmap
    good = torch.where(heat == 1, 8.0, -8.0)
    assert gaussian_focal_loss(good, heat) < 0.1 < gaussian_focal_loss(torch.zeros_like(heat), heat)


def test_denoising_noise_bounds_and_attention_rules() -> None:
    cfg = tiny_config()
    recipe = tiny_recipe(dn_groups=3, dn_box_noise=0.4, dn_label_noise=0.0)
    ts = [targets([[0.0, 0.0, 0.0], [10.0, 5.0, 0.0]], [1, 2]), targets([[20.0, 0.0, 0.0]], [3])]
    dn = make_denoising(ts, cfg, recipe, torch.Generator().manual_seed(0))
    assert dn is not None and dn.size == 6 and dn.per_group == 2
    assert dn.valid.tolist() == [[True] * 6, [True, False] * 3]
    assert dn.gt_index[0].tolist() == [0, 1, 0, 1, 0, 1]
    centres = torch.stack([t.center[0] for t in ts])
    moved = (normalize_points(centres, cfg.pc_range) - dn.ref_norm[:, 0]).abs()
    bound = normalize_points(torch.tensor([0.4, 0.8, 0.32]), cfg.pc_range) \
        - normalize_points(torch.zeros(3), cfg.pc_range)
    assert (moved <= bound + 1e-6).all()
    assert dn.labels[0].tolist() == [1, 2] * 3  # no label noise asked for
    allowed = attention_allowed(dn, torch.ones(2, 4, dtype=torch.bool),
                                torch.tensor([[True, False], [True, True]]))
    assert allowed.shape == (2, 10, 12)
    assert not allowed[:, 6:, :6].any()  # matching never sees denoising
    assert allowed[0, 0, :2].all() and not allowed[0, 0, 2:6].any()  # own group only
    assert not allowed[1, :, 1].any()  # padding is never seen
    assert not allowed[0, :, 11].any() and allowed[0, :, 10].all()  # invalid memory slot
    flipped = make_denoising(ts, cfg, tiny_recipe(dn_groups=50, dn_label_noise=0.5),
                             torch.Generator().manual_seed(0))
    rate = float((flipped.labels[0] != torch.tensor([1, 2]).repeat(50)).float().mean())
    assert 0.3 < rate < 0.6
    # no box: empty groups (no query), so the label embedding stays in every rank's graph
    empty = make_denoising([targets([], [])], cfg, recipe)
    assert empty is not None and empty.size == 0 and empty.labels.shape == (1, 0)
    assert make_denoising(ts, cfg, tiny_recipe(dn_groups=0)) is None


def test_dense_targets_lifted_back_by_the_proposals_give_the_box_centres() -> None:
    """Peaks + depth + offset of the targets, lifted to 3D, are the GT centres (round trip)."""
    ext = torch.stack([FRONT, yawed(FRONT, math.pi)])[None]
    centres = [[21.0, -1.0, 1.0], [-14.0, 3.0, 0.5], [30.0, 6.0, 0.0]]
    t = targets(centres, [4, 0, 2])
    heat, depth, offset = dense_targets([t], K.expand(1, 2, 3, 3), ext, (6, 10), 16, 10)
    dense = DenseOutput(heat=torch.where(heat == 1, 9.0, -9.0),
                        depth=torch.nan_to_num(depth, nan=1.0).log(),
                        offset=torch.nan_to_num(offset))
    cam, row, col, label, score = select_peaks(dense.heat, 3)
    assert (score > 0.99).all()
    lifted = lift_cells(cam, row, col, dense, K.expand(1, 2, 3, 3), ext, 16)[0]
    order = label[0].argsort()  # classes 0, 2, 4 -> centres 1, 2, 0
    assert torch.allclose(lifted[order], torch.tensor(centres)[[1, 2, 0]], atol=1e-4)
    # without the offset the cell centre is off by up to half a cell
    coarse = lift_cells(cam, row, col, replace(dense, offset=None), K.expand(1, 2, 3, 3), ext, 16)
    assert (coarse[0][order] - torch.tensor(centres)[[1, 2, 0]]).norm(dim=-1).max() > 0.1


def test_select_peaks_keeps_local_maxima_only() -> None:
    heat = torch.full((1, 2, 3, 6, 8), -9.0)
    heat[0, 0, 1, 2, 3] = 3.0
    heat[0, 0, 2, 2, 4] = 2.0  # a neighbour of the first: not a peak
    heat[0, 1, 0, 5, 7] = 1.0
    cam, row, col, label, score = select_peaks(heat, 2)
    assert score[0, 0] > score[0, 1] > 0.5
    assert cam.tolist() == [[0, 1]] and row.tolist() == [[2, 5]] and col.tolist() == [[3, 7]]
    assert label.tolist() == [[1, 0]]


def test_nearest_mode_target_is_the_mode_nearest_the_gt_over_the_answered_horizon() -> None:
    """mode_target "nearest": the classifier learns the mode a compensator should follow,
    the one nearest the GT over the first waypoints (the horizons it answers), even where
    another mode ends nearer the GT's last waypoint."""
    gt = torch.tensor([[[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 0.0]]])  # (n=1, S=4, 2)
    valid = torch.ones(1, 4, dtype=torch.bool)
    near_early = gt.clone()
    near_early[..., 2:, 1] = 3.0  # right for two steps, then off by 3 m
    near_late = gt.clone()
    near_late[..., :2, 1] = 1.0  # off by 1 m for two steps, then right
    far = gt + 5.0
    pred = torch.stack([far, near_late, near_early], dim=1)[None]  # (Lt=1, n, K=3, S, 2)
    assert nearest_mode(pred, gt, valid, steps=2).tolist() == [[2]]
    assert nearest_mode(pred, gt, valid, steps=0).tolist() == [[1]]
    # waypoints without a GT future do not count, and no valid early step falls back to all
    late_only = torch.tensor([[False, False, True, True]])
    assert nearest_mode(pred, gt, late_only, steps=2).tolist() == [[1]]
    with pytest.raises(ValueError, match="mode_target"):
        RecipeConfig(mode_target="best")
