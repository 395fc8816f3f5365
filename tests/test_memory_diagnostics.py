"""The memory diagnostics (`lasp eval --ablate`, `--diagnose`) do what they say: masked
groups give no box and change what they should, the group attribution counts boxes by
where their query came from, and the anchor check measures displacement against the
ground truth."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers.world import make_world

from lasp.shared.data.reader import Dataset
from lasp.shared.geometry import invert_pose
from lasp.shared.model import LASPDetector, make_batch, tiny_config
from lasp.shared.model.decode import ranked_queries
from lasp.shared.model.memory import MemoryQueue
from lasp.shared.training.diagnostics import (
    anchor_errors,
    format_diagnostics,
    memory_diagnostics,
    query_groups,
)
from lasp.shared.training.evaluate import IntervalSpec


@pytest.fixture(scope="module")
def ds(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    root = make_world(tmp_path_factory.mktemp("diag_world"), scenes=1, duration=2.0,
                      width=160, height=90, split_val=0.0)
    return Dataset(root)


@pytest.fixture(scope="module")
def model() -> LASPDetector:
    torch.manual_seed(0)
    return LASPDetector(tiny_config(num_proposals=6)).eval()


def _stream(model: LASPDetector, frames: list, ablate: frozenset = frozenset(),
            carry: bool = True) -> list:
    model.ablate = ablate
    memory, outs = None, []
    try:
        for f in frames:
            out, memory = model.step(make_batch([f], model.cfg), memory if carry else None)
            outs.append(out)
    finally:
        model.ablate = frozenset()
    return outs


def _groups(model: LASPDetector, outs: list) -> set[int]:
    return {int(g) for o in outs for g in query_groups(model, ranked_queries(o))}


def test_each_masked_group_gives_no_box_and_the_rest_still_do(ds: Dataset,
                                                             model: LASPDetector) -> None:
    frames = ds.scenes[0].frames[:12:3]
    assert _groups(model, _stream(model, frames)) == {0, 1, 2}
    assert 1 not in _groups(model, _stream(model, frames, frozenset({"proposals"})))
    assert 2 not in _groups(model, _stream(model, frames, frozenset({"propagated"})))
    assert _groups(model, _stream(model, frames, frozenset({"temporal-keys"}))) == {0, 1, 2}


def test_masking_every_use_of_the_memory_is_every_frame_alone(ds: Dataset,
                                                              model: LASPDetector) -> None:
    frames = ds.scenes[0].frames[:12:3]
    alone = _stream(model, frames, carry=False)
    masked = _stream(model, frames, frozenset({"propagated", "temporal-keys"}))
    keys_only = _stream(model, frames, frozenset({"propagated"}))
    n = model.cfg.num_current  # the current queries: the only ones either run decodes

    def current(out) -> torch.Tensor:
        return out.code[-1, 0, :n]

    for a, m in zip(alone, masked, strict=True):
        assert torch.allclose(current(a), current(m), atol=1e-5)
    # the older entries as keys alone still change what the current queries say
    assert not torch.allclose(current(alone[-1]), current(keys_only[-1]), atol=1e-4)


def _moving_object(ds: Dataset) -> tuple:
    frames = ds.scenes[0].frames
    a, b = frames[4], frames[10]
    ga, gb = ds.ground_truth(a), ds.ground_truth(b)
    speed = np.linalg.norm(ga.boxes.velocity, axis=1)
    for k in np.argsort(-speed):
        inst = ga.instance[k]
        if inst in gb.instance and speed[k] > 1.0:
            return a, b, ga, gb, int(k)
    pytest.skip("the world has no moving object seen in both frames")


def _entry_memory(model: LASPDetector, frame, gt, k: int, velocity_scale: float) -> MemoryQueue:
    """One confident propagated entry on GT object k of `frame`, with its velocity scaled."""
    cfg = model.cfg
    inv = invert_pose(frame.ego_to_global)
    centre = inv[:3, :3] @ gt.boxes.center[k] + inv[:3, 3]
    vel = (inv[:3, :3] @ np.r_[gt.boxes.velocity[k], 0.0])[:2] * velocity_scale
    mem = MemoryQueue.empty(1, cfg.memory_len, cfg.embed_dims)
    ref, v, valid = mem.ref.clone(), mem.velocity.clone(), mem.valid.clone()
    ref[0, 0] = torch.tensor(centre, dtype=torch.float32)
    v[0, 0] = torch.tensor(vel, dtype=torch.float32)
    valid[0, 0] = True
    score = mem.score.clone()
    score[0, 0] = 0.9
    stamps = mem.timestamp.clone()
    stamps[0, 0] = frame.timestamp
    pose = mem.ego_pose.clone()
    pose[0, 0] = torch.from_numpy(np.asarray(frame.ego_to_global, np.float64))
    return MemoryQueue(mem.embed, ref, v, score, stamps, pose, valid)


def test_the_anchor_check_measures_displacement_against_the_ground_truth(
        ds: Dataset, model: LASPDetector) -> None:
    a, b, ga, gb, k = _moving_object(ds)
    past = {a.timestamp: ga}
    true_velocity = anchor_errors(model, _entry_memory(model, a, ga, k, 1.0), b.timestamp,
                                  b.ego_to_global, past, gb, 0.3, 2.0)
    standing = anchor_errors(model, _entry_memory(model, a, ga, k, 0.0), b.timestamp,
                             b.ego_to_global, past, gb, 0.3, 2.0)
    assert len(true_velocity) == len(standing) == 1
    speed, true_m, err, cover = true_velocity[0]
    assert speed > 1.0
    assert true_m > 0.4  # 0.5 s at more than 1 m/s
    assert err < 0.35 * true_m and cover == pytest.approx(true_m, rel=0.35)
    _, true_s, err_s, cover_s = standing[0]
    assert true_s == pytest.approx(true_m) and err_s == pytest.approx(true_m, rel=1e-6)
    assert cover_s == pytest.approx(0.0, abs=1e-6)


def test_the_report_counts_every_box_in_one_group(ds: Dataset, model: LASPDetector) -> None:
    report = memory_diagnostics(model, Dataset(ds.root), IntervalSpec.parse("250"),
                                score_floor=0.0)
    boxes = sum(g["boxes"] for g in report["groups"].values())
    assert boxes == report["frames"] * model.cfg.traj_topk  # every decoded box, once
    text = format_diagnostics(report)
    assert "propagated" in text and "3-8 m/s" in text


def test_proposals_are_suppressed_by_propagated_queries_unless_those_are_masked(
        ds: Dataset) -> None:
    torch.manual_seed(0)
    cfg = tiny_config(num_proposals=6, proposal_suppress_m=500.0, proposal_suppress_score=0.0)
    model = LASPDetector(cfg).eval()
    frames = ds.scenes[0].frames[:6:3]
    proposals = slice(cfg.num_queries, cfg.num_current)
    first, second = _stream(model, frames)
    assert first.query_valid[0, proposals].all()  # no memory yet: nothing owns an object
    assert not second.query_valid[0, proposals].any()  # every proposal within 500 m of one
    _, masked = _stream(model, frames, frozenset({"propagated"}))
    assert masked.query_valid[0, proposals].all()
