"""The first large messages of a process: what Zenoh's lazy shared-memory set-up costs.

    .venv/bin/python bench/bench_shm_first.py [--trials 6] [--puts 6] [--size 40000]
        [--record bench/results]

Each trial is a fresh process (the shared-memory subsystem is per process) holding a
router and two client sessions, as the topology runs: the sender puts `--puts`
payloads of `--size` bytes (over the 3 KB threshold, so they go through shared
memory) 100 ms apart to the other client, and the time each `put()` takes and each
arrival are recorded. Modes alternate trial by trial: `lazy` (Zenoh's default: set
up on the first buffer) and `init` (set up when the session opens; what
`BusConfig` asks for). The figure that matters is the slowest of the first puts:
a publisher that stalls there answers late at the start of every run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

from lasp.launch.ports import free_port
from lasp.results.records import write_bench_record
from lasp.shared.bus import Bus, BusConfig

RUN = "bench-shm"


def trial(mode: str, puts: int, size: int) -> dict:
    """Child: one router, one sender, one receiver; put durations and arrival delays, ms."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    extra = (("transport/shared_memory/mode", json.dumps(mode)),)
    t0 = time.perf_counter()
    router = Bus(BusConfig(mode="router", listen=(ep,), multicast_scouting=False, extra=extra),
                 RUN)
    client = BusConfig(mode="client", connect=(ep,), multicast_scouting=False, extra=extra)
    tx, rx = Bus(client, RUN), Bus(client, RUN)
    opened = time.perf_counter() - t0
    arrived: list[int] = []
    key = rx.topics.stream("bench")
    rx.on_raw(key, lambda _k, _p, at: arrived.append(at))
    pub = tx.publisher(key)
    pub.wait_matched(10)
    time.sleep(0.5)
    put_ms, sent = [], []
    for _ in range(puts):
        payload = os.urandom(size)
        start = time.time_ns() // 1000
        t = time.perf_counter()
        pub.put_bytes(payload)
        put_ms.append((time.perf_counter() - t) * 1e3)
        sent.append(start)
        time.sleep(0.1)
    time.sleep(0.3)
    for b in (tx, rx, router):
        b.close()
    delay = [(a - s) / 1e3 for s, a in zip(sent, arrived, strict=False)]
    return {"mode": mode, "open_ms": opened * 1e3, "put_ms": put_ms, "arrival_ms": delay}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=6, help="per mode")
    p.add_argument("--puts", type=int, default=6)
    p.add_argument("--size", type=int, default=40_000, help="payload bytes")
    p.add_argument("--record", metavar="DIR", help="also write DIR/bench_shm_first.json "
                   "(bench/results: bench/README.md's table)")
    p.add_argument("--trial", nargs=3, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.trial:
        print(json.dumps(trial(args.trial[0], int(args.trial[1]), int(args.trial[2]))))
        return 0
    rows: dict[str, list[dict]] = {"lazy": [], "init": []}
    for _ in range(args.trials):
        for mode in rows:
            out = subprocess.run([sys.executable, __file__, "--trial", mode, str(args.puts),
                                  str(args.size)], capture_output=True, text=True, timeout=120)
            if out.returncode != 0:
                print(f"error: a {mode} trial failed:\n{out.stderr[-2000:]}", file=sys.stderr)
                return 1
            rows[mode].append(json.loads(out.stdout.strip().splitlines()[-1]))
    print(f"{args.puts} puts of {args.size / 1e3:.0f} KB, 100 ms apart, client -> router -> "
          f"client; {args.trials} fresh processes per mode (ms)")
    measured: dict = {"puts": args.puts, "size (bytes)": args.size, "trials": args.trials}
    for mode, rs in rows.items():
        worst = np.array([max(r["put_ms"]) for r in rs])
        worst_arrival = np.array([max(r["arrival_ms"]) if r["arrival_ms"] else np.nan
                                  for r in rs])
        rest = np.concatenate([sorted(r["put_ms"])[:-1] for r in rs])
        opened = np.array([r["open_ms"] for r in rs])
        print(f"  {mode:<5} slowest put per process: median {np.median(worst):7.2f}, max "
              f"{worst.max():7.2f}; slowest arrival median {np.nanmedian(worst_arrival):7.2f}; "
              f"other puts p50 {np.median(rest):5.2f}; sessions opened in {np.median(opened):5.1f}")
        measured[f"{mode}: slowest put per process, median (ms)"] = float(np.median(worst))
        measured[f"{mode}: slowest put per process, max (ms)"] = float(worst.max())
        measured[f"{mode}: slowest arrival, median (ms)"] = float(np.nanmedian(worst_arrival))
        measured[f"{mode}: other puts p50 (ms)"] = float(np.median(rest))
    if args.record:  # no target: the figures say what `init` (BusConfig's choice) saves
        write_bench_record("bench_shm_first", measured, None, args.record)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
