"""The assembled LASP model on a generated world: training steps, streaming, decode, checkpoints,
intention points."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from lasp.shared.classes import CLASS_INDEX
from lasp.shared.data.reader import Dataset
from lasp.shared.model import (
    LASPDetector,
    ModelConfig,
    compute_intention_points,
    decode_boxes,
    frame_targets,
    load_checkpoint,
    make_batch,
    read_checkpoint,
    save_checkpoint,
    targets_from_boxes,
    tiny_config,
)
from lasp.shared.model.intention import IntentionHead, default_intention_points, kmeans, to_ego
from lasp.shared.training.denoising import forward_clip, make_denoising
from lasp.shared.training.losses import LASPCriterion
from lasp.shared.training.recipe import RecipeConfig, split_config, tiny_recipe

RECIPE = tiny_recipe()  # how the tests below train their tiny models


@pytest.fixture(scope="module")
def world(model_world: Dataset) -> Dataset:
    return model_world


def model_for(temporal: str = "ode", **cfg) -> LASPDetector:
    torch.manual_seed(0)
    return LASPDetector(tiny_config(temporal=temporal, **cfg))


@pytest.mark.parametrize("proposals", [0, 8])
def test_two_training_steps_on_a_clip_give_finite_losses_and_gradients(
    world: Dataset, proposals: int
) -> None:
    model = model_for(num_proposals=proposals).train()
    cfg = model.cfg
    frames = world.frames
    clip = [frames[0], frames[3]]  # 250 ms apart
    batches = [make_batch([f], cfg) for f in clip]
    tgts = [[frame_targets(world, f, cfg)] for f in clip]
    assert all(len(t[0]) > 0 for t in tgts)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    criterion = LASPCriterion(cfg, RECIPE)
    for _ in range(2):
        outputs, memory = forward_clip(model, batches, tgts, RECIPE)
        losses = criterion.clip(outputs, tgts)
        expected = {"cls", "box", "attr", "dn_cls", "dn_box", "traj", "mode", "dense", "loss"}
        assert set(losses) == expected
        for name, value in losses.items():
            assert torch.isfinite(value), name
        for name in ("cls", "box", "dn_cls", "dn_box", "traj", "mode", "dense"):
            assert losses[name] > 0, name
        opt.zero_grad()
        losses["loss"].backward()
        grads = {n: p.grad for n, p in model.named_parameters()}
        assert all(g is None or torch.isfinite(g).all() for g in grads.values())
        parts = ["backbone", "pe", "decoder", "heads", "temporal", "intention", "dense",
                 "dn_label", "reference_points"]
        parts += ["proposals", "dense.offset"] if proposals else []
        for part in parts:
            assert any(g is not None and g.abs().sum() > 0
                       for n, g in grads.items() if n.startswith(part)), part
        opt.step()
    # the second frame decoded propagated queries from the first
    assert outputs[1].query_valid[:, cfg.num_current:].any()
    assert memory.valid.sum() > 0


def test_matching_queries_never_see_the_denoising_queries(world: Dataset) -> None:
    model = model_for().train()
    cfg = model.cfg
    batch = make_batch([world.frames[0]], cfg)
    tgt = [frame_targets(world, world.frames[0], cfg)]
    with torch.no_grad():
        with_dn, _ = model.forward_frame(batch, None, make_denoising(tgt, cfg, RECIPE))
        without, _ = model.forward_frame(batch, None, None)
    assert with_dn.dn is not None and without.dn is None
    assert torch.allclose(with_dn.logits, without.logits, atol=1e-5)
    assert torch.allclose(with_dn.code, without.code, atol=1e-4)


def test_streaming_steps_carry_memory_and_reset_on_request(world: Dataset) -> None:
    model = model_for().eval()
    cfg = model.cfg
    frames = [world.frames[i] for i in (0, 1, 5)]  # 83 ms then 333 ms: irregular
    memory = None
    outs = []
    for f in frames:
        out, memory = model.step(make_batch([f], cfg), memory)
        outs.append(out)
        assert memory.timestamp[0, 0] == f.timestamp
    assert memory.valid.sum() == min(3 * cfg.memory_topk, cfg.memory_len)
    fresh, _ = model.step(make_batch([frames[2]], cfg), None)
    assert (outs[2].logits - fresh.logits).abs().max() > 1e-4  # history made a difference
    valid = fresh.query_valid[0]
    assert valid.sum() == cfg.num_current  # no history: only the new queries count
    after_reset, mem2 = model.step(make_batch([frames[2]], cfg), memory.reset())
    assert torch.equal(after_reset.query_valid, fresh.query_valid)
    assert torch.allclose(after_reset.logits[:, 0, valid], fresh.logits[:, 0, valid], atol=1e-5)
    assert mem2.valid.sum() == cfg.memory_topk
    flagged, _ = model.step(make_batch([frames[2]], cfg, reset=[True]), memory)
    assert torch.allclose(flagged.logits[:, 0, valid], fresh.logits[:, 0, valid], atol=1e-5)

    boxes = decode_boxes(outs[2], cfg.traj_times)
    assert len(boxes) == cfg.traj_topk
    assert boxes.traj.shape == (len(boxes), cfg.num_modes, cfg.traj_steps, 2)
    assert np.allclose(boxes.traj_prob.sum(1), 1.0) and np.all(np.diff(boxes.score) <= 0)
    ego = frames[2].ego_to_global
    inv = np.linalg.inv(ego)
    local = boxes.center @ inv[:3, :3].T + inv[:3, 3]
    assert np.all(np.abs(local[:, :2]) <= 51.2 + 1e-3)  # in range of the ego, in global frame
    assert np.abs(boxes.center[:, 0] - ego[0, 3]).max() < 52  # ego is ~150 m from the origin
    assert np.abs(ego[:2, 3]).max() > 60


def test_decode_then_targets_round_trips_the_ego_frame(world: Dataset) -> None:
    model = model_for().eval()
    cfg = model.cfg
    frame = world.frames[2]
    out, _ = model.step(make_batch([frame], cfg))
    boxes = decode_boxes(out, cfg.traj_times)
    back = targets_from_boxes(boxes, frame.ego_to_global, cfg, boxes.traj[:, 0],
                              np.ones(boxes.traj.shape[::2][:2], bool))
    idx = out.traj_index[0]
    order = torch.argsort(out.scores()[0, idx], descending=True)
    code = out.code[-1, 0, idx[order]]
    assert torch.allclose(back.center, code[:, :3], atol=1e-3)
    assert torch.allclose(back.size.log(), code[:, 3:6], atol=1e-4)
    yaw = torch.atan2(code[:, 6], code[:, 7])
    assert torch.allclose(torch.sin(back.yaw - yaw), torch.zeros(len(yaw)), atol=1e-4)
    assert torch.allclose(back.velocity, code[:, 8:], atol=1e-4)
    assert torch.allclose(back.traj, out.traj[-1, 0, order, 0], atol=1e-3)
    # a detection's attribute is one its class may carry
    for label, attr in zip(boxes.label, boxes.attribute, strict=True):
        if label in (CLASS_INDEX["traffic_cone"], CLASS_INDEX["barrier"]):
            assert attr == -1
        else:
            assert attr >= 0


def test_checkpoint_round_trip(world: Dataset, tmp_path: Path) -> None:
    pts = default_intention_points(10, 6, 2.0) + 0.5
    torch.manual_seed(0)
    model = LASPDetector(tiny_config(temporal="mln"), intention_points=pts).eval()
    recipe = tiny_recipe(loss_traj=0.5, traj_train_topk=7)
    path = tmp_path / "m.pt"
    save_checkpoint(path, model, extra={"step": 7, "command": "lasp train ..."},
                    recipe=recipe.to_dict())
    loaded, extra = load_checkpoint(path)
    assert extra == {"step": 7, "command": "lasp train ..."}
    assert loaded.cfg == model.cfg and not loaded.training
    ck = read_checkpoint(path)
    assert RecipeConfig.from_dict(ck.recipe) == recipe  # the recipe it was trained with
    assert ck.extra == extra and ck.model.cfg == model.cfg
    assert np.array_equal(loaded.intention_points, pts)
    batch = make_batch([world.frames[0]], model.cfg)
    a, _ = model.step(batch)
    b, _ = loaded.step(batch)
    assert torch.equal(a.logits, b.logits) and torch.equal(a.traj, b.traj)
    # float16 for shipping: half the bytes, float32 again when loaded, same outputs to fp16
    save_checkpoint(tmp_path / "half.pt", model, half=True)
    assert (tmp_path / "half.pt").stat().st_size < 0.6 * path.stat().st_size
    small, _ = load_checkpoint(tmp_path / "half.pt")
    assert all(p.dtype == torch.float32 for p in small.parameters())
    assert np.array_equal(small.intention_points, pts)
    c, _ = small.step(batch)
    assert 0 < (c.logits - a.logits).abs().max() < 0.05
    raw = torch.load(path, weights_only=True)
    raw["version"] = 99
    torch.save(raw, tmp_path / "old.pt")
    with pytest.raises(ValueError, match="version"):
        load_checkpoint(tmp_path / "old.pt")


def _flat_form(path: Path, out: Path) -> dict:
    """`path` rewritten as a checkpoint of before the recipe split: one flat `config`, no
    `recipe`; returns the flat config."""
    raw = torch.load(path, weights_only=True)
    flat = json.loads(raw["config"]) | json.loads(raw.pop("recipe"))
    raw["config"] = json.dumps(flat, indent=1, sort_keys=True)
    torch.save(raw, out)
    return flat


def test_a_checkpoint_of_before_the_recipe_split_loads_the_same(world: Dataset,
                                                                 tmp_path: Path) -> None:
    torch.manual_seed(0)
    recipe = tiny_recipe(loss_vel_moving=1.5, class_weights=(2.0,) * 10, forecast=True)
    model = LASPDetector(tiny_config(velocity_cue=True)).eval()
    save_checkpoint(tmp_path / "new.pt", model, extra={"step": 3}, recipe=recipe.to_dict())
    flat = _flat_form(tmp_path / "new.pt", tmp_path / "old.pt")
    assert {"loss_vel_moving", "class_weights", "dn_groups", "embed_dims"} <= set(flat)
    ck = read_checkpoint(tmp_path / "old.pt")
    old = ck.model
    assert ck.extra == {"step": 3}
    assert old.cfg == model.cfg and RecipeConfig.from_dict(ck.recipe) == recipe
    batch = make_batch([world.frames[0]], model.cfg)
    a, _ = model.step(batch)
    b, _ = old.step(batch)
    assert torch.equal(a.logits, b.logits) and torch.equal(a.code, b.code)
    assert torch.equal(a.traj, b.traj)
    save_checkpoint(tmp_path / "again.pt", old, recipe=ck.recipe)  # again: the split form
    raw = torch.load(tmp_path / "again.pt", weights_only=True)
    assert "loss_vel_moving" not in json.loads(raw["config"])
    assert json.loads(raw["recipe"])["loss_vel_moving"] == 1.5


SHIPPED = sorted((Path(__file__).resolve().parents[1] / "deploy" / "models").glob("*.pt"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_every_shipped_checkpoint_loads_splits_and_round_trips(world: Dataset, path: Path,
                                                               tmp_path: Path) -> None:
    """The shipped checkpoints are of the flat form (or, from stage 15b on, already split:
    their recipe beside the config): every one of their fields lands in the ModelConfig or
    the recipe with its value, and a copy written in the split form loads into the same
    network, giving bit-identical outputs."""
    raw = torch.load(path, weights_only=True)
    flat = json.loads(raw["config"]) | json.loads(raw.get("recipe") or "{}")
    ck = read_checkpoint(path)
    model, extra, recipe = ck.model, ck.extra, RecipeConfig.from_dict(ck.recipe)
    assert extra == raw["extra"]
    split = model.cfg.to_dict() | recipe.to_dict()
    assert set(flat) <= set(split)  # nothing dropped
    assert json.loads(json.dumps(split)) == json.loads(json.dumps(split | flat))  # same values
    assert ModelConfig.from_json(model.cfg.to_json()) == model.cfg
    assert RecipeConfig.from_json(recipe.to_json()) == recipe
    assert (model.cfg, recipe) == split_config(flat)
    save_checkpoint(tmp_path / "split.pt", model, extra=extra, half=True, recipe=recipe.to_dict())
    back = read_checkpoint(tmp_path / "split.pt")
    again = back.model
    assert again.cfg == model.cfg and RecipeConfig.from_dict(back.recipe) == recipe
    mine, theirs = model.state_dict(), again.state_dict()
    assert mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine)
    batch = make_batch([world.frames[0]], model.cfg)
    a, mem_a = model.step(batch)
    b, mem_b = again.step(batch)
    a, _ = model.step(make_batch([world.frames[2]], model.cfg), mem_a)
    b, _ = again.step(make_batch([world.frames[2]], model.cfg), mem_b)
    for name in ("logits", "code", "attr", "traj", "traj_logits"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name


def test_kmeans_is_deterministic_and_finds_clusters() -> None:
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0.0], [20.0, 0.0], [15.0, 8.0]])
    pts = np.concatenate([c + rng.normal(0, 0.3, (50, 2)) for c in centres])
    a, b = kmeans(pts, 3, seed=4), kmeans(pts, 3, seed=4)
    assert np.array_equal(a, b)
    for c in centres:
        assert np.linalg.norm(a - c, axis=1).min() < 0.3
    few = kmeans(np.array([[1.0, 2.0], [1.0, 2.0], [3.0, 0.0]]), 6, seed=0)
    assert few.shape == (6, 2) and len(np.unique(few, axis=0)) == 2


def test_intention_points_from_the_training_split_are_in_the_agents_frame(world: Dataset
                                                                          ) -> None:
    pts = compute_intention_points(world, num_modes=6, horizon_s=0.5, seed=1)
    again = compute_intention_points(world, num_modes=6, horizon_s=0.5, seed=1)
    assert pts.shape == (10, 6, 2) and pts.dtype == np.float32 and np.array_equal(pts, again)
    car = pts[CLASS_INDEX["car"]]
    far = car[np.argmax(np.linalg.norm(car, axis=1))]
    # in the world the ego's road runs along global -x; in each car's frame motion is forward
    assert far[0] > 2.0 and abs(far[1]) < far[0]


def test_intention_head_modes_start_at_their_points_and_refine_per_layer() -> None:
    torch.manual_seed(0)
    cfg = tiny_config()
    pts = default_intention_points(10, 6, 2.0)
    head = IntentionHead(cfg, pts)
    det = torch.randn(1, 5, cfg.embed_dims)
    centre = torch.tensor([[[10.0, 5.0, 0.0]] * 3])
    yaw = torch.tensor([[0.0, np.pi / 2, np.pi]])
    label = torch.tensor([[0, 5, 9]])
    traj, logits, anchor = head(det, torch.ones(1, 5, dtype=torch.bool),
                                torch.tensor([[0, 2, 4]]), centre, yaw, label)
    assert traj.shape == (cfg.traj_layers, 1, 3, 6, 4, 2) and logits.shape == (2, 1, 3, 6)
    # anchors end at the class's intention points, rotated by the agent's heading
    end = anchor[0, :, :, -1]
    expected = to_ego(torch.from_numpy(pts)[label[0]][None], centre[..., :2], yaw)[0]
    assert torch.allclose(end, expected, atol=1e-4)
    assert torch.allclose(end[1, 2], torch.tensor([10.0, 5.0 + 16.0]), atol=1e-4)  # turned left
    assert (traj[1] - traj[0]).abs().max() > 1e-4  # the second layer refines the first
    traj.sum().backward()
    assert head.intent_mlp[0].weight.grad.abs().sum() > 0


def test_velocity_anchored_modes_are_constant_velocity_when_the_layers_add_nothing() -> None:
    """traj_velocity_anchor: every mode starts on velocity x t, so with zero residuals each
    mode is the constant-velocity path (ego frame), whatever the heading; the anchors that
    pick the winning mode stay the intention lines."""
    torch.manual_seed(0)
    cfg = tiny_config(traj_velocity_anchor=True)
    head = IntentionHead(cfg, default_intention_points(10, 6, 2.0))
    for layer in head.layers:  # the learned residual: nothing
        torch.nn.init.zeros_(layer.traj[-1].weight)
        torch.nn.init.zeros_(layer.traj[-1].bias)
    centre = torch.tensor([[[10.0, 5.0, 0.0], [-3.0, 2.0, 0.0]]])
    yaw = torch.tensor([[0.3, 2.0]])
    vel = torch.tensor([[[6.0, 0.0], [-1.0, 2.0]]])
    traj, _, anchor = head(torch.randn(1, 4, cfg.embed_dims), torch.ones(1, 4, dtype=torch.bool),
                           torch.tensor([[0, 3]]), centre, yaw, torch.tensor([[0, 8]]), vel)
    times = torch.tensor(cfg.traj_times)
    expected = centre[0, :, None, :2] + vel[0, :, None] * times[None, :, None]  # (P, S, 2)
    for layer in range(cfg.traj_layers):
        for mode in range(cfg.num_modes):
            assert torch.allclose(traj[layer, 0, :, mode], expected, atol=1e-4)
    assert not torch.allclose(anchor[0, :, 0], expected, atol=0.1)  # intention lines
    off = IntentionHead(tiny_config(), default_intention_points(10, 6, 2.0))
    off.load_state_dict(head.state_dict())
    plain, _, _ = off(torch.randn(1, 4, cfg.embed_dims), torch.ones(1, 4, dtype=torch.bool),
                      torch.tensor([[0, 3]]), centre, yaw, torch.tensor([[0, 8]]), vel)
    assert torch.allclose(plain[-1], anchor, atol=1e-4)  # off: the intention lines


def test_trajectory_loss_is_winner_take_all_on_the_nearest_anchor(world: Dataset) -> None:
    model = model_for().train()
    cfg = model.cfg
    frame = world.frames[0]
    with torch.no_grad():
        out, _ = model.forward_frame(make_batch([frame], cfg))
    t = frame_targets(world, frame, cfg)
    has = t.traj_valid.any(-1)
    n = min(int(has.sum()), 20)
    assert n > 0
    gt_i = torch.nonzero(has)[:n, 0]
    matches = [(torch.arange(n), gt_i)]
    gt = t.traj[gt_i]
    anchor = gt[:, None].repeat(1, 6, 1, 1) + 100.0  # every anchor far ...
    anchor[:, 2] = gt  # ... but mode 2's
    traj = out.traj.clone()
    traj[:, 0, :n] = anchor + 10.0
    logits = torch.zeros_like(out.traj_logits)
    logits[:, 0, :n, 2] = 20.0
    crit = LASPCriterion(cfg, RECIPE)
    right = traj.clone()
    right[:, 0, :n, 2] = gt
    anchors = out.traj_anchor.clone()
    anchors[0, :n] = anchor
    base = replace(out, traj_logits=logits)
    reg, mode = crit._trajectory(replace(base, traj=right, traj_anchor=anchors), [t], matches)
    assert reg < 1e-4 and mode < 1e-4
    wrong = traj.clone()
    wrong[:, 0, :n, 3] = gt  # a perfect non-winning mode does not count
    reg, mode = crit._trajectory(replace(base, traj=wrong, traj_anchor=anchors), [t], matches)
    assert reg > 5.0


@pytest.mark.parametrize(("temporal", "proposals"), [("none", 0), ("mln", 0), ("ode", 8)])
def test_every_temporal_mode_trains_and_streams(world: Dataset, temporal: str,
                                                proposals: int) -> None:
    model = model_for(temporal, num_proposals=proposals).train()
    cfg = model.cfg
    clip = [world.frames[0], world.frames[2]]
    tg = [[frame_targets(world, f, cfg)] for f in clip]
    outs, _ = forward_clip(model, [make_batch([f], cfg) for f in clip], tg, RECIPE)
    loss = LASPCriterion(cfg, RECIPE).clip(outs, tg)["loss"]
    loss.backward()
    assert torch.isfinite(loss)
    model.eval()
    out, mem = model.step(make_batch([clip[0]], cfg))
    out, mem = model.step(make_batch([clip[1]], cfg), mem)
    assert len(decode_boxes(out, cfg.traj_times, score_threshold=0.0)) == cfg.traj_topk


def test_token_pooling_gives_the_decoder_a_quarter_of_the_keys_and_still_trains(
    world: Dataset,
) -> None:
    keys: dict[int, int] = {}
    for pool in (1, 2):
        model = model_for(token_pool=pool).train()
        cfg = model.cfg
        hook = model.decoder.register_forward_pre_hook(
            lambda _m, args, pool=pool: keys.__setitem__(pool, args[2].shape[1]))
        clip = [world.frames[0], world.frames[2]]
        tg = [[frame_targets(world, f, cfg)] for f in clip]
        outs, _ = forward_clip(model, [make_batch([f], cfg) for f in clip], tg, RECIPE)
        loss = LASPCriterion(cfg, RECIPE).clip(outs, tg)["loss"]
        loss.backward()
        hook.remove()
        assert torch.isfinite(loss)
        assert model.pe.mlp[0].weight.grad.abs().sum() > 0  # the pooled PE is trained
    h, w = -(-cfg.image_height // cfg.stride), -(-cfg.image_width // cfg.stride)  # ceil
    assert keys[1] == cfg.num_cameras * h * w
    assert keys[2] == cfg.num_cameras * -(-h // 2) * -(-w // 2)


def test_frozen_batch_norm_keeps_its_statistics_and_affine_while_the_convs_train(
    world: Dataset,
) -> None:
    model = model_for()
    model.backbone.freeze_batch_norm()
    model.train()  # must not put batch norm back into training mode
    bns = [m for m in model.backbone.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert bns and not any(m.training for m in bns)
    before = {k: v.clone() for k, v in model.backbone.state_dict().items()}
    cfg = model.cfg
    clip = [world.frames[0], world.frames[2]]
    tg = [[frame_targets(world, f, cfg)] for f in clip]
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    outs, _ = forward_clip(model, [make_batch([f], cfg) for f in clip], tg, RECIPE)
    LASPCriterion(cfg, RECIPE).clip(outs, tg)["loss"].backward()
    opt.step()
    after = model.backbone.state_dict()
    bn_keys = [k for k in before if any(k.startswith(n + ".") for n, m in
                                        model.backbone.named_modules()
                                        if isinstance(m, torch.nn.BatchNorm2d))]
    assert bn_keys and all(torch.equal(before[k], after[k]) for k in bn_keys)
    conv = [k for k in before if k not in bn_keys and k.endswith("weight")]
    assert any(not torch.equal(before[k], after[k]) for k in conv)


def test_a_batch_with_an_empty_item_and_per_item_reset(world: Dataset) -> None:
    model = model_for().train()
    cfg = model.cfg
    f0, f1 = world.frames[0], world.frames[2]
    t = frame_targets(world, f0, cfg)
    empty = replace(t, **{k: getattr(t, k)[:0] for k in t.__dataclass_fields__})
    batch = make_batch([f0, f1], cfg)
    out, memory = model.forward_frame(batch, None, make_denoising([t, empty], cfg, RECIPE))
    criterion = LASPCriterion(cfg, RECIPE)
    losses = criterion(out, [t, empty])
    assert all(torch.isfinite(v) for v in losses.values()) and losses["box"] > 0
    losses["loss"].backward()
    dn = make_denoising([empty, empty], cfg, RECIPE)
    nothing = criterion(model.forward_frame(batch, None, dn)[0], [empty, empty])
    assert nothing["box"] == 0 and nothing["traj"] == 0 and torch.isfinite(nothing["loss"])
    out, _ = model.forward_frame(make_batch([f1, f0], cfg, reset=[False, True]), memory)
    propagated = out.query_valid[:, cfg.num_current:]
    assert propagated[0].any() and not propagated[1].any()


def test_training_trajectories_for_the_top_queries_only(world: Dataset) -> None:
    model = model_for().train()
    cfg = model.cfg
    f = world.frames[0]
    t = frame_targets(world, f, cfg)
    dn = make_denoising([t], cfg, RECIPE)
    out, _ = model.forward_frame(make_batch([f], cfg), None, dn, train_traj_topk=6)
    assert out.traj_index.shape == (1, 6) and out.traj.shape[2] == 6
    top = out.scores().topk(6, dim=1).indices
    assert set(out.traj_index[0].tolist()) == set(top[0].tolist())
    # only matched queries among the six get a trajectory loss
    losses = LASPCriterion(cfg, RECIPE)(out, [t])
    assert torch.isfinite(losses["traj"]) and torch.isfinite(losses["loss"])
    everyone = model_for().train().forward_frame(make_batch([f], cfg), None, dn)[0]
    assert everyone.traj_index.shape[1] == everyone.query_valid.shape[1]  # 0: every query
    # in eval mode the training inputs change nothing: no denoising, cfg.traj_topk queries
    model.eval()
    with torch.no_grad():
        given, _ = model.forward_frame(make_batch([f], cfg), None, dn, train_traj_topk=6,
                                       detach_memory=False)
        plain, _ = model.forward_frame(make_batch([f], cfg))
    assert given.dn is None and given.traj_index.shape == (1, cfg.traj_topk)
    assert torch.equal(given.logits, plain.logits) and torch.equal(given.traj, plain.traj)


def test_the_motion_gate_stops_boxes_the_attribute_head_calls_still(world: Dataset) -> None:
    """Parked cars, standing pedestrians and every cone keep still; moving boxes keep
    their velocity and trajectories. Compensators extrapolate whatever they are given."""
    from dataclasses import replace

    from lasp.shared.classes import ATTRIBUTE_INDEX, DETECTION_CLASSES

    model = model_for().eval()
    cfg = model.cfg
    out, _ = model.step(make_batch([world.frames[2]], cfg))
    n = out.logits.shape[2]
    cls = {c: DETECTION_CLASSES.index(c) for c in ("car", "pedestrian", "traffic_cone")}
    kind = torch.arange(n) % 4  # 0 moving car, 1 parked car, 2 standing pedestrian, 3 cone
    logits = torch.full_like(out.logits, -8.0)
    label = torch.tensor([cls["car"], cls["car"], cls["pedestrian"], cls["traffic_cone"]])[kind]
    logits[:, 0, torch.arange(n), label] = torch.linspace(4.0, 0.0, n)  # distinct scores
    attr = torch.zeros_like(out.attr)
    attr[:, 0, kind == 0, ATTRIBUTE_INDEX["vehicle.moving"]] = 5.0
    attr[:, 0, kind == 1, ATTRIBUTE_INDEX["vehicle.parked"]] = 5.0
    attr[:, 0, kind == 2, ATTRIBUTE_INDEX["pedestrian.standing"]] = 5.0
    code = out.code.clone()
    code[..., 8:10] = torch.tensor([3.0, -1.0])  # every box: 3.2 m/s in the ego frame
    out = replace(out, logits=logits, attr=attr, code=code)
    plain = decode_boxes(out, cfg.traj_times)
    gated = decode_boxes(out, cfg.traj_times, motion_gate=True)
    moving = plain.attribute == ATTRIBUTE_INDEX["vehicle.moving"]
    assert moving.any() and (~moving).any()
    assert np.allclose(np.linalg.norm(plain.velocity, axis=1), np.hypot(3.0, 1.0))
    assert np.allclose(gated.velocity[moving], plain.velocity[moving])
    assert np.array_equal(gated.traj[moving], plain.traj[moving])
    assert np.all(gated.velocity[~moving] == 0.0)
    still = gated.traj[~moving]  # every mode and step at the box's own centre
    assert np.allclose(still, gated.center[~moving, None, None, :2], atol=1e-4)
    assert np.array_equal(gated.center, plain.center) and np.array_equal(gated.score, plain.score)
