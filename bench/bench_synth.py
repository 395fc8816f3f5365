"""Speed of `lasp data synth`: one scene at the default size, with a breakdown.

    .venv/bin/python bench/bench_synth.py [--duration 20] [--workers 2] [--record bench/results]

Prints seconds per scene, frames (of six images) per second, and the time of each
stage measured in the same run (road network + ground texture, simulation, one
frame's rendering, JPEG encoding).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import cv2
import numpy as np

from lasp.results.records import write_bench_record
from lasp.shared.synth.generate import FPS, SynthConfig, generate
from lasp.shared.synth.population import populate
from lasp.shared.synth.render import ObjectModel, Renderer
from lasp.shared.synth.rig import make_rig
from lasp.shared.synth.roads import generate_network, paint_ground
from lasp.shared.synth.traffic import simulate


def stages(duration: float, width: int, height: int) -> dict[str, float]:
    rng = np.random.default_rng([0, 0])
    t = time.perf_counter()
    net = generate_network(rng)
    ground = paint_ground(rng, net)
    t_ground = time.perf_counter() - t
    t = time.perf_counter()
    sim = simulate(populate(rng, net, duration), round(duration * FPS), FPS)
    t_sim = time.perf_counter() - t
    renderer = Renderer(make_rig(width, height), ground,
                        ObjectModel.build(sim.classes, sim.style, np.zeros(len(sim.classes), bool)))
    times, enc = [], []
    for f in range(0, sim.pos.shape[1], 10):
        pose = np.eye(4)
        c, s = np.cos(sim.ego_yaw[f]), np.sin(sim.ego_yaw[f])
        pose[:2, :2] = [[c, -s], [s, c]]
        pose[:2, 3] = sim.ego_pos[f]
        center = np.concatenate([sim.pos[:, f], sim.size[:, 2:3] / 2], 1)
        t = time.perf_counter()
        images, _, _ = renderer.render(pose, center, sim.size, sim.yaw[:, f],
                                       np.random.default_rng(f), with_ids=True)
        times.append(time.perf_counter() - t)
        t = time.perf_counter()
        for img in images:
            cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        enc.append(time.perf_counter() - t)
    return {"ground_s": t_ground, "simulation_s": t_sim, "render_frame_ms": 1e3 * np.median(times),
            "jpeg_frame_ms": 1e3 * np.median(enc)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=180)
    ap.add_argument("--record", metavar="DIR", help="also write DIR/bench_synth.json "
                    "(bench/results: bench/README.md's table)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        summary = generate(SynthConfig(out=os.path.join(tmp, "w"), scenes=1, duration=args.duration,
                                       width=args.width, height=args.height, workers=args.workers),
                           progress=False)
        total = time.perf_counter() - t
    frames = round(args.duration * FPS)
    result = {"scene_seconds": round(total, 2), "frames": frames,
              "frames_per_second": round(frames / total, 1), "workers": args.workers,
              "cpus": os.cpu_count(), "size": f"{args.width}x{args.height}",
              "annotations": sum(summary["annotations_per_category"].values()),
              **{k: round(v, 3) for k, v in stages(args.duration, args.width, args.height).items()}}
    print(json.dumps(result, indent=1))
    if args.record:  # no target: how fast a world is made, with the stage that costs it
        write_bench_record("bench_synth", result, None, args.record)


if __name__ == "__main__":
    main()
