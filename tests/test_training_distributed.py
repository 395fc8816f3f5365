"""Data-parallel training (`lasp train` under torchrun, gloo on the CPU): a split batch
trains as the whole one, the ranks draw distinct items, every parameter takes part in
every step, and a stopped run resumes exactly (every rank's RNG, the sampler and the
carried memory)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from helpers.world import make_world

from lasp.shared.data.reader import Dataset
from lasp.shared.model import LASPDetector, load_checkpoint
from lasp.shared.training import TrainConfig
from lasp.shared.training.denoising import forward_clip
from lasp.shared.training.distributed import DistContext, item_seeds
from lasp.shared.training.loop import clip_tensors
from lasp.shared.training.losses import LASPCriterion
from lasp.shared.training.sampling import ClipSampler, step_rng
from lasp.shared.training.streaming import StreamSampler

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "deploy" / "train" / "smoke.json"
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two 2-second scenes at 160x90, all of them for training (`lasp data synth`'s
    generator, as the other training tests)."""
    return make_world(tmp_path_factory.mktemp("ddp_world"), scenes=2, duration=2.0,
                      width=160, height=90, split_val=0.0)


def torchrun(*args: str, nproc: int = 2, timeout: float = 240) -> subprocess.CompletedProcess:
    """`torchrun --standalone --nproc_per_node N --no-python lasp train ARGS` (2 threads
    in all: one per rank)."""
    env = os.environ | {"PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}",
                        "OMP_NUM_THREADS": "1"}
    cmd = [str(BIN / "torchrun"), "--standalone", "--nproc_per_node", str(nproc),
           "--no-python", "lasp", "train", *args, "--no-progress"]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)


def weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


def assert_same_weights(a: Path, b: Path, atol: float) -> None:
    wa, wb = weights(a), weights(b)
    assert wa.keys() == wb.keys()
    worst = max(float((wa[k].double() - wb[k].double()).abs().max()) for k in wa
                if wa[k].is_floating_point())
    assert worst <= atol, worst


def log_lines(out: Path) -> list[dict]:
    return [json.loads(ln) for ln in (out / "train_log.jsonl").read_text().splitlines()]


# -- without processes

def test_each_rank_takes_a_distinct_equal_share_of_the_batch() -> None:
    shares = [DistContext(rank=r, world_size=4).shard(8) for r in range(4)]
    assert [(s.start, s.stop) for s in shares] == [(0, 2), (2, 4), (4, 6), (6, 8)]
    with pytest.raises(ValueError, match="multiple of the number of processes"):
        DistContext(rank=0, world_size=3).shard(8)
    assert DistContext().shard(5) == slice(0, 5)


def test_the_streaming_sampler_shards_its_cursors_by_rank(world: Path) -> None:
    """Rank r walks items r*B/W.. of the whole batch's cursors: the ranks' windows are
    distinct items whose union is the one-process window, step after step."""
    ds = Dataset(world, split="train")
    cfg = TrainConfig.load(SMOKE)
    whole = StreamSampler(ds, cfg.intervals, 4, segments_per_scene=3)
    ranks = [StreamSampler(ds, cfg.intervals, 4, segments_per_scene=3) for _ in range(2)]
    for step in range(12):
        ref = whole.window(step_rng(0, step), 2)
        parts = [s.window(step_rng(0, step), 2, DistContext(rank=r, world_size=2).shard(4))
                 for r, s in enumerate(ranks)]
        for t in range(2):
            assert [(f.scene_token, f.index) for p in parts for f in p.frames[t]] == \
                [(f.scene_token, f.index) for f in ref.frames[t]]
            assert [x for p in parts for x in p.reset[t]] == ref.reset[t]
    assert ranks[0].state_dict() == ranks[1].state_dict() == whole.state_dict()


def test_item_seeds_depend_on_the_item_not_on_the_split() -> None:
    whole = item_seeds(3, 7, 2, range(0, 4))
    halves = [item_seeds(3, 7, 2, range(0, 2)), item_seeds(3, 7, 2, range(2, 4))]
    assert [a + b for a, b in zip(*halves, strict=True)] == whole
    assert len({s for row in whole for s in row}) == 8  # every frame and item its own


def test_every_parameter_has_a_gradient_even_without_any_box(world: Path) -> None:
    """DDP's check that every gradient arrived stays on (no find_unused_parameters): a
    frame with no box at all (possible on one rank's share) still reaches every parameter,
    with the true, zero gradient of the terms it cannot supervise."""
    cfg = TrainConfig.load(SMOKE)
    ds = Dataset(world, split="train")
    clips = ClipSampler(ds, 2, cfg.intervals).batch(step_rng(0, 0), 1)
    frames, targets = clip_tensors(ds, clips, cfg.model, cfg.recipe)
    empty = [[replace(t, **{f: getattr(t, f)[:0] for f in t.__dataclass_fields__})
              for t in row] for row in targets]
    torch.manual_seed(0)
    model = LASPDetector(cfg.model).train()
    outputs, _ = forward_clip(model, frames, empty, cfg.recipe)  # frame 0: empty memory
    LASPCriterion(cfg.model, cfg.recipe).clip(outputs, empty)["loss"].backward()
    unused = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
    assert unused == []


# -- under torchrun

@pytest.fixture(scope="module")
def unbroken(world: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ddp_unbroken")
    r = torchrun("--config", str(SMOKE), "--data", str(world), "--out", str(out),
                 "--steps", "2")
    assert r.returncode == 0, r.stderr[-3000:]
    return out


@pytest.mark.slow
def test_torchrun_trains_two_ranks_and_rank_0_writes_the_model_and_log(unbroken: Path
                                                                        ) -> None:
    assert (unbroken / "model.pt").is_file() and (unbroken / "checkpoint_last.pt").is_file()
    lines = log_lines(unbroken)
    assert [ln["step"] for ln in lines] == [1, 2]  # one log, rank 0's, one line a step
    assert all(ln["world_size"] == 2 for ln in lines)
    assert len(lines[0]["frames"][0]) == 2  # the whole batch's items
    _, extra = load_checkpoint(unbroken / "checkpoint_last.pt")
    assert extra["world_size"] == 2 and len(extra["rng"]) == 2
    # the ranks' torch generators differ (seeded per rank after the identical build)
    assert not torch.equal(extra["rng"][0]["cpu"], extra["rng"][1]["cpu"])
    assert extra["memory"]["embed"].shape[0] == 2  # both ranks' carried memory


@pytest.mark.slow
def test_a_stopped_torchrun_run_resumes_to_the_weights_of_an_unbroken_one(
        world: Path, unbroken: Path, tmp_path: Path) -> None:
    out = tmp_path / "stopped"
    args = ("--data", str(world), "--out", str(out))
    r = torchrun("--config", str(SMOKE), *args, "--steps", "2", "--until", "1")
    assert r.returncode == 0, r.stderr[-3000:]
    r = torchrun(*args, "--resume")
    assert r.returncode == 0, r.stderr[-3000:]
    assert [ln["step"] for ln in log_lines(out)] == [1, 2]
    assert log_lines(out)[1]["frames"] == log_lines(unbroken)[1]["frames"]
    assert_same_weights(out / "checkpoint_last.pt", unbroken / "checkpoint_last.pt", 0.0)


@pytest.mark.slow
def test_two_processes_with_half_a_batch_each_train_as_one_with_the_whole_batch(
        world: Path, tmp_path: Path) -> None:
    """2 steps of two gloo ranks of one item each = 2 steps of one process with both
    items, to 1e-5 (the loss normalisers are the whole batch's, the gradients averaged).

    What no split can reproduce is switched off, each for its reason: batch norm is
    frozen (without SyncBatchNorm each rank normalises by its own items' statistics, as
    DDP does); the denoising noise is drawn per item (per_item_noise); every query gets a
    trajectory (a top-k of near-equal scores flips on float rounding); AdamW's eps is
    1e-6 (a gradient that is zero in exact arithmetic, an attention key's bias, is
    rounding noise that eps 1e-8 turns into steps of lr)."""
    cfg_file = tmp_path / "split.json"
    cfg_file.write_text(json.dumps({"extends": str(SMOKE), "frozen_bn": True,
                                    "per_item_noise": True, "adam_eps": 1e-6,
                                    "recipe": {"traj_train_topk": 0}}))
    two = tmp_path / "two"
    r = torchrun("--config", str(cfg_file), "--data", str(world), "--out", str(two))
    assert r.returncode == 0, r.stderr[-3000:]
    one = tmp_path / "one"
    from lasp.shared.training.loop import train

    train(replace(TrainConfig.load(cfg_file), threads=2), world, one, progress=False)
    assert_same_weights(two / "checkpoint_last.pt", one / "checkpoint_last.pt", 1e-5)
    for a, b in zip(log_lines(two), log_lines(one), strict=True):  # all-reduced metrics
        assert a["loss"] == pytest.approx(b["loss"], rel=1e-5)
        assert a["frames"] == b["frames"]
