"""The motion cue of the velocity head: a propagated query's displacement measures velocity."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch

from lasp.shared.data.reader import Dataset
from lasp.shared.model import LASPDetector, frame_targets, make_batch, tiny_config
from lasp.shared.model.heads import DetectionHead, MotionCue, VelocityFromMotion, associate
from lasp.shared.model.memory import MemoryQueue
from lasp.shared.model.temporal import propagate_reference
from lasp.shared.training.denoising import forward_clip
from lasp.shared.training.losses import LASPCriterion
from lasp.shared.training.recipe import tiny_recipe


def ego_pose(x: float, yaw: float = 0.0) -> torch.Tensor:
    pose = torch.eye(4, dtype=torch.float64)
    pose[0, 0], pose[0, 1], pose[1, 0], pose[1, 1] = (math.cos(yaw), -math.sin(yaw),
                                                      math.sin(yaw), math.cos(yaw))
    pose[0, 3] = x
    return pose


def two_frame_cue(yaw: float = 0.0) -> tuple[MotionCue, torch.Tensor]:
    """An object 10 m ahead moving +5 m/s (global x) while the ego drives 2 m in 0.25 s.

    Returns the cue of its memory entry at the second frame and the object's true
    centre in the second frame's ego frame.
    """
    mem = MemoryQueue.empty(1, 2, 8)
    first, second = ego_pose(0.0, yaw), ego_pose(2.0, yaw)
    # entry: centre 10 m ahead of the first ego pose (its own frame), stored velocity 0
    ahead = torch.tensor([10.0 * math.cos(yaw), 10.0 * math.sin(yaw)])
    mem = mem.push(torch.zeros(1, 1, 8), torch.tensor([[[10.0, 0.0, 0.8]]]),
                   torch.zeros(1, 1, 2), torch.ones(1, 1), torch.tensor([0]), first[None], 1)
    dt, rel, usable = mem.motion(torch.tensor([250_000]), second[None], 2.0)
    prev_c, prev_v = propagate_reference(mem.ref, mem.velocity, dt, rel, False)
    cue = MotionCue(prev_c, prev_v, dt, usable)
    # truth: the object moved 1.25 m along global x; express it in the second ego frame
    g = torch.tensor([ahead[0] + 1.25, ahead[1], 0.8], dtype=torch.float64)
    inv = torch.linalg.inv(second)
    now = (inv[:3, :3] @ g + inv[:3, 3]).float()
    return cue, now


@pytest.mark.parametrize("yaw", [0.0, 0.7])
def test_displacement_over_dt_measures_the_ground_velocity(yaw: float) -> None:
    cue, now = two_frame_cue(yaw)
    head = VelocityFromMotion(16)
    torch.nn.init.constant_(head.gate[-1].bias, 30.0)  # all gain on the observation
    far = now + torch.tensor([20.0, 0.0, 0.0])  # a query with no entry in reach
    centres = torch.stack([now, far])[None]
    v = head(torch.zeros(1, 2, 16), centres, torch.zeros(1, 2, 2), cue)
    # 5 m/s along global x, seen in the (rotated) second ego frame's axes
    expected = torch.tensor([5 * math.cos(yaw), -5 * math.sin(yaw)])
    assert torch.allclose(v[0, 0], expected, atol=1e-4)
    assert torch.equal(v[0, 1], torch.zeros(2))  # nothing to associate with


def test_each_query_takes_its_nearest_entry_within_reach() -> None:
    # two entries 6 m apart, both 0.25 s old, the ego standing still
    prev = torch.tensor([[[10.0, 0.0, 0.8], [10.0, 6.0, 0.8], [0.0, 0.0, 0.0]]])
    cue = MotionCue(prev, torch.tensor([[[1.0, 0.0], [0.0, 2.0], [0.0, 0.0]]]),
                    torch.tensor([[0.25, 0.25, 0.25]]), torch.tensor([[True, True, False]]))
    centres = torch.tensor([[[10.5, 0.0], [10.0, 6.5], [0.2, 0.0], [13.5, 3.0]]])
    prev_c, prev_v, _, found = associate(centres, cue)
    assert found.tolist() == [[True, True, False, False]]  # invalid; 4.6 m > 12 m/s x 0.25 s
    assert torch.equal(prev_c[0, :2], prev[0, :2, :2])
    assert torch.equal(prev_v[0, :2], cue.prev_velocity[0, :2])
    # an entry too old (or too recent) to give a speed is not used either
    stale = MotionCue(prev, cue.prev_velocity, torch.tensor([[0.9, 0.01, 0.25]]), cue.valid)
    assert not associate(centres, stale)[3].any()


def test_queries_with_no_entry_get_only_the_residual() -> None:
    cue, now = two_frame_cue()
    none = MotionCue(cue.prev_center, cue.prev_velocity, cue.dt, torch.zeros_like(cue.valid))
    head = VelocityFromMotion(16)
    residual = torch.tensor([[[0.3, -0.2], [1.0, 2.0]]])
    v = head(torch.zeros(1, 2, 16), now.expand(1, 2, 3), residual, none)
    assert torch.equal(v, residual)
    # with an observation the gain blends it with the entry's previous velocity (0 here)
    v = head(torch.zeros(1, 2, 16), now.expand(1, 2, 3), torch.zeros(1, 2, 2), cue)
    assert torch.allclose(v[0, 0], torch.tensor([2.5, 0.0]), atol=1e-4)  # gate starts at 0.5


def test_the_velocity_loss_does_not_move_the_centre() -> None:
    cfg = tiny_config(velocity_cue=True)
    head = DetectionHead(cfg)
    cue, _ = two_frame_cue()
    x = torch.randn(1, 2, cfg.embed_dims, requires_grad=True)
    ref = torch.full((1, 2, 3), 0.5)
    _, code, _ = head(x, ref, cue)
    code[..., 8:].sum().backward()
    assert head.motion is not None
    assert head.motion.gate[-1].weight.grad is not None
    # the centre's own weights get no gradient from the velocity
    w = head.reg[-1].weight.grad
    assert w is not None and torch.all(w[:3] == 0) and torch.any(w[8:] != 0)


def test_without_the_cue_checkpoints_keep_their_shapes() -> None:
    old = LASPDetector(tiny_config())
    new = LASPDetector(tiny_config(velocity_cue=True))
    old_keys = set(old.state_dict())
    extra = set(new.state_dict()) - old_keys
    assert old_keys <= set(new.state_dict())
    assert extra and all(".motion." in k or k.startswith("intention.vel_proj") for k in extra)


@pytest.fixture(scope="module")
def world(model_world: Dataset) -> Dataset:
    return model_world


def test_the_model_gives_every_query_the_memory_of_the_last_frames(world: Dataset) -> None:
    torch.manual_seed(0)
    model = LASPDetector(tiny_config(velocity_cue=True, num_proposals=4)).train()
    recipe = tiny_recipe()
    cfg = model.cfg
    clip = [world.frames[0], world.frames[3]]
    tg = [[frame_targets(world, f, cfg)] for f in clip]
    seen: list[MotionCue] = []
    hook = model.heads[0].register_forward_hook(lambda m, args, out: seen.append(args[2]))
    outs, _ = forward_clip(model, [make_batch([f], cfg) for f in clip], tg, recipe)
    hook.remove()
    losses = LASPCriterion(cfg, recipe).clip(outs, tg)
    losses["loss"].backward()
    assert torch.isfinite(losses["loss"])
    first, second = seen
    assert not first.valid.any()  # empty memory on the first frame
    assert second.valid.sum() == cfg.memory_topk  # the first frame's pushed entries
    assert torch.allclose(second.dt[second.valid], torch.tensor(0.25), atol=1e-3)
    grads = {n: p.grad for n, p in model.named_parameters()}
    for part in ("heads.0.motion", "intention.vel_proj"):
        assert any(g is not None and g.abs().sum() > 0
                   for n, g in grads.items() if n.startswith(part)), part
    model.eval()
    out, mem = model.step(make_batch([clip[0]], cfg))
    out, _ = model.step(make_batch([clip[1]], cfg), mem)
    assert torch.isfinite(out.code).all()


def test_the_longest_baseline_rule_takes_the_oldest_entry_of_a_standing_object() -> None:
    # one standing object seen 0.25 s and 0.9 s ago (jittered 0.3 / 0.4 m), and a
    # neighbour 6 m away whose old entry is out of reach
    prev = torch.tensor([[[10.3, 0.0, 0.8], [10.0, 0.4, 0.8], [10.0, 6.0, 0.8]]])
    cue = MotionCue(prev, torch.zeros(1, 3, 2), torch.tensor([[0.25, 0.9, 0.9]]),
                    torch.ones(1, 3, dtype=torch.bool))
    here = torch.tensor([[[10.0, 0.0]]])
    assert associate(here, cue, 1.0)[2].item() == pytest.approx(0.25)  # nearest
    _, _, dt, found = associate(here, cue, 1.0, prefer_longest=True)
    assert found.item() and dt.item() == pytest.approx(0.9)
    # the longer baseline divides the same jitter by 3.6x the time
    head = VelocityFromMotion(16, max_dt_s=1.0, prefer_longest=True)
    torch.nn.init.constant_(head.gate[-1].bias, 30.0)
    v = head(torch.zeros(1, 1, 16), torch.tensor([[[10.0, 0.0, 0.8]]]), torch.zeros(1, 1, 2),
             cue)
    assert v.norm().item() == pytest.approx(0.4 / 0.9, abs=1e-4)


def test_a_moving_object_keeps_its_own_entries_under_the_longest_baseline_rule() -> None:
    # 5 m/s along x: entries 0.25 s and 0.75 s old at 1.25 m and 3.75 m behind
    prev = torch.tensor([[[8.75, 0.0, 0.8], [6.25, 0.0, 0.8]]])
    cue = MotionCue(prev, torch.zeros(1, 2, 2), torch.tensor([[0.25, 0.75]]),
                    torch.ones(1, 2, dtype=torch.bool))
    head = VelocityFromMotion(16, max_dt_s=1.0, prefer_longest=True)
    torch.nn.init.constant_(head.gate[-1].bias, 30.0)
    v = head(torch.zeros(1, 1, 16), torch.tensor([[[10.0, 0.0, 0.8]]]), torch.zeros(1, 1, 2),
             cue)
    assert torch.allclose(v[0, 0], torch.tensor([5.0, 0.0]), atol=1e-4)


def test_a_bounded_residual_cannot_exceed_its_bound() -> None:
    cue, now = two_frame_cue()
    none = MotionCue(cue.prev_center, cue.prev_velocity, cue.dt, torch.zeros_like(cue.valid))
    head = VelocityFromMotion(16, residual_max=3.0)
    residual = torch.tensor([[[0.01, -0.02], [40.0, -25.0]]])
    v = head(torch.zeros(1, 2, 16), now.expand(1, 2, 3), residual, none)
    assert torch.allclose(v[0, 0], residual[0, 0], atol=1e-5)  # small: unchanged
    assert v[0, 1].abs().max() <= 3.0 and torch.all(torch.sign(v[0, 1]) == torch.tensor([1, -1]))


def test_moving_objects_weigh_more_in_the_velocity_loss() -> None:
    gt_code = torch.zeros(2, 10)
    gt_vel = torch.tensor([[0.0, 0.0], [5.0, 0.0]])
    gt_code[1, 8] = 5.0
    pred = gt_code.clone()
    pred[:, 9] = 1.0  # the same 1 m/s error on both boxes
    plain = LASPCriterion(tiny_config(), tiny_recipe(code_weights=(1.0,) * 10))
    weighted = LASPCriterion(tiny_config(), tiny_recipe(code_weights=(1.0,) * 10,
                                                        loss_vel_moving=1.5))
    label = torch.zeros(2, dtype=torch.long)
    per_box = [weighted._box_l1(pred[i:i + 1], gt_code[i:i + 1], gt_vel[i:i + 1],
                                label[:1]).item() for i in range(2)]
    assert plain._box_l1(pred, gt_code, gt_vel, label).item() == pytest.approx(2.0)
    assert per_box == pytest.approx([1.0, 2.5])  # 1 + 1.5 x min(5, 5) / 5
    # a box with an unknown velocity still adds nothing
    unknown = torch.full((1, 2), float("nan"))
    assert weighted._box_l1(pred[:1], gt_code[:1], unknown, label[:1]).item() == 0.0


def test_low_score_entries_are_never_associated(world: Dataset) -> None:
    """A background query's entry beside a real object must not lend it a displacement."""
    torch.manual_seed(0)
    clip = [world.frames[0], world.frames[3]]
    for min_score in (0.0, 0.5):
        model = LASPDetector(tiny_config(velocity_cue=True, num_proposals=4,
                                         velocity_cue_min_score=min_score)).eval()
        cfg = model.cfg
        _, mem = model.step(make_batch([clip[0]], cfg))
        scores = torch.where(torch.arange(mem.length) % 2 == 0, 0.9, 0.1)[None]
        mem = replace(mem, score=scores.to(mem.score.dtype))
        seen: list[MotionCue] = []
        hook = model.heads[0].register_forward_hook(lambda m, a, out, seen=seen: seen.append(a[2]))
        model.step(make_batch([clip[1]], cfg), mem)
        hook.remove()
        candidates = seen[0].valid[0]
        assert candidates.any()
        if min_score:
            assert not candidates[scores[0] < min_score].any()
        else:
            assert candidates[scores[0] < 0.5].any()


def test_at_orin_gaps_a_fast_object_is_associated_only_with_a_wider_reach() -> None:
    # 10 m/s along x, seen one Orin frame (0.556 s) ago 5.56 m behind: beyond the 4 m bound
    prev = torch.tensor([[[4.44, 0.0, 0.8]]])
    cue = MotionCue(prev, torch.tensor([[[10.0, 0.0]]]), torch.tensor([[0.556]]),
                    torch.ones(1, 1, dtype=torch.bool))
    here = torch.tensor([[[10.0, 0.0]]])
    assert not associate(here, cue, 1.0)[3].item()
    head = VelocityFromMotion(16, max_dt_s=1.0, radius_max_m=8.0)
    torch.nn.init.constant_(head.gate[-1].bias, 30.0)  # trust the observation
    v = head(torch.zeros(1, 1, 16), torch.tensor([[[10.0, 0.0, 0.8]]]), torch.zeros(1, 1, 2),
             cue)
    assert torch.allclose(v[0, 0], torch.tensor([10.0, 0.0]), atol=1e-3)


def test_gating_on_the_predicted_position_keeps_a_fast_object_off_a_standing_neighbour() -> None:
    # an 8 m/s object's own entry 1.1 s old (8.8 m behind, its velocity known) and a
    # standing neighbour's entry 2 m beside where the object is now
    prev = torch.tensor([[[1.2, 0.0, 0.8], [10.0, 2.0, 0.8]]])
    cue = MotionCue(prev, torch.tensor([[[8.0, 0.0], [0.0, 0.0]]]), torch.tensor([[1.1, 1.1]]),
                    torch.ones(1, 2, dtype=torch.bool))
    here = torch.tensor([[[10.0, 0.0]]])
    plain_c, _, _, plain_found = associate(here, cue, 2.0, radius_max_m=12.0)
    assert plain_found.item() and torch.allclose(plain_c[0, 0], torch.tensor([10.0, 2.0]))
    own_c, own_v, _, found = associate(here, cue, 2.0, radius_max_m=12.0,
                                       gate_on_prediction=True)
    assert found.item() and torch.allclose(own_c[0, 0], torch.tensor([1.2, 0.0]))
    assert torch.allclose(own_v[0, 0], torch.tensor([8.0, 0.0]))
