"""Training throughput of the LASP model: fp32 against bf16 autocast, and loss agreement.

Part 1 (speed): the same clips, steps interleaved round-robin over the settings
(so load from other processes hits all alike), each setting with its own copy of
one initial model and its own AdamW. Reported per setting: median / p90 seconds
per step, frames/s, and the ratio to plain fp32 (the layout the model had before
channels-last, "fp32-plain"), all from one run.

Part 2 (`--loss-steps N`): N steps of real training per setting from the same
initial weights on the same clips; prints the loss of each setting averaged over
windows of 50 steps and their relative difference, and plots the curves.

Target: the fastest setting trains at least 2x as fast as fp32-plain (bench/README.md).

    .venv/bin/python bench/bench_train.py --data data/train_s11 \
        --config deploy/train/lasp_small_stage4.json [--init deploy/models/lasp_small.pt] \
        [--steps 12] [--threads 2] [--settings fp32-plain fp32 bf16] [--loss-steps 300] \
        [--plot docs/bench_train_loss.png] [--json FILE] [--record bench/results]
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from dataclasses import replace
from typing import NamedTuple

import numpy as np
import torch

from lasp.results.records import bound, write_bench_record
from lasp.shared.data.reader import Dataset
from lasp.shared.model import LASPDetector
from lasp.shared.training.config import TrainConfig
from lasp.shared.training.loop import (
    clip_tensors,
    init_from_checkpoint,
    make_optimizer,
    training_step,
)
from lasp.shared.training.losses import LASPCriterion
from lasp.shared.training.recipe import RECIPE_FIELDS
from lasp.shared.training.sampling import ClipSampler, step_rng


class Setting(NamedTuple):
    """How one setting trains: forward precision, image layout, ModelConfig / RecipeConfig
    overrides (each key goes to the config that has it) and whether batch norm is frozen
    at its running statistics (TrainConfig.frozen_bn)."""

    precision: str
    channels_last: bool
    model: dict
    frozen_bn: bool = False
    compile_decoder: bool = False


SETTINGS: dict[str, Setting] = {
    "fp32-plain": Setting("fp32", False, {"traj_train_topk": 0}),
    "fp32": Setting("fp32", True, {"traj_train_topk": 0}),
    "bf16": Setting("bf16", True, {"traj_train_topk": 0}),
    # training-only knobs (the trained network is the same): trajectories for the top
    # queries only, as at inference, and one denoising group
    "fp32-traj200": Setting("fp32", True, {"traj_train_topk": 200}),
    "bf16-traj200": Setting("bf16", True, {"traj_train_topk": 200}),
    "bf16-traj200-dn1": Setting("bf16", True, {"traj_train_topk": 200, "dn_groups": 1}),
    "bf16-traj100": Setting("bf16", True, {"traj_train_topk": 100}),
    # a network change (no weights change): cross-attention over 2x2-pooled image tokens
    "bf16-traj200-pool2": Setting("bf16", True, {"traj_train_topk": 200, "token_pool": 2}),
    "bf16-traj100-pool2": Setting("bf16", True, {"traj_train_topk": 100, "token_pool": 2}),
    "fp32-pool2": Setting("fp32", True, {"traj_train_topk": 0, "token_pool": 2}),
    # + batch norm frozen at its running statistics
    "bf16-traj100-pool2-fbn": Setting("bf16", True, {"traj_train_topk": 100, "token_pool": 2},
                                      frozen_bn=True),
    "bf16-traj100-fbn": Setting("bf16", True, {"traj_train_topk": 100}, frozen_bn=True),
    "fp32-traj100-fbn": Setting("fp32", True, {"traj_train_topk": 100}, frozen_bn=True),
    # the stage-15 recipe (fp32 on CPUs without bf16 units) with one of item 8's speed-ups:
    # one denoising group instead of 3, 2x2-pooled image tokens, the decoder compiled
    "fp32-traj100-fbn-dn1": Setting("fp32", True, {"traj_train_topk": 100, "dn_groups": 1},
                                    frozen_bn=True),
    "fp32-traj100-fbn-pool2": Setting("fp32", True, {"traj_train_topk": 100, "token_pool": 2},
                                      frozen_bn=True),
    "fp32-traj100-fbn-compile": Setting("fp32", True, {"traj_train_topk": 100},
                                        frozen_bn=True, compile_decoder=True),
}


def build(cfg: TrainConfig, init: str | None, names: list[str]) -> dict[str, tuple]:
    torch.manual_seed(cfg.seed)
    base = LASPDetector(cfg.model)
    if init:
        init_from_checkpoint(base, init)
    runs = {}
    for name in names:
        setting = SETTINGS[name]
        model = copy.deepcopy(base).train()
        arch = {k: v for k, v in setting.model.items() if k not in RECIPE_FIELDS}
        model.cfg = replace(model.cfg, **arch)
        recipe = replace(cfg.recipe, **{k: v for k, v in setting.model.items()
                                        if k in RECIPE_FIELDS})
        model.backbone.channels_last = setting.channels_last
        if setting.frozen_bn:
            model.backbone.freeze_batch_norm()
        if setting.compile_decoder:
            # dynamic: the query count changes with the proposals and denoising groups
            model.decoder = torch.compile(model.decoder, dynamic=True)
        runs[name] = (model, LASPCriterion(model.cfg, recipe), make_optimizer(model, cfg),
                      setting.precision)
    return runs


def train_step(model: LASPDetector, criterion: LASPCriterion, opt: torch.optim.Optimizer,
               precision: str, frames: list, targets: list, grad_clip: float) -> float:
    """One step exactly as `lasp train` takes it; the loss."""
    losses, _, _, _ = training_step(model, criterion, opt, frames, targets, precision, grad_clip)
    return float(losses["loss"].detach())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--config", required=True, help="a training config (TrainConfig JSON/YAML)")
    ap.add_argument("--init", default=None, help="start from this checkpoint's weights")
    ap.add_argument("--steps", type=int, default=12, help="timed steps per setting")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--settings", nargs="+", default=["fp32-plain", "fp32", "bf16"],
                    choices=list(SETTINGS))
    ap.add_argument("--loss-steps", type=int, default=0)
    ap.add_argument("--plot", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--record", metavar="DIR", help="also write DIR/bench_train.json "
                    "(bench/results: bench/README.md's table)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = TrainConfig.load(args.config)
    ds = Dataset(args.data, split=cfg.split)
    sampler = ClipSampler(ds, cfg.clip_len, cfg.intervals)
    runs = build(cfg, args.init, args.settings)
    frames_per_step = cfg.clip_len * cfg.batch_size
    times: dict[str, list[float]] = {n: [] for n in runs}
    order = list(runs)
    for step in range(args.warmup + args.steps):
        frames, targets = clip_tensors(ds, sampler.batch(step_rng(cfg.seed, step),
                                                         cfg.batch_size), cfg.model)
        for name in order:
            model, criterion, opt, precision = runs[name]
            t0 = time.perf_counter()
            train_step(model, criterion, opt, precision, frames, targets, cfg.grad_clip)
            if step >= args.warmup:
                times[name].append(time.perf_counter() - t0)
        order = order[1:] + order[:1]
    base = "fp32-plain" if "fp32-plain" in times else args.settings[0]
    result: dict = {"threads": args.threads, "clip_len": cfg.clip_len, "speed": {}}
    if args.steps > 0:
        print_speed(times, base, frames_per_step, args, cfg, result)
    if args.loss_steps:
        result["loss"] = loss_agreement(cfg, args, ds, sampler)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    if args.record:
        record(result, base, args)


def record(result: dict, base: str, args: argparse.Namespace) -> None:
    """bench/results/bench_train.json: seconds per step and speed-up of each setting, the
    fastest beside the 2x target, and the last loss window's relative difference."""
    measured: dict = {"steps": args.steps, "threads": args.threads}
    target = {}
    speed = result["speed"]
    for name, r in speed.items():
        measured[f"{name} s/step p50"] = r["s_per_step_p50"]
        measured[f"{name} vs {base}"] = r["speedup"]
    if speed:
        fastest = max(speed, key=lambda n: speed[n]["speedup"])
        key = f"fastest ({fastest}) vs {base}"
        measured[key] = speed[fastest]["speedup"]
        if base == "fp32-plain":
            target[key] = bound(">=", 2.0, "the fastest setting at least 2x fp32-plain")
    windows = (result.get("loss") or {}).get("windows") or []
    if windows:
        measured[f"loss, last window, {args.settings[-1]} vs {args.settings[0]}"] = (
            windows[-1]["rel_diff"])
    write_bench_record("bench_train", measured, target or None, args.record)


def print_speed(times: dict[str, list[float]], base: str, frames_per_step: int,
                args: argparse.Namespace, cfg: TrainConfig, result: dict) -> None:
    ref = float(np.median(times[base]))
    print(f"{args.steps} interleaved steps per setting, clip of {cfg.clip_len}, "
          f"{args.threads} threads")
    print(f"{'setting':<11} {'s/step p50':>10} {'p90':>7} {'frames/s':>9} {'vs ' + base:>14}")
    for name, ts in times.items():
        med, p90 = float(np.median(ts)), float(np.percentile(ts, 90))
        result["speed"][name] = {"s_per_step_p50": med, "s_per_step_p90": p90,
                                 "frames_per_s": frames_per_step / med, "speedup": ref / med}
        print(f"{name:<11} {med:>10.3f} {p90:>7.3f} {frames_per_step / med:>9.2f} "
              f"{ref / med:>13.2f}x")


def loss_agreement(cfg: TrainConfig, args: argparse.Namespace, ds: Dataset,
                   sampler: ClipSampler) -> dict:
    names = list(args.settings)  # the first is the reference of the relative difference
    runs = build(cfg, args.init, names)
    curves: dict[str, list[float]] = {n: [] for n in runs}
    from tqdm import tqdm

    for step in tqdm(range(args.loss_steps), unit="step"):
        frames, targets = clip_tensors(ds, sampler.batch(step_rng(cfg.seed, 10_000 + step),
                                                         cfg.batch_size), cfg.model)
        for name, (model, criterion, opt, precision) in runs.items():
            torch.manual_seed(step)  # the same denoising noise for both
            curves[name].append(train_step(model, criterion, opt, precision, frames, targets,
                                           cfg.grad_clip))
    window = 50
    out: dict = {"window": window, "curves": curves, "windows": []}
    print(f"\nloss, mean over windows of {window} steps (same clips, same initial weights)")
    print(f"{'steps':<10} " + " ".join(f"{n:>8}" for n in curves) + "   rel. diff")
    for start in range(0, args.loss_steps - window + 1, window):
        means = {n: float(np.mean(c[start:start + window])) for n, c in curves.items()}
        vals = list(means.values())
        rel = (vals[-1] - vals[0]) / vals[0] if len(vals) > 1 else 0.0
        # step-to-step noise of one setting: the std of its window, as a scale for the diff
        noise = float(np.std(curves[names[0]][start:start + window]) / np.sqrt(window))
        out["windows"].append({"start": start, **means, "rel_diff": rel, "sem": noise})
        print(f"{start:>4}-{start + window:<5} " + " ".join(f"{v:>8.3f}" for v in vals)
              + f"   {rel:+.3f} (sem {noise:.3f})")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 3.5))
        for name, c in curves.items():
            k = np.ones(window) / window
            ax.plot(np.arange(window - 1, len(c)), np.convolve(c, k, "valid"), label=name)
        ax.set_xlabel("step")
        ax.set_ylabel(f"training loss (mean of {window})")
        ax.legend()
        fig.tight_layout()
        fig.savefig(args.plot, dpi=110)
    return out


if __name__ == "__main__":
    main()
