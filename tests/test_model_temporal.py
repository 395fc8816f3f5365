"""Memory queue and temporal alignment (none / mln / ode): shapes and their properties."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from lasp.shared.model.config import tiny_config
from lasp.shared.model.memory import MemoryQueue
from lasp.shared.model.temporal import (
    MLNAlign,
    NoAlign,
    ODEAlign,
    make_temporal,
    motion_features,
    propagate_reference,
)


def pose(x: float, y: float, yaw: float) -> torch.Tensor:
    p = torch.eye(4, dtype=torch.float64)
    p[:2, :2] = torch.tensor([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    p[0, 3], p[1, 3] = x, y
    return p


def random_motion(shape: tuple[int, ...], gen: torch.Generator) -> tuple[torch.Tensor, ...]:
    rel = pose(1.5, -0.4, 0.1).float().expand(*shape, 4, 4)
    vel = torch.randn(*shape, 2, generator=gen) * 5
    dt = torch.rand(shape, generator=gen)
    return rel, vel, dt


@pytest.fixture
def ode() -> ODEAlign:
    torch.manual_seed(0)
    return ODEAlign(tiny_config(ode_state_dims=12, ode_bases=3))


def test_ode_eigenbasis_is_orthogonal_also_after_an_optimiser_step(ode: ODEAlign) -> None:
    eye = torch.eye(ode.dims)
    e = ode.eigenbasis()
    assert torch.allclose(e.T @ e, eye, atol=1e-5)
    assert not torch.allclose(e, eye, atol=1e-3)  # a real rotation, not the identity
    before = ode.skew.detach().clone()
    opt = torch.optim.Adam(ode.parameters(), lr=0.5)
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(4, 7, 32, generator=gen)
    rel, vel, dt = random_motion((4, 7), gen)
    out, _ = ode.memory(x, x, motion_features(rel, vel, dt), dt)
    (out - torch.randn_like(out)).pow(2).mean().backward()
    opt.step()
    assert not torch.allclose(ode.skew.detach(), before)
    e = ode.eigenbasis().detach()
    assert torch.allclose(e.T @ e, eye, atol=1e-5)
    assert torch.allclose(e @ e.T, eye, atol=1e-5)


def test_ode_zero_interval_is_identity_on_z(ode: ODEAlign) -> None:
    gen = torch.Generator().manual_seed(2)
    z = torch.randn(5, 9, ode.dims, generator=gen)
    rel, vel, dt = random_motion((5, 9), gen)
    rates = ode.rates(motion_features(rel, vel, dt))
    out = ode.advance(z, rates, torch.zeros(5, 9), ode.eigenbasis())
    assert torch.allclose(out, z, atol=1e-5)
    # and a non-zero interval does move it
    moved = ode.advance(z, rates, torch.full((5, 9), 0.7), ode.eigenbasis())
    assert (moved - z).abs().max() > 1e-3


def test_ode_semigroup_a_then_b_equals_a_plus_b(ode: ODEAlign) -> None:
    gen = torch.Generator().manual_seed(3)
    z = torch.randn(6, ode.dims, generator=gen)
    rel, vel, _ = random_motion((6,), gen)
    e = ode.eigenbasis()
    a = torch.rand(6, generator=gen) * 0.5
    b = torch.rand(6, generator=gen) * 1.5
    rates = ode.rates(motion_features(rel, vel, torch.zeros(6)))  # m fixed
    two_steps = ode.advance(ode.advance(z, rates, a, e), rates, b, e)
    one_step = ode.advance(z, rates, a + b, e)
    assert torch.allclose(two_steps, one_step, atol=1e-5)


def test_ode_rates_are_non_positive_so_the_state_never_grows(ode: ODEAlign) -> None:
    gen = torch.Generator().manual_seed(4)
    rel, vel, dt = random_motion((50,), gen)
    rates = ode.rates(motion_features(rel, vel, dt * 10))
    assert (rates <= 0).all()
    z = torch.randn(50, ode.dims, generator=gen)
    e = ode.eigenbasis()
    norms = [ode.advance(z, rates, torch.full((50,), t), e).norm(dim=-1) for t in (0, 0.5, 2, 8)]
    for earlier, later in itertools.pairwise(norms):
        assert (later <= earlier + 1e-5).all()


def test_ode_rates_depend_on_motion(ode: ODEAlign) -> None:
    still = motion_features(torch.eye(4)[None], torch.zeros(1, 2), torch.zeros(1))
    fast = motion_features(pose(3.0, 0.0, 0.3).float()[None], torch.tensor([[12.0, 1.0]]),
                           torch.tensor([0.4]))
    assert (ode.rates(still) - ode.rates(fast)).abs().max() > 1e-4


def test_ode_gradients_reach_every_parameter(ode: ODEAlign) -> None:
    gen = torch.Generator().manual_seed(5)
    x = torch.randn(2, 8, 32, generator=gen)
    rel, vel, dt = random_motion((2, 8), gen)
    out, _ = ode.memory(x, x, motion_features(rel, vel, dt), dt)
    out.square().sum().backward()
    for name, p in ode.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


def test_ode_current_queries_get_the_same_map_at_zero_interval(ode: ODEAlign) -> None:
    gen = torch.Generator().manual_seed(6)
    x = torch.randn(3, 4, 32, generator=gen)
    rel, vel, _ = random_motion((3, 4), gen)
    dt = torch.zeros(3, 4)
    from_memory, _ = ode.memory(x, x, motion_features(rel, vel, dt), dt)
    current, _ = ode.current(x, x)
    assert torch.allclose(from_memory, current, atol=1e-5)


def test_mln_is_conditioned_on_motion_and_none_changes_nothing() -> None:
    torch.manual_seed(0)
    cfg = tiny_config()
    mln = MLNAlign(cfg)
    for ln in (mln.embed_ln, mln.pos_ln):  # as after some training: scale/shift depend on m
        torch.nn.init.normal_(ln.gamma.weight, std=0.1)
        torch.nn.init.normal_(ln.beta.weight, std=0.1)
    x = torch.randn(1, 5, cfg.embed_dims)
    m1 = motion_features(torch.eye(4).expand(1, 5, 4, 4), torch.zeros(1, 5, 2), torch.zeros(1, 5))
    m2 = motion_features(pose(2.0, 0.0, 0.2).float().expand(1, 5, 4, 4),
                         torch.ones(1, 5, 2) * 3, torch.full((1, 5), 0.3))
    e1, p1 = mln.memory(x, x, m1, torch.zeros(1, 5))
    e2, p2 = mln.memory(x, x, m2, torch.zeros(1, 5))
    assert (e1 - e2).abs().max() > 1e-3 and (p1 - p2).abs().max() > 1e-3
    cur, _ = mln.current(x, x)
    assert torch.allclose(cur, e1, atol=1e-5)  # current = zero motion
    none = NoAlign()
    e, p = none.memory(x, x + 1, m2, torch.ones(1, 5))
    assert e is x and torch.equal(p, x + 1)
    assert isinstance(make_temporal(tiny_config(temporal="none")), NoAlign)
    assert isinstance(make_temporal(tiny_config(temporal="mln")), MLNAlign)
    assert isinstance(make_temporal(tiny_config(temporal="ode")), ODEAlign)


def test_reference_moves_by_ego_transform_plus_velocity() -> None:
    # the object was at x = 10 m moving +2 m/s; 0.5 s later the ego has driven 5 m forward
    then, now = pose(100.0, 50.0, 0.0), pose(105.0, 50.0, 0.0)
    rel = torch.linalg.solve(now, then).float()
    ref = torch.tensor([[10.0, 0.0, 1.0]])
    vel = torch.tensor([[2.0, 0.0]])
    moved, v = propagate_reference(ref, vel, torch.tensor([0.5]), rel, use_velocity=True)
    assert torch.allclose(moved, torch.tensor([[6.0, 0.0, 1.0]]), atol=1e-5)
    still, _ = propagate_reference(ref, vel, torch.tensor([0.5]), rel, use_velocity=False)
    assert torch.allclose(still, torch.tensor([[5.0, 0.0, 1.0]]), atol=1e-5)
    # an ego that turned by 90 degrees sees the velocity rotated
    turned = torch.linalg.solve(pose(100.0, 50.0, math.pi / 2), then).float()
    _, v = propagate_reference(ref, vel, torch.tensor([0.5]), turned, use_velocity=True)
    assert torch.allclose(v, torch.tensor([[0.0, -2.0]]), atol=1e-5)


def push(q: MemoryQueue, scores: list[float], t_us: int, ego: torch.Tensor, tag: float,
         topk: int = 2) -> MemoryQueue:
    n = len(scores)
    embed = torch.full((1, n, 4), tag) + torch.arange(n).view(1, n, 1).float()
    return q.push(embed, torch.zeros(1, n, 3), torch.zeros(1, n, 2), torch.tensor([scores]),
                  torch.tensor([t_us]), ego[None], topk)


def test_memory_keeps_topk_newest_first_and_fixed_length() -> None:
    q = MemoryQueue.empty(1, 5, 4)
    assert q.valid.sum() == 0 and q.embed.shape == (1, 5, 4)
    q = push(q, [0.1, 0.9, 0.5], 1_000_000, pose(0, 0, 0), tag=10)
    assert q.valid.tolist() == [[True, True, False, False, False]]
    assert q.embed[0, :2, 0].tolist() == [11.0, 12.0]  # by score: query 1, then query 2
    q = push(q, [0.7, 0.2, 0.8], 1_250_000, pose(1, 0, 0), tag=20)
    assert q.embed[0, :4, 0].tolist() == [22.0, 20.0, 11.0, 12.0]  # newest frame first
    assert q.timestamp[0, :4].tolist() == [1_250_000, 1_250_000, 1_000_000, 1_000_000]
    q = push(q, [0.3, 0.4], 1_400_000, pose(2, 0, 0), tag=30)
    assert q.length == 5 and bool(q.valid.all())
    assert q.embed[0, :, 0].tolist() == [31.0, 30.0, 22.0, 20.0, 11.0]  # oldest dropped


def test_memory_candidates_reset_and_motion() -> None:
    q = MemoryQueue.empty(2, 4, 4)
    embed = torch.zeros(2, 3, 4)
    q = q.push(embed, torch.zeros(2, 3, 3), torch.zeros(2, 3, 2), torch.rand(2, 3),
               torch.tensor([0, 0]), torch.stack([pose(0, 0, 0), pose(10, 0, 0)]), topk=3,
               candidate=torch.tensor([[True, False, True], [False, False, False]]))
    assert q.valid.sum(1).tolist() == [2, 0]  # excluded queries never enter
    now = torch.stack([pose(3, 0, 0), pose(10, 0, 0)])
    dt, rel, usable = q.motion(torch.tensor([300_000, 300_000]), now, max_age_s=2.0)
    assert torch.allclose(dt[0, :2], torch.tensor([0.3, 0.3]))
    assert torch.allclose(rel[0, 0, :3, 3], torch.tensor([-3.0, 0.0, 0.0]), atol=1e-6)
    assert usable[0].tolist() == [True, True, False, False]
    _, _, old = q.motion(torch.tensor([2_500_000, 0]), now, max_age_s=2.0)
    assert not old.any()  # too old
    r = q.reset(torch.tensor([True, False]))
    assert r.valid.sum() == 0 and q.valid.sum() == 2  # immutable: the old queue is unchanged
