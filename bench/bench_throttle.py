"""Throttle fidelity: does a CPU share behave like slower hardware, or like hardware that freezes?

    .venv/bin/python bench/bench_throttle.py                          # ~1 minute
    .venv/bin/python bench/bench_throttle.py --compare-period 100000  # the old 100 ms beside
    .venv/bin/python bench/bench_throttle.py --json out.json

For each CPU share s in --shares (default 0.25 0.5 1 2), and unthrottled, a child
process puts itself under the real throttle (``lasp.shared.throttle.limit_cpu``,
the detector worker's, with period --period-us) and runs a fixed workload —
``--items`` items of ``reps`` float32 matmuls on ⌈s⌉ torch threads, ``reps``
calibrated once so an item takes about --work-ms unthrottled on one thread —
while, in the same process, a Zenoh subscriber (the project's ``Bus``, its pump
thread decoding and validating) receives the ticks the parent publishes every
--tick-ms on loopback, each stamped with its send wall time. Reported per row:

* processing p50/p99 of an item (ms), and p50 over the unthrottled one-thread
  p50 (a share of s CPUs should take about 1/s as long: "x 1CPU");
* p99/p50 of the item times, and that over the unthrottled run with the same
  thread count ("rel"): the jitter the throttle adds;
* receive delay p50/p99 (ms): tick arrival in the child minus its send time,
  over the ticks that arrived while the workload ran;
* the CPU share the child got (CPU time / wall time while working).

Targets (issue 10): receive delay p99 <= 2 ms at every s, and p99/p50 within
1.2x of the unthrottled ratio. Arithmetic to read the receive delay by: at
share s on n busy threads the quota is spent after s/n of each period and the
whole process (receiver included) is frozen for the rest, period x (1 - s/n):
7.5 ms at s = 0.25 with a 10 ms period, 75 ms with 100 ms. The kernel's quota
is at least 1 ms, so at s = 0.25 the period is at least 4 ms and the freeze at
least 3 ms: no process-wide CFS quota meets 2 ms at s < 1 with a busy thread.

All rows are measured in one run on this host; a background job on the CPU
(e.g. a training run) shifts every row — the load average is printed with the
table. p99 of --items items is close to their maximum.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import subprocess
import sys
import threading
import time

import numpy as np

from lasp.shared.clock import now_us
from lasp.shared.messages import Tick
from lasp.shared.throttle import DEFAULT_PERIOD_US, ShareMeter, check_period, limit_cpu
from lasp.shared.transport import Bus, BusConfig

RUN = "bench-throttle"
SIZE = 384  # matmul side: ~0.1 GFLOP per op
TARGET_RECV_P99_MS = 2.0
TARGET_JITTER_REL = 1.2


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _config(port: int, listen: bool) -> BusConfig:
    ep = (f"tcp/127.0.0.1:{port}",)
    return BusConfig(
        listen=ep if listen else (), connect=() if listen else ep, multicast_scouting=False
    )


# ------------------------------------------------------------------------------------ child


def _ops(reps: int):
    import torch

    g = torch.Generator().manual_seed(0)
    a = torch.randn(SIZE, SIZE, generator=g)
    b = torch.randn(SIZE, SIZE, generator=g)

    c = torch.empty(SIZE, SIZE)

    def item() -> None:  # independent products: no drift into slow denormals
        for _ in range(reps):
            torch.mm(a, b, out=c)

    return item


def calibrate(work_ms: float) -> int:
    """Matmuls per item for ~work_ms on one unthrottled thread (run in a child)."""
    import torch

    torch.set_num_threads(1)
    one = _ops(1)
    for _ in range(20):
        one()
    t0 = time.perf_counter()
    for _ in range(50):
        one()
    per_op_ms = (time.perf_counter() - t0) * 1e3 / 50
    return max(1, round(work_ms / per_op_ms))


def child(spec: dict) -> dict:
    """One row: the throttle, the workload, and the receive delays seen meanwhile."""
    import torch

    th = limit_cpu(spec["share"], "bench", spec["period_us"])
    try:
        torch.set_num_threads(spec["threads"])
        item = _ops(spec["reps"])
        arrivals: list[tuple[int, int]] = []
        with Bus(_config(spec["port"], listen=False), RUN) as bus:

            def on_tick(t: Tick) -> None:
                now = now_us()
                arrivals.append((now, now - t.wall))

            bus.on(bus.topics.ticks, on_tick)
            deadline = time.monotonic() + 10
            while not arrivals and time.monotonic() < deadline:
                time.sleep(0.01)
            if not arrivals:
                raise RuntimeError("no tick from the parent within 10 s")
            for _ in range(spec["warmup"]):
                item()
            meter = ShareMeter()
            times = []
            w0 = now_us()
            for _ in range(spec["items"]):
                t0 = time.perf_counter()
                with meter.measure():
                    item()
                    th.after_compute(time.perf_counter() - t0)  # the duty-cycle fallback
                times.append((time.perf_counter() - t0) * 1e3)
            w1 = now_us()
        recv = [d / 1e3 for a, d in list(arrivals) if w0 <= a <= w1]
        return {
            "mechanism": th.mechanism,
            "throttle": th.describe(),
            "period_us": th.period_us,
            "threads": torch.get_num_threads(),
            "times_ms": times,
            "recv_ms": recv,
            "got_share": meter.share,
        }
    finally:
        th.release()


# ----------------------------------------------------------------------------------- parent


def _run_child(spec: dict) -> dict:
    res = subprocess.run(
        [sys.executable, __file__, "--child", json.dumps(spec)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    if res.returncode != 0:
        raise SystemExit(f"child {spec} failed:\n{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs, float), q)) if xs else float("nan")


def _row(label: dict, out: dict) -> dict:
    t = out["times_ms"]
    return {
        **label,
        "mechanism": out["mechanism"],
        "throttle": out["throttle"],
        "period_us": out["period_us"],
        "threads": out["threads"],
        "got_share": out["got_share"],
        "proc_p50_ms": _pct(t, 50),
        "proc_p99_ms": _pct(t, 99),
        "jitter": _pct(t, 99) / _pct(t, 50),
        "recv_n": len(out["recv_ms"]),
        "recv_p50_ms": _pct(out["recv_ms"], 50),
        "recv_p99_ms": _pct(out["recv_ms"], 99),
        "recv_max_ms": max(out["recv_ms"], default=float("nan")),
        "times_ms": t,
    }


def _ticker(bus: Bus, every_s: float, stop: threading.Event) -> None:
    pub = bus.publisher(bus.topics.ticks)
    i = 0
    while not stop.is_set():
        pub.put(Tick(scene="bench", index=i, t=i, wall=now_us()))
        i += 1
        time.sleep(every_s)


def measure(args: argparse.Namespace) -> dict:
    periods = [args.period_us, *args.compare_period]
    port = free_port()
    load0 = os.getloadavg()
    stop = threading.Event()
    with Bus(_config(port, listen=True), RUN) as bus:
        ticker = threading.Thread(target=_ticker, args=(bus, args.tick_ms / 1e3, stop), daemon=True)
        ticker.start()
        reps = int(
            subprocess.run(
                [sys.executable, __file__, "--calibrate", str(args.work_ms)],
                capture_output=True,
                text=True,
                check=True,
            ).stdout.split()[-1]
        )
        base = {"reps": reps, "items": args.items, "warmup": args.warmup, "port": port}
        rows = []
        threads_needed = sorted({max(1, math.ceil(s)) for s in args.shares} | {1})
        for n in threads_needed:
            spec = {**base, "share": None, "threads": n, "period_us": DEFAULT_PERIOD_US}
            rows.append(_row({"share": None}, _run_child(spec)))
            print(f"  unthrottled, {n} thread(s): done", file=sys.stderr)
        for period in periods:
            for s in args.shares:
                n = max(1, math.ceil(s))
                spec = {**base, "share": s, "threads": n, "period_us": period}
                rows.append(_row({"share": s}, _run_child(spec)))
                print(f"  share {s:g}, period {period} us: done", file=sys.stderr)
        stop.set()
        ticker.join(2)
    ref = {r["threads"]: r for r in rows if r["share"] is None}
    one = ref[1]["proc_p50_ms"]
    for r in rows:
        r["ratio_1cpu"] = r["proc_p50_ms"] / one
        r["jitter_rel"] = r["jitter"] / ref[r["threads"]]["jitter"]
        if r["share"] is None:
            r["verdict"] = "ref"
        else:
            ok = r["recv_p99_ms"] <= TARGET_RECV_P99_MS and r["jitter_rel"] <= TARGET_JITTER_REL
            r["verdict"] = "PASS" if ok else "FAIL"
    return {
        "command": " ".join(sys.argv),
        "cpus": os.cpu_count(),
        "affinity": len(os.sched_getaffinity(0)),
        "loadavg_before": load0,
        "loadavg_after": os.getloadavg(),
        "work": {"matmul": SIZE, "reps": reps, "items": args.items, "tick_ms": args.tick_ms},
        "targets": {"recv_p99_ms": TARGET_RECV_P99_MS, "jitter_rel": TARGET_JITTER_REL},
        "rows": rows,
    }


def table(res: dict) -> str:
    head = (
        f"{'share':>5} {'thr':>3} {'period':>7} {'got':>5} {'p50 ms':>8} {'p99 ms':>8} "
        f"{'x 1CPU':>6} {'1/s':>5} {'p99/p50':>7} {'rel':>5} "
        f"{'recv p50':>8} {'recv p99':>8} {'recv max':>8}  verdict"
    )
    lines = [head, "-" * len(head)]
    for r in res["rows"]:
        s = r["share"]
        period = "-" if r["period_us"] is None else f"{r['period_us'] / 1000:g} ms"
        lines.append(
            f"{'none' if s is None else f'{s:g}':>5} {r['threads']:>3} {period:>7} "
            f"{r['got_share'] or 0:>5.2f} {r['proc_p50_ms']:>8.1f} {r['proc_p99_ms']:>8.1f} "
            f"{r['ratio_1cpu']:>6.2f} {'-' if s is None else f'{1 / s:.2f}':>5} "
            f"{r['jitter']:>7.2f} {r['jitter_rel']:>5.2f} "
            f"{r['recv_p50_ms']:>8.2f} {r['recv_p99_ms']:>8.2f} {r['recv_max_ms']:>8.1f}  "
            f"{r['verdict']}"
        )
    w = res["work"]
    lines.append(
        f"(mechanism {res['rows'][-1]['mechanism']}; {res['cpus']} CPUs; item = {w['reps']} "
        f"matmuls {w['matmul']}x{w['matmul']}, {w['items']} items; ticks every {w['tick_ms']:g} "
        f"ms; load avg {res['loadavg_before'][0]:.2f} before, {res['loadavg_after'][0]:.2f} "
        f"after; targets: recv p99 <= {res['targets']['recv_p99_ms']:g} ms, "
        f"rel <= {res['targets']['jitter_rel']:g})"
    )
    return "\n".join(lines)


def _period(v: str) -> int:
    try:
        return check_period(v)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--shares", type=float, nargs="+", default=[0.25, 0.5, 1.0, 2.0])
    p.add_argument("--period-us", type=_period, default=DEFAULT_PERIOD_US, help="CFS period, us")
    p.add_argument(
        "--compare-period",
        type=_period,
        nargs="*",
        default=[],
        metavar="US",
        help="more periods to run the shares at (e.g. 100000, the old default)",
    )
    p.add_argument("--items", type=int, default=40)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--work-ms", type=float, default=40.0, help="unthrottled item time, 1 thread")
    p.add_argument("--tick-ms", type=float, default=2.0, help="receive probe interval")
    p.add_argument("--json", metavar="FILE", help="write the rows (with every item time) here")
    p.add_argument("--child", help=argparse.SUPPRESS)
    p.add_argument("--calibrate", type=float, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return
    if args.calibrate:
        print(calibrate(args.calibrate))
        return
    if any(s <= 0 for s in args.shares):
        p.error("shares must be > 0")
    res = measure(args)
    print(table(res))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
