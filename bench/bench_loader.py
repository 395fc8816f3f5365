"""Training steps per second with the data loader's workers against decoding in the
training process (shared/training/loader.py).

Each setting is a real `train()` run of the same config on the same data (same steps,
same seed: the batches are identical, tests/test_training_loader.py); the settings run
in turn, `--repeats` times round-robin, so load from other processes hits them alike.
Reported: the median seconds per step of each run's steps after the first (the first
pays the workers' start), steps/s, and the ratio to workers 0. Alongside, the loader
alone (`--data-only`): orders decoded per second, no model.

    .venv/bin/python bench/bench_loader.py --data data/train_s11 \
        --config deploy/train/lasp_small_stage15b.json [--steps 12] [--workers 0 2] \
        [--threads 1] [--repeats 2]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from lasp.shared.data.reader import Dataset
from lasp.shared.training.config import TrainConfig
from lasp.shared.training.distributed import DistContext
from lasp.shared.training.loader import StepOrders, StepTensors, step_loader
from lasp.shared.training.loop import train
from lasp.shared.training.sampling import ClipSampler
from lasp.shared.training.streaming import StreamSampler


def train_seconds(cfg: TrainConfig, data: str, workers: int) -> list[float]:
    """Seconds of each step of a fresh run with `workers` loader workers."""
    with tempfile.TemporaryDirectory() as out:
        train(replace(cfg, workers=workers), data, out, progress=False)
        log = (Path(out) / "train_log.jsonl").read_text().splitlines()
        return [json.loads(ln)["seconds"] for ln in log]


def loader_seconds(cfg: TrainConfig, data: str, workers: int) -> list[float]:
    """Seconds between consecutive batches of the loader alone (no model)."""
    ds = Dataset(data, split=cfg.split)
    sampler = (StreamSampler(ds, cfg.intervals, cfg.batch_size, cfg.segments_per_scene)
               if cfg.stream else ClipSampler(ds, cfg.clip_len, cfg.intervals))
    orders = StepOrders(ds, sampler, cfg.seed, cfg.batch_size, cfg.clip_len,
                        DistContext().shard(cfg.batch_size), 0, cfg.steps)
    loader = step_loader(orders, StepTensors(ds, cfg.model, cfg.recipe), workers, cfg.prefetch)
    stamps = [time.perf_counter()]
    for _ in loader:
        stamps.append(time.perf_counter())
    return list(np.diff(stamps))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--config", required=True)
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 2])
    ap.add_argument("--threads", type=int, default=1, help="the training process's threads")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--data-only", action="store_true", help="the loader alone, no model")
    args = ap.parse_args()
    cfg = replace(TrainConfig.load(args.config), steps=args.steps, threads=args.threads,
                  checkpoint_every=10**9, time_budget_s=0.0)
    measure = loader_seconds if args.data_only else train_seconds
    runs: dict[int, list[float]] = {w: [] for w in args.workers}
    for _ in range(args.repeats):
        for w in args.workers:
            runs[w] += measure(cfg, args.data, w)[1:]  # the first pays the workers' start
    base = float(np.median(runs[args.workers[0]]))
    what = "loader alone" if args.data_only else "training step"
    print(f"{what}, {args.config}, {args.steps} steps x {args.repeats}, "
          f"threads {args.threads}")
    print("| workers | median s/step | steps/s | vs workers "
          f"{args.workers[0]} |\n|---|---|---|---|")
    for w, secs in runs.items():
        med = float(np.median(secs))
        print(f"| {w} | {med:.3f} | {1 / med:.2f} | {base / med:.2f}x |")


if __name__ == "__main__":
    main()
