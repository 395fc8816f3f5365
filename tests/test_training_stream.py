"""Streaming training and the memory's time: the segment sampler, memory carried within a
segment and reset at its start, exact resume, the age embedding, empty slots, visible-only
targets and proposal suppression."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers.world import make_world

from lasp.shared.data.reader import Dataset
from lasp.shared.model import LASPDetector, frame_targets, make_batch, tiny_config
from lasp.shared.model.detector import suppressed_proposals
from lasp.shared.model.memory import MemoryQueue
from lasp.shared.training import IntervalConfig, TrainConfig, tiny_recipe
from lasp.shared.training.sampling import step_rng
from lasp.shared.training.streaming import StreamSampler, split_segments


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_world(tmp_path_factory.mktemp("stream_world"), scenes=2, duration=2.0,
                      width=160, height=90, split_val=0.0)


INTERVALS = IntervalConfig(latency_ms=180.0, sigma=0.3, max_gap=3)


def test_segments_cut_each_scene_into_contiguous_parts() -> None:
    segs = split_segments([24, 5, 1], per_scene=6)
    by_scene = {s: [(g.start, g.end) for g in segs if g.scene == s] for s in (0, 1, 2)}
    assert len(by_scene[0]) == 6 and by_scene[0][0][0] == 0 and by_scene[0][-1][1] == 24
    assert all(a[1] == b[0] for a, b in zip(by_scene[0], by_scene[0][1:], strict=False))
    assert len(by_scene[1]) == 2 and by_scene[1][-1][1] == 5  # too short for 6 parts of 2
    assert by_scene[2] == [(0, 1)]


def test_each_item_walks_its_segment_forward_and_resets_when_it_leaves(root: Path) -> None:
    ds = Dataset(root, split="train")
    sampler = StreamSampler(ds, INTERVALS, batch_size=2, segments_per_scene=3)
    seen_resets = 0
    prev: list = [None, None]
    for step in range(40):
        w = sampler.window(step_rng(0, step), 1)
        for b in range(2):
            f, reset = w.frames[0][b], w.reset[0][b]
            seg = sampler.segments[sampler.cursors[b][0]]
            assert seg.start <= f.index < seg.end
            if prev[b] is None:
                assert reset  # an item's first frame starts a segment
            elif not reset:
                assert f.scene_token == prev[b].scene_token
                assert 1 <= f.index - prev[b].index <= INTERVALS.max_gap
            seen_resets += reset
            prev[b] = f
    assert 4 <= seen_resets < 80  # segments of 8 sweeps: a reset every few frames


def test_memory_is_carried_within_a_segment_and_reset_at_its_start(root: Path) -> None:
    ds = Dataset(root, split="train")
    cfg = tiny_config()
    torch.manual_seed(0)
    model = LASPDetector(cfg).eval()
    sampler = StreamSampler(ds, INTERVALS, batch_size=2, segments_per_scene=3)
    memory = None
    checked = {True: 0, False: 0}
    for step in range(10):
        w = sampler.window(step_rng(1, step), 1)
        batch = make_batch(w.frames[0], cfg, reset=w.reset[0])
        out, memory = model.step(batch, memory)
        propagated = out.query_valid[:, cfg.num_current:].any(1)
        for b in range(2):
            reset = w.reset[0][b]
            assert bool(propagated[b]) is not reset  # memory used unless the segment starts
            checked[reset] += 1
    assert checked[True] and checked[False]


def _stream_config(steps: int) -> TrainConfig:
    return TrainConfig(model=tiny_config(traj_step_s=0.25, age_embedding=True),
                       recipe=tiny_recipe(visible_targets=True, detach_memory=False),
                       stream=True, segments_per_scene=3, clip_len=2, batch_size=2,
                       intervals=INTERVALS, steps=steps, checkpoint_every=1, warmup_steps=1,
                       seed=7, threads=2)


def _log(out: Path) -> list[dict]:
    return [json.loads(ln) for ln in (out / "train_log.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_a_resumed_streaming_run_walks_the_frames_of_an_unbroken_one(root: Path,
                                                                      tmp_path: Path) -> None:
    from lasp.shared.training.loop import train

    train(_stream_config(4), root, tmp_path / "straight", progress=False)
    train(_stream_config(4), root, tmp_path / "broken", progress=False, until=2)
    train(_stream_config(4), root, tmp_path / "broken", progress=False, resume=True)
    straight, broken = _log(tmp_path / "straight"), _log(tmp_path / "broken")
    assert [r["step"] for r in broken] == [1, 2, 3, 4]
    for a, b in zip(straight, broken, strict=True):
        assert a["frames"] == b["frames"] and a["reset"] == b["reset"]
        assert a["loss"] == pytest.approx(b["loss"], rel=1e-4)  # the memory came back too
    assert any(any(row) for r in straight for row in r["reset"])
    # a clip run's checkpoint cannot continue a stream
    clip_run = replace(_stream_config(4), stream=False)
    train(replace(clip_run, steps=1), root, tmp_path / "clips", progress=False)
    from lasp.shared.training.config import TrainConfigError

    with pytest.raises(TrainConfigError, match="stream state"):
        train(replace(_stream_config(2)), root, tmp_path / "clips", progress=False, resume=True)


def _memory_with_ages(cfg, age_s: float, now_us: int, pose: torch.Tensor) -> MemoryQueue:
    """8 valid entries of age `age_s`, standing still, at the current pose; the rest empty."""
    m, n = 8, cfg.memory_len
    gen = torch.Generator().manual_seed(3)
    valid = torch.arange(n)[None] < m
    return MemoryQueue(
        embed=torch.randn(1, n, cfg.embed_dims, generator=gen),
        ref=torch.rand(1, n, 3, generator=gen) * 20 - 10, velocity=torch.zeros(1, n, 2),
        score=torch.full((1, n), 0.9), ego_pose=pose[:, None].expand(1, n, 4, 4).clone(),
        timestamp=torch.full((1, n), now_us - int(age_s * 1e6), dtype=torch.int64),
        valid=valid)


def test_the_age_embedding_changes_the_output_when_only_the_age_changes(root: Path) -> None:
    ds = Dataset(root, split="train")
    frame = ds.scenes[0].frames[10]
    now = frame.timestamp
    outs = {}
    for age_embedding in (False, True):
        cfg = tiny_config(temporal="none", age_embedding=age_embedding)  # no other use of Δt
        torch.manual_seed(0)
        model = LASPDetector(cfg).eval()
        if model.age is not None:  # trained away from its zero start
            torch.nn.init.normal_(model.age.mlp[-1].weight, std=0.5)
        batch = make_batch([frame], cfg)
        young, old = (_memory_with_ages(cfg, age, now, batch.ego_to_global) for age in (0.2, 1.2))
        a, _ = model.step(batch, young)
        b, _ = model.step(batch, old)
        outs[age_embedding] = float((a.code[-1] - b.code[-1]).abs().max())
    assert outs[False] < 1e-5  # without it, the age reaches nothing here...
    assert outs[True] > 1e-3  # ...with it, the same entries older give another answer


def test_empty_slots_have_zero_age_and_the_identity_transform() -> None:
    mem = MemoryQueue.empty(1, 4, 8)
    now_pose = torch.eye(4, dtype=torch.float64)[None].clone()
    now_pose[0, :3, 3] = torch.tensor([1000.0, -2000.0, 0.0])
    dt, rel, usable = mem.motion(torch.tensor([1_700_000_000_000_000]), now_pose, 2.0)
    assert not usable.any()
    assert torch.all(dt == 0)
    assert torch.allclose(rel, torch.eye(4).expand_as(rel))


def test_visible_targets_drop_the_boxes_the_scorer_drops(root: Path) -> None:
    ds = Dataset(root, split="train")
    cfg = tiny_config()
    removed = kept = 0
    for frame in ds.scenes[0].frames[::4]:
        gt = ds.ground_truth(frame)
        every = frame_targets(ds, frame, cfg)
        seen = frame_targets(ds, frame, cfg, visible_only=True)
        in_range = len(every)
        assert len(seen) <= in_range
        # the visible subset is the in-range boxes with points: same rule as the scorer
        lo, hi = np.array(cfg.pc_range[:3]), np.array(cfg.pc_range[3:])
        from lasp.shared.geometry import invert_pose

        inv = invert_pose(frame.ego_to_global)
        centre = gt.boxes.center @ inv[:3, :3].T + inv[:3, 3]
        inside = np.all((centre >= lo) & (centre <= hi), 1)
        assert len(seen) == int((inside & (gt.num_pts != 0)).sum())
        removed += in_range - len(seen)
        kept += len(seen)
    assert removed > 0 and kept > 0  # the world annotates unseen objects, and seen ones


def test_a_proposal_beside_a_confident_propagated_anchor_is_suppressed() -> None:
    pc = (-50.0, -50.0, -5.0, 50.0, 50.0, 3.0)

    def norm(x: float, y: float) -> list[float]:
        return [(x + 50) / 100, (y + 50) / 100, 0.5]

    proposals = torch.tensor([[norm(10, 0), norm(30, 0), norm(-20, 5)]])
    anchors = torch.tensor([[[10.5, 0.4, 0.0], [-20.0, 5.0, 0.0]]])
    owner = torch.tensor([[True, False]])  # the second anchor scored too low to own
    got = suppressed_proposals(proposals, anchors, owner, pc, radius_m=2.0)
    assert got.tolist() == [[True, False, False]]
