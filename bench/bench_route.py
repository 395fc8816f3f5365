"""What the router hop and a 12 Hz cadence cost: tick latency, sender to receiver process.

    .venv/bin/python bench/bench_route.py [--seconds 8] [--hz 12]

The benchmark's services are Zenoh clients of one router (docker-compose.yml), so
every frame and detection crosses two links. This sends ticks (the smallest
message) at --hz from one process to another, first through a `lasp serve router`
(both in client mode, as the topology runs), then over a direct peer link, and
prints the receive delay (send wall time to the receiver's callback) of each. On
an otherwise idle host it is the floor under the report's frame and detection
transport figures: what remains above it in a `./dev bench` run is contention
with the other services for the two cores.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np

from lasp.shared.clock import now_us
from lasp.shared.messages import Tick
from lasp.shared.ports import free_port
from lasp.shared.transport import Bus, BusConfig

RUN = "bench-route"
WARMUP = 10  # first ticks while the links settle


def receive(endpoint: str, mode: str, seconds: float) -> None:
    """Child: print the receive delays (ms) of the ticks that arrive within `seconds`."""
    cfg = BusConfig(mode=mode, connect=(endpoint,), multicast_scouting=False)
    got: list[int] = []
    with Bus(cfg, RUN) as bus:
        bus.on(bus.topics.ticks, lambda t: got.append(now_us() - t.wall))
        time.sleep(seconds)
    print(json.dumps([d / 1e3 for d in got[WARMUP:]]))


def measure(route: str, seconds: float, hz: float) -> np.ndarray:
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
            rx = subprocess.Popen([sys.executable, __file__, "--receive", ep, sub_mode,
                                   str(seconds + 2.0)], stdout=subprocess.PIPE, text=True)
            time.sleep(1.5)
            pub = bus.publisher(bus.topics.ticks)
            end, i = time.monotonic() + seconds, 0
            while time.monotonic() < end:
                pub.put(Tick(scene="bench", index=i, t=i, wall=now_us()))
                i += 1
                time.sleep(1.0 / hz)
            out, _ = rx.communicate(timeout=60)
    finally:
        if router is not None:
            router.terminate()
            router.wait(10)
    return np.asarray(json.loads(out.strip().splitlines()[-1]))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=8.0)
    p.add_argument("--hz", type=float, default=12.0)
    p.add_argument("--receive", nargs=3, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.receive:
        receive(args.receive[0], args.receive[1], float(args.receive[2]))
        return
    print(f"ticks at {args.hz:g} Hz for {args.seconds:g} s; receive delay (ms)")
    for route in ("router", "peer"):
        d = measure(route, args.seconds, args.hz)
        if len(d) == 0:
            raise SystemExit(f"{route}: no tick arrived")
        print(f"  {route:<7} n {len(d):>4}  p50 {np.percentile(d, 50):6.2f}  "
              f"p95 {np.percentile(d, 95):6.2f}  p99 {np.percentile(d, 99):6.2f}  "
              f"max {d.max():6.2f}")


if __name__ == "__main__":
    main()
