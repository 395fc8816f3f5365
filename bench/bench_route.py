"""What the router hop and a 12 Hz cadence cost: tick latency, sender to receiver process.

    .venv/bin/python bench/bench_route.py [--seconds 8] [--hz 12] \
        [--message tick|detections] [--boxes 150] [--receivers 1 6] [--record bench/results]

The benchmark's services are Zenoh clients of one router (docker-compose.yml), so
every frame and detection crosses two links. This sends ticks (the smallest
message) at --hz from one process to another, first through a `lasp serve router`
(both in client mode, as the topology runs), then over a direct peer link, and
prints the receive delay (send wall time to the receiver's callback) of each. On
an otherwise idle host it is the floor under the report's frame and detection
transport figures: what remains above it in a `./dev bench` run is contention
with the other services for the two cores. `--message detections` sends a Detections
of `--boxes` boxes with 6-mode trajectories instead (the LASP model's answers are ~50 KB),
and `--receivers 1 6` repeats each route with that many receiving processes (the
benchmark had five subscribers of detections when the figures were recorded, four
compensators and the scorer; it now has six, with kalman (held); six is also five plus one
more, as when bench_probe.py watched a run). The detections are held
to the benchmark's detection-transport target, p95 <= 5 ms (docs/transport.md); ticks have
none. `--record DIR` writes DIR/bench_route.json (ticks) or bench_route-detections.json.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

from lasp.launch.ports import free_port
from lasp.results.records import bound, write_bench_record
from lasp.shared.boxes import Boxes
from lasp.shared.bus import Bus, BusConfig
from lasp.shared.clock import now_us
from lasp.shared.messages import Detections, Tick, encode

RUN = "bench-route"
WARMUP = 10  # first ticks while the links settle


def detections(i: int, boxes: int) -> Detections:
    """A LASP-sized answer: `boxes` boxes, each with 6 modes x 4 steps of trajectory."""
    rng = np.random.default_rng(i)
    prob = rng.uniform(0.1, 1, (boxes, 6))
    w = now_us()
    return Detections(
        worker="detector-0", seq=i, detector="bench", scene="bench", index=i, t0=i, w_frame=w,
        w_recv=w, w_start=w, w_end=w,
        boxes=Boxes(center=rng.normal(size=(boxes, 3)) * 20, size=rng.uniform(0.5, 4, (boxes, 3)),
                    yaw=rng.uniform(-np.pi, np.pi, boxes), velocity=rng.normal(size=(boxes, 2)),
                    label=rng.integers(0, 10, boxes), score=rng.uniform(0, 1, boxes),
                    attribute=rng.integers(-1, 8, boxes),
                    traj=rng.normal(size=(boxes, 6, 4, 2)),
                    traj_prob=prob / prob.sum(1, keepdims=True),
                    traj_times=np.arange(1, 5) * 0.5))


def receive(endpoint: str, mode: str, seconds: float, message: str) -> None:
    """Child: print the receive delays (ms) of the messages that arrive within `seconds`."""
    cfg = BusConfig(mode=mode, connect=(endpoint,), multicast_scouting=False)
    got: list[int] = []
    with Bus(cfg, RUN) as bus:
        # the arrival is stamped before decoding, as the scorer's recorder does
        if message == "tick":
            bus.on(bus.topics.ticks, lambda at, t: got.append(at - t.wall), stamped=True)
        else:
            bus.on(bus.topics.detections("detector-0"), lambda at, d: got.append(at - d.w_end),
                   stamped=True)
        time.sleep(seconds)
    print(json.dumps([d / 1e3 for d in got[WARMUP:]]))


def measure(route: str, seconds: float, hz: float, message: str = "tick", boxes: int = 150,
            receivers: int = 1) -> np.ndarray:
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = None
    if route == "router":
        router = subprocess.Popen([sys.executable, "-m", "lasp.cli", "serve", "router",
                                   "--listen", ep, "--no-multicast", "--run", RUN],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(2.0)
        pub_cfg, sub_mode = BusConfig(mode="client", connect=(ep,), multicast_scouting=False), \
            "client"
    else:
        pub_cfg, sub_mode = BusConfig(listen=(ep,), multicast_scouting=False), "peer"
    try:
        with Bus(pub_cfg, RUN) as bus:
            rxs = [subprocess.Popen([sys.executable, __file__, "--receive", ep, sub_mode,
                                     str(seconds + 2.0), message], stdout=subprocess.PIPE,
                                    text=True) for _ in range(receivers)]
            time.sleep(1.5 + 0.3 * receivers)
            key = bus.topics.ticks if message == "tick" else bus.topics.detections("detector-0")
            pub = bus.publisher(key)
            end, i = time.monotonic() + seconds, 0
            while time.monotonic() < end:
                pub.put(Tick(scene="bench", index=i, t=i, wall=now_us()) if message == "tick"
                        else detections(i, boxes))
                i += 1
                time.sleep(1.0 / hz)
            outs = [rx.communicate(timeout=60)[0] for rx in rxs]
    finally:
        if router is not None:
            router.terminate()
            router.wait(10)
    return np.concatenate([np.asarray(json.loads(o.strip().splitlines()[-1])) for o in outs])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=8.0)
    p.add_argument("--hz", type=float, default=12.0)
    p.add_argument("--message", choices=("tick", "detections"), default="tick")
    p.add_argument("--boxes", type=int, default=150, help="boxes of each detections message")
    p.add_argument("--receivers", type=int, nargs="+", default=[1],
                   help="receiving processes (several values: one run each)")
    p.add_argument("--record", metavar="DIR", help="also write DIR/bench_route[-detections].json "
                   "(bench/results: bench/README.md's table)")
    p.add_argument("--receive", nargs=4, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.receive:
        receive(args.receive[0], args.receive[1], float(args.receive[2]), args.receive[3])
        return
    size = len(encode(detections(0, args.boxes))) if args.message == "detections" else 0
    what = "ticks" if args.message == "tick" else f"detections ({size / 1e3:.1f} KB)"
    print(f"{what} at {args.hz:g} Hz for {args.seconds:g} s; receive delay (ms)")
    measured: dict = {"hz": args.hz, "seconds": args.seconds}
    if args.message == "detections":
        measured["message (KB)"] = size / 1e3
    target = {}
    for route, n in ((r, n) for n in args.receivers for r in ("router", "peer")):
        d = measure(route, args.seconds, args.hz, args.message, args.boxes, n)
        if len(d) == 0:
            raise SystemExit(f"{route}: nothing arrived")
        print(f"  {route:<7} x{n}  n {len(d):>4}  p50 {np.percentile(d, 50):6.2f}  "
              f"p95 {np.percentile(d, 95):6.2f}  p99 {np.percentile(d, 99):6.2f}  "
              f"max {d.max():6.2f}")
        for q in (50, 95, 99):
            measured[f"{route}, {n} receiver(s), p{q} (ms)"] = float(np.percentile(d, q))
        if args.message == "detections":
            target[f"{route}, {n} receiver(s), p95 (ms)"] = bound(
                "<=", 5.0, "the benchmark's detection-transport target (docs/transport.md)")
    if args.record:
        name = "bench_route" if args.message == "tick" else "bench_route-detections"
        write_bench_record(name, measured, target or None, args.record)


if __name__ == "__main__":
    main()
