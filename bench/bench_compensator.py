"""Per-tick answer time of every compensator (goal: p99 < 5 ms with 200 boxes).

A synthetic stream in data time: ticks at the sweep rate (12 Hz) and detection
results at irregular 3-10 Hz intervals, interleaved by data time as a
compensator service sees them. Each result holds ~200 noisy boxes of objects
moving on circles (a few missed, a few false positives, so the Kalman tracker
also births and kills tracks), with 6 modes × 12 steps of trajectories.
`predict` (the answer to a tick) and `update` (taking a result) are timed
separately with perf_counter_ns; only the compensator's own work is measured.

    .venv/bin/python bench/bench_compensator.py [--ticks 3000] [--boxes 200] [--json]
        [--record bench/results]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from lasp.results.records import bound, write_bench_record
from lasp.shared.boxes import Boxes
from lasp.shared.classes import DETECTION_CLASSES
from lasp.shared.compensation import available_methods, make_compensator

US = 1_000_000
T_START_US = 1_533_151_603_547_590
MODES, STEPS, STEP_S = 6, 12, 0.5


class World:
    """n objects, each circling its own 20 m grid cell (so they never meet)."""

    def __init__(self, n: int, rng: np.random.Generator) -> None:
        side = int(np.ceil(np.sqrt(n)))
        cells = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n]
        self.centre = cells * 20.0
        self.radius = rng.uniform(2.0, 6.0, n)
        self.omega = rng.uniform(-1.0, 1.0, n)
        self.phase = rng.uniform(0, 2 * np.pi, n)
        self.label = rng.integers(0, len(DETECTION_CLASSES), n)
        self.n = n

    def xy(self, t: np.ndarray | float) -> np.ndarray:
        """Positions (..., n, 2) at time(s) t (seconds)."""
        a = self.phase + self.omega * np.asarray(t)[..., None]
        return self.centre + self.radius[:, None] * np.stack([np.cos(a), np.sin(a)], -1)

    def detections(self, t: float, rng: np.random.Generator) -> Boxes:
        keep = rng.random(self.n) > 0.03  # ~3% missed
        a = self.phase + self.omega * t
        xy = self.xy(t) + rng.normal(0, 0.3, (self.n, 2))
        vel = (self.radius * self.omega)[:, None] * np.stack([-np.sin(a), np.cos(a)], -1)
        vel += rng.normal(0, 0.5, vel.shape)
        yaw = a + np.sign(self.omega) * np.pi / 2
        future = self.xy(t + STEP_S * np.arange(1, STEPS + 1))  # (S, n, 2)
        traj = np.swapaxes(future, 0, 1)[:, None] + rng.normal(0, 0.5, (self.n, MODES, STEPS, 2))
        prob = rng.dirichlet(np.ones(MODES), self.n)
        n_fp = rng.integers(0, 6)  # false positives in empty space
        fp_xy = rng.uniform(-10, self.centre.max() + 10, (n_fp, 2))
        xy = np.vstack([xy[keep], fp_xy])
        m = len(xy)
        label = np.concatenate([self.label[keep], rng.integers(0, len(DETECTION_CLASSES), n_fp)])
        return Boxes(
            center=np.column_stack([xy, np.ones(m)]), size=np.tile([1.9, 4.6, 1.7], (m, 1)),
            yaw=np.concatenate([yaw[keep], rng.uniform(-np.pi, np.pi, n_fp)]),
            velocity=np.vstack([vel[keep], np.zeros((n_fp, 2))]),
            label=label.astype(np.int64), score=rng.uniform(0.2, 1.0, m),
            attribute=np.zeros(m, np.int64),
            traj=np.concatenate([traj[keep], np.repeat(fp_xy[:, None, None], STEPS, 2)
                                 .repeat(MODES, 1)]),
            traj_prob=np.vstack([prob[keep], np.full((n_fp, MODES), 1 / MODES)]),
            traj_times=STEP_S * np.arange(1, STEPS + 1),
        )


def events(ticks: int, rng: np.random.Generator) -> list[tuple[int, str]]:
    """(data time us, 'tick' | 'update') in time order; ticks at 12 Hz, updates at 3-10 Hz."""
    tick_times = T_START_US + np.round(np.arange(ticks) * US / 12).astype(np.int64)
    out = [(int(t), "tick") for t in tick_times]
    t = float(T_START_US)
    while t < tick_times[-1]:
        out.append((int(t), "update"))
        t += rng.uniform(0.1, 1 / 3) * US
    return sorted(out, key=lambda e: (e[0], e[1] == "tick"))  # an update before a same-time tick


def run(method: str, ticks: int, n_boxes: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    world = World(n_boxes, rng)
    comp = make_compensator(method)
    predict_ns: list[int] = []
    update_ns: list[int] = []
    sizes: list[int] = []
    t0 = T_START_US - US
    for t_us, kind in events(ticks, rng):
        if kind == "update":
            # the result arrives after some latency: it is for an older frame (in order)
            t0 = max(t0 + 1, t_us - int(rng.uniform(0.05, 0.3) * US))
            det = world.detections((t0 - T_START_US) / US, rng)
            start = time.perf_counter_ns()
            comp.update(det, t0)
            update_ns.append(time.perf_counter_ns() - start)
        else:
            start = time.perf_counter_ns()
            out = comp.predict(t_us)
            predict_ns.append(time.perf_counter_ns() - start)
            sizes.append(len(out))

    def stats(ns: list[int]) -> dict:
        ms = np.asarray(ns) / 1e6
        return {"n": len(ms), "p50_ms": float(np.percentile(ms, 50)),
                "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max())}

    warm = 20  # first calls pay import-time and allocator warm-up
    return {"method": method, "predict": stats(predict_ns[warm:]),
            "update": stats(update_ns[warm:]), "mean_boxes_out": float(np.mean(sizes))}


def record(results: list[dict], args: argparse.Namespace) -> None:
    """bench/results/bench_compensator.json: each method's answer p99 beside the 5 ms goal."""
    measured: dict = {"boxes": args.boxes, "ticks": args.ticks}
    target = {}
    for r in results:
        key = f"{r['method']} predict p99 (ms)"
        measured[key] = r["predict"]["p99_ms"]
        measured[f"{r['method']} update p99 (ms)"] = r["update"]["p99_ms"]
        target[key] = bound("<", 5.0, "the goal for a tick's answer, with 200 boxes")
    write_bench_record("bench_compensator", measured, target, args.record)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=3000)
    ap.add_argument("--boxes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    ap.add_argument("--record", metavar="DIR", help="also write DIR/bench_compensator.json "
                    "(bench/results: bench/README.md's table)")
    args = ap.parse_args()
    results = [run(m, args.ticks, args.boxes, args.seed) for m in available_methods()]
    if args.record:
        record(results, args)
    if args.json:
        print(json.dumps(results, indent=2))
        return
    print(f"{args.boxes} objects, {args.ticks} ticks at 12 Hz, results at 3-10 Hz, "
          f"trajectories {MODES} modes x {STEPS} steps")
    print(f"{'method':<18} {'predict p50':>11} {'p99':>8} {'max':>8}   "
          f"{'update p50':>10} {'p99':>8} {'boxes out':>9}")
    for r in results:
        p, u = r["predict"], r["update"]
        print(f"{r['method']:<18} {p['p50_ms']:>9.3f}ms {p['p99_ms']:>6.3f}ms {p['max_ms']:>6.3f}ms"
              f"   {u['p50_ms']:>8.3f}ms {u['p99_ms']:>6.3f}ms {r['mean_boxes_out']:>9.1f}")
    worst = max(r["predict"]["p99_ms"] for r in results)
    verdict = "met" if worst < 5 else "NOT met"
    print(f"goal predict p99 < 5 ms: {verdict} (worst p99 {worst:.3f} ms)")


if __name__ == "__main__":
    main()
