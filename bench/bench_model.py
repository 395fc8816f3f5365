"""Per-frame CPU latency of the LASP model with `ode`, `mln` and `none` temporal alignment.

The three models share one config but the `temporal` field and run on the same
synthetic inputs (6 cameras, random pixels: latency does not depend on content)
with a full memory queue and irregular frame intervals. Steps are interleaved
round-robin (ode, mln, none, then rotated) so load from other processes hits all
three alike; each step (`model.step`: inference, no autograd) is timed with
perf_counter_ns. Reported: median / p90 ms, FPS and the ratio ode / mln (target
within 10 %).

    .venv/bin/python bench/bench_model.py [--frames 60] [--threads 2] [--height 180]
        [--width 320] [--config FILE] [--json] [--record bench/results]
    # the shipped model's config (with dense proposals):
    .venv/bin/python bench/bench_model.py --config deploy/train/lasp_small_stage2.json
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np
import torch

from lasp.results.records import bound, write_bench_record
from lasp.shared.model import FrameBatch, LASPDetector, ModelConfig
from lasp.shared.training import TrainConfig, split_config

MODES = ("ode", "mln", "none")


def synthetic_batch(cfg: ModelConfig, t_us: int, ego_x: float, rng: np.random.Generator
                    ) -> FrameBatch:
    n, h, w = cfg.num_cameras, cfg.image_height, cfg.image_width
    k = torch.tensor([[w * 0.8, 0.0, w / 2], [0.0, w * 0.8, h / 2], [0.0, 0.0, 1.0]])
    ext = torch.zeros(n, 4, 4)
    for i in range(n):  # cameras around the ego, z forward
        yaw = 2 * np.pi * i / n
        fwd = torch.tensor([np.cos(yaw), np.sin(yaw), 0.0])
        right = torch.tensor([np.sin(yaw), -np.cos(yaw), 0.0])
        ext[i, :3, :3] = torch.stack([right, torch.tensor([0.0, 0.0, -1.0]), fwd], 1)
        ext[i, :3, 3] = torch.tensor([1.0, 0.0, 1.5]) + fwd * 0.5
        ext[i, 3, 3] = 1.0
    ego = torch.eye(4, dtype=torch.float64)
    ego[0, 3] = ego_x
    images = torch.from_numpy(rng.integers(0, 255, (1, n, 3, h, w), dtype=np.uint8))
    return FrameBatch(images, k.expand(1, n, 3, 3), ext[None], ego[None],
                      torch.tensor([t_us]), torch.tensor([False]))


def run(cfg: ModelConfig, frames: int, warmup: int, seed: int) -> dict:
    models = {}
    for mode in MODES:
        torch.manual_seed(seed)
        models[mode] = LASPDetector(replace(cfg, temporal=mode)).eval()
    rng = np.random.default_rng(seed)
    memory = dict.fromkeys(MODES)
    times: dict[str, list[float]] = {m: [] for m in MODES}
    t_us, x = 1_700_000_000_000_000, 0.0
    for i in range(warmup + frames):
        dt = rng.uniform(0.05, 0.3)  # irregular intervals, as a busy detector sees frames
        t_us += int(dt * 1e6)
        x += 8.0 * dt
        batch = synthetic_batch(cfg, t_us, x, rng)
        order = MODES[i % 3:] + MODES[: i % 3]
        for mode in order:
            start = time.perf_counter_ns()
            _, memory[mode] = models[mode].step(batch, memory[mode])
            elapsed = (time.perf_counter_ns() - start) / 1e6
            if i >= warmup:
                times[mode].append(elapsed)
    out: dict = {"frames": frames, "threads": torch.get_num_threads(),
                 "image": [cfg.image_height, cfg.image_width], "cameras": cfg.num_cameras}
    for mode in MODES:
        a = np.array(times[mode])
        out[mode] = {
            "params": sum(p.numel() for p in models[mode].parameters()),
            "median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)),
            "mean_ms": float(a.mean()), "fps": float(1000.0 / np.median(a)),
        }
    out["ratio_ode_mln"] = out["ode"]["median_ms"] / out["mln"]["median_ms"]
    out["ratio_ode_none"] = out["ode"]["median_ms"] / out["none"]["median_ms"]
    # paired per-frame ratios: the same frame, the same moment's machine load
    paired = np.array(times["ode"]) / np.array(times["mln"])
    out["paired_ratio_ode_mln_median"] = float(np.median(paired))
    return out


def record(res: dict, out_dir: str) -> None:
    """bench/results/bench_model.json: the per-frame medians and ode / mln beside its bound."""
    measured = {"frames": res["frames"], "threads": res["threads"],
                "image": f"{res['image'][1]}x{res['image'][0]}", "cameras": res["cameras"],
                "parameters": res["ode"]["params"],
                **{f"{mode} median (ms)": res[mode]["median_ms"] for mode in MODES},
                "ode / mln median": res["ratio_ode_mln"],
                "ode / mln paired per frame": res["paired_ratio_ode_mln_median"],
                "ode / none median": res["ratio_ode_none"]}
    target = {"ode / mln median": bound("<=", 1.10, "ode within 10 % of mln")}
    write_bench_record("bench_model", measured, target, out_dir)


def load_model_config(path: str) -> ModelConfig:
    """A ModelConfig JSON (flat or not), or the `model` of a training config
    (deploy/train/*.json, its `extends` resolved)."""
    with open(path) as f:
        doc = json.load(f)
    if "model" in doc or "extends" in doc:
        return TrainConfig.load(path).model
    return split_config(doc)[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--height", type=int, default=None)
    ap.add_argument("--width", type=int, default=None)
    ap.add_argument("--config", default=None,
                    help="ModelConfig or training config JSON (default: ModelConfig())")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--record", metavar="DIR",
                    help="also write DIR/bench_model.json (bench/results: bench/README.md's table)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = load_model_config(args.config) if args.config else ModelConfig()
    if args.height:
        cfg = replace(cfg, image_height=args.height)
    if args.width:
        cfg = replace(cfg, image_width=args.width)
    res = run(cfg, args.frames, args.warmup, args.seed)
    if args.record:
        record(res, args.record)
    if args.json:
        print(json.dumps(res, indent=1))
        return
    print(f"LASP per-frame CPU latency, {res['cameras']} cameras at {cfg.image_width}x"
          f"{cfg.image_height}, {res['threads']} threads, {res['frames']} frames each")
    print(f"{'temporal':<9}{'params':>10}{'median ms':>11}{'p90 ms':>9}{'FPS':>7}")
    for mode in MODES:
        r = res[mode]
        print(f"{mode:<9}{r['params']:>10,}{r['median_ms']:>11.1f}{r['p90_ms']:>9.1f}"
              f"{r['fps']:>7.1f}")
    print(f"ode / mln = {res['ratio_ode_mln']:.3f} (paired per frame "
          f"{res['paired_ratio_ode_mln_median']:.3f}; target <= 1.10), "
          f"ode / none = {res['ratio_ode_none']:.3f}")


if __name__ == "__main__":
    main()
