"""Throttle fidelity: does a CPU share behave like slower hardware, or like hardware that freezes?

    .venv/bin/python bench/bench_throttle.py                          # ~1 minute
    .venv/bin/python bench/bench_throttle.py --compare-process        # whole-process quota too
    .venv/bin/python bench/bench_throttle.py --compare-period 100000  # the old 100 ms beside
    .venv/bin/python bench/bench_throttle.py --workload model         # the shipped LASP model
    .venv/bin/python bench/bench_throttle.py --json out.json
    .venv/bin/python bench/bench_throttle.py --record bench/results   # + the README's record

For each CPU share s in --shares (default 0.25 0.5 1 2), and unthrottled, a child
process puts itself under the real throttle (``lasp.shared.compute.throttle.limit_cpu``,
with period --period-us) and runs a fixed workload on a
``lasp.shared.compute.thread.ComputeThread`` with ⌈s⌉ torch threads — as the detector
worker runs its plugin — while, in the same process, a Zenoh subscriber (the
project's ``Bus``, its pump thread decoding and validating) receives the ticks the
parent publishes every --tick-ms on loopback, each stamped with its send wall
time. Modes (column "mode"):

* ``child`` (the detector worker's default, ``--isolation process``): the workload
  in a ``lasp.shared.compute.process.ComputeProcess`` — a child process, whole under
  the quota, with its own GIL, kept on the last ceil(s) CPUs (``compute_cpus``) —
  while this process (not in the quota) receives on the other CPUs (``keep_off``);
  ``free`` (``--no-pin-compute``): the same child, both free to run on any CPU;
* ``thread`` (``--isolation thread``): per-thread placement — only
  the compute thread and the threads it creates (torch's pool) are under the
  quota; the receiving threads are not (``cfs-v1-thread`` / ``cfs-v2-thread``);
* ``proc`` (with --compare-process): the whole process under the quota, the
  receiver included (``cfs-v1`` / ``cfs-v2``), the fallback where per-thread
  placement is refused.

Workloads (--workload): ``mm`` (default) — --items items of ``reps`` float32
384x384 matmuls, ``reps`` calibrated once so an item takes about --work-ms
unthrottled on one thread: time spent in native kernels, the GIL released;
``pyops`` — items of many tiny torch ops (48x48), so the compute thread holds
CPython's GIL for much of its time; ``model`` — one streaming step of the
shipped LASP model (deploy/models/lasp_small.pt) per item, on synthetic frames.

Reported per row:

* processing p50/p99 of an item (ms), and p50 over the unthrottled one-thread
  p50 (a share of s CPUs should take about 1/s as long: "x 1CPU" against "1/s");
* p99/p50 of the item times, and that over the unthrottled run with the same
  thread count ("rel"): the jitter the throttle adds;
* receive delay p50/p99 (ms): tick arrival in the child minus its send time,
  over the ticks that arrived while the workload ran;
* the CPU share the quota's threads got (CPU time / wall time while working; the
  whole process for ``proc``), and the whole process's ("proc cpu": plus the
  receiver's).

Targets (issue 10): receive delay p99 <= 2 ms at every s; p99/p50 within 1.2x of
the unthrottled ratio; p50 within 20 % of 1/s x the unthrottled one-thread p50.
Arithmetic to read the receive delay by: with the whole process under the quota,
at share s on n busy threads the quota is spent after s/n of each period and the
whole process (receiver included) is frozen for the rest, period x (1 - s/n):
7.5 ms at s = 0.25 with a 10 ms period, 75 ms with 100 ms; the kernel's quota is
at least 1 ms, so no process-wide quota meets 2 ms at s < 1 with a busy thread.
Per thread the receiver is not frozen — except through the GIL: a compute thread
throttled while it holds the GIL holds every Python thread up to the same
period x (1 - s/n), which is what ``pyops`` and ``model`` show.

All rows are measured in one run on this host; a background job on the CPU
(e.g. a training run) shifts every row — the load average is printed with the
table. p99 of --items items is close to their maximum.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from lasp.launch.ports import free_port
from lasp.results.records import bound, write_bench_record
from lasp.shared.bus import Bus, BusConfig
from lasp.shared.clock import now_us
from lasp.shared.compute.cpu_budget import DEFAULT_PERIOD_US, check_period
from lasp.shared.compute.cpu_meter import ShareMeter
from lasp.shared.compute.process import ComputeProcess, compute_cpus, keep_off
from lasp.shared.compute.thread import ComputeThread
from lasp.shared.compute.throttle import limit_cpu
from lasp.shared.messages import Tick

RUN = "bench-throttle"
SIZE = 384  # matmul side: ~0.1 GFLOP per op
TARGET_RECV_P99_MS = 2.0
TARGET_JITTER_REL = 1.2
TARGET_SPEED_TOL = 0.2  # p50 within 20 % of 1/s x the unthrottled one-thread p50
CHECKPOINT = Path(__file__).resolve().parents[1] / "deploy" / "models" / "lasp_small.pt"


def _config(port: int, listen: bool) -> BusConfig:
    ep = (f"tcp/127.0.0.1:{port}",)
    return BusConfig(
        listen=ep if listen else (), connect=() if listen else ep, multicast_scouting=False
    )


# ------------------------------------------------------------------------------------ child


def _ops(reps: int, workload: str = "mm"):
    """One item of the workload (a callable), built on the calling thread."""
    import torch

    g = torch.Generator().manual_seed(0)
    if workload == "model":
        return _model_step()
    if workload == "pyops":
        a = torch.randn(48, 48, generator=g) * 0.1

        def small() -> None:  # tiny ops: the thread holds the GIL for much of its time
            x = a
            for _ in range(reps):
                x = torch.tanh(x @ a + a)

        return small
    a = torch.randn(SIZE, SIZE, generator=g)
    b = torch.randn(SIZE, SIZE, generator=g)

    c = torch.empty(SIZE, SIZE)

    def item() -> None:  # independent products: no drift into slow denormals
        for _ in range(reps):
            torch.mm(a, b, out=c)

    return item


def _model_step():
    """One streaming step of the shipped model per call, on synthetic frames."""
    from bench_model import synthetic_batch  # bench/ is on sys.path: this file runs as a script

    from lasp.shared.model import load_checkpoint

    model, _ = load_checkpoint(CHECKPOINT)
    model.eval()
    rng = np.random.default_rng(0)
    state = {"memory": None, "t_us": 1_700_000_000_000_000, "x": 0.0}

    def step() -> None:
        state["t_us"] += 100_000
        state["x"] += 0.8
        batch = synthetic_batch(model.cfg, state["t_us"], state["x"], rng)
        _, state["memory"] = model.step(batch, state["memory"])

    return step


def calibrate(work_ms: float, workload: str = "mm") -> int:
    """Ops per item for ~work_ms on one unthrottled thread (run in a child)."""
    import torch

    torch.set_num_threads(1)
    if workload == "model":
        return 1
    one = _ops(1 if workload == "mm" else 100, workload)
    for _ in range(20):
        one()
    t0 = time.perf_counter()
    for _ in range(50):
        one()
    per_call_ms = (time.perf_counter() - t0) * 1e3 / 50
    if workload == "mm":
        return max(1, round(work_ms / per_call_ms))
    return max(1, round(100 * work_ms / per_call_ms))


def _work(spec: dict, th) -> dict:
    """On the compute thread: the workload's item times and the share it got."""
    import torch

    torch.set_num_threads(spec["threads"])
    with th.lifted():  # building it (loading the checkpoint) is not measured
        item = _ops(spec["reps"], spec.get("workload", "mm"))
    return _timed_items(item, spec, ShareMeter(th.cpu_time), th.after_compute)


def _timed_items(item, spec: dict, meter: ShareMeter, after=None) -> dict:
    """Warm-up, then the measured items: their times (ms), the span and the shares got.

    `after(seconds)` runs inside each measured item (the duty-cycle fallback idles there).
    """
    import torch

    for _ in range(spec["warmup"]):
        item()
    times = []
    w0 = now_us()
    for _ in range(spec["items"]):
        t0 = time.perf_counter()
        with meter.measure():
            item()
            if after is not None:
                after(time.perf_counter() - t0)
        times.append((time.perf_counter() - t0) * 1e3)
    return {"times": times, "w0": w0, "w1": now_us(), "threads": torch.get_num_threads(),
            "share": meter.share, "process_share": meter.process_share}


def _child_item(spec: dict):
    """In the compute child (mode `child`): the workload item, built under the lifted quota."""
    import torch

    torch.set_num_threads(spec["threads"])
    return _ops(spec["reps"], spec.get("workload", "mm"))


def _child_work(item, spec: dict) -> dict:
    """In the compute child: the item times; the whole child is under the quota."""
    return _timed_items(item, spec, ShareMeter()) | {
        "in_quota": len(os.listdir("/proc/self/task"))}


class _ChildRunner:
    """Mode `child`: the workload in a ComputeProcess, as the detector worker runs its plugin."""

    def __init__(self, spec: dict) -> None:
        cpus = compute_cpus(spec["share"]) if spec.get("pin") else None
        self.proc = ComputeProcess(_child_item, (spec,), share=spec["share"], name="bench",
                                   period_us=spec["period_us"], cpus=cpus)
        keep_off(cpus)  # before the Bus: the receiving threads stay off the child's CPUs
        self.mechanism = self.proc.info.mechanism
        self.describe = self.proc.info.throttle
        self.period_us = spec["period_us"] if spec["share"] else None

    def work(self, spec: dict) -> dict:
        return self.proc.call(_child_work, spec)

    def close(self) -> None:
        self.proc.close()


def child(spec: dict) -> dict:
    """One row: the throttle, the workload on the compute thread, the receive delays meanwhile."""
    if spec.get("scope") in ("child", "child-free"):
        return _measure_receiving(spec, _ChildRunner({**spec, "pin": spec["scope"] == "child"}))
    th = limit_cpu(
        spec["share"], "bench", spec["period_us"], per_thread=spec.get("scope") == "thread"
    )
    return _measure_receiving(spec, _ThreadRunner(th))


class _ThreadRunner:
    """Modes `thread` and `process`: the workload on a ComputeThread of this process."""

    def __init__(self, th) -> None:
        self.th = th
        self.worker = ComputeThread(th)
        self.mechanism = th.mechanism
        self.describe = th.describe()
        self.period_us = th.period_us

    def work(self, spec: dict) -> dict:
        out = self.worker.call(_work, spec, self.th)
        out["in_quota"] = sum(self.th.placement().values())
        return out

    def close(self) -> None:
        self.worker.close()
        self.th.release()


def _measure_receiving(spec: dict, runner) -> dict:
    """The workload through `runner` while this process's Bus subscriber receives ticks."""
    if spec.get("receiver_nice"):  # before the Bus: its threads inherit it
        os.setpriority(os.PRIO_PROCESS, 0, spec["receiver_nice"])
    try:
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
            work = runner.work(spec)
        recv = [d / 1e3 for a, d in list(arrivals) if work["w0"] <= a <= work["w1"]]
        return {
            "mechanism": runner.mechanism,
            "throttle": runner.describe,
            "period_us": runner.period_us,
            "threads": work["threads"],
            "in_quota": work["in_quota"],
            "times_ms": work["times"],
            "recv_ms": recv,
            "got_share": work["share"],
            "process_share": work["process_share"],
        }
    finally:
        runner.close()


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
        "in_quota": out["in_quota"],
        "got_share": out["got_share"],
        "process_share": out["process_share"],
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
    scopes = ["child", "child-free", "thread", *(["process"] if args.compare_process else [])]
    port = free_port()
    load0 = os.getloadavg()
    stop = threading.Event()
    with Bus(_config(port, listen=True), RUN) as bus:
        ticker = threading.Thread(target=_ticker, args=(bus, args.tick_ms / 1e3, stop), daemon=True)
        ticker.start()
        reps = int(
            subprocess.run(
                [sys.executable, __file__, "--calibrate", str(args.work_ms),
                 "--workload", args.workload],
                capture_output=True,
                text=True,
                check=True,
            ).stdout.split()[-1]
        )
        base = {
            "reps": reps,
            "items": args.items,
            "warmup": args.warmup,
            "port": port,
            "workload": args.workload,
            "receiver_nice": args.receiver_nice,
        }
        rows = []
        threads_needed = sorted({max(1, math.ceil(s)) for s in args.shares} | {1})
        for n in threads_needed:
            spec = {**base, "share": None, "threads": n, "period_us": DEFAULT_PERIOD_US}
            rows.append(_row({"share": None, "scope": "-"}, _run_child(spec)))
            print(f"  unthrottled, {n} thread(s): done", file=sys.stderr)
        for period in periods:
            for scope in scopes:
                for s in args.shares:
                    n = max(1, math.ceil(s))
                    spec = {**base, "share": s, "threads": n, "period_us": period, "scope": scope}
                    rows.append(_row({"share": s, "scope": scope}, _run_child(spec)))
                    print(f"  share {s:g}, {scope}, period {period} us: done", file=sys.stderr)
        stop.set()
        ticker.join(2)
    ref = {r["threads"]: r for r in rows if r["share"] is None}
    one = ref[1]["proc_p50_ms"]
    for r in rows:
        r["ratio_1cpu"] = r["proc_p50_ms"] / one
        r["jitter_rel"] = r["jitter"] / ref[r["threads"]]["jitter"]
        if r["share"] is None:
            r["verdict"] = "ref"
            continue
        failed = [
            name
            for name, ok in (
                ("recv", r["recv_p99_ms"] <= TARGET_RECV_P99_MS),
                ("rel", r["jitter_rel"] <= TARGET_JITTER_REL),
                ("1/s", abs(r["ratio_1cpu"] * r["share"] - 1) <= TARGET_SPEED_TOL),
            )
            if not ok
        ]
        r["failed"] = failed
        r["verdict"] = f"FAIL({','.join(failed)})" if failed else "PASS"
    return {
        "command": " ".join(sys.argv),
        "cpus": os.cpu_count(),
        "affinity": len(os.sched_getaffinity(0)),
        "loadavg_before": load0,
        "loadavg_after": os.getloadavg(),
        "work": {
            "workload": args.workload,
            "matmul": SIZE,
            "reps": reps,
            "items": args.items,
            "tick_ms": args.tick_ms,
        },
        "targets": {
            "recv_p99_ms": TARGET_RECV_P99_MS,
            "jitter_rel": TARGET_JITTER_REL,
            "speed_tol": TARGET_SPEED_TOL,
        },
        "rows": rows,
    }


def table(res: dict) -> str:
    head = (
        f"{'share':>5} {'mode':>6} {'thr':>3} {'inq':>3} {'period':>7} {'got':>5} {'proc':>5} "
        f"{'p50 ms':>8} {'p99 ms':>8} {'x 1CPU':>6} {'1/s':>5} {'p99/p50':>7} {'rel':>5} "
        f"{'recv p50':>8} {'recv p99':>8} {'recv max':>8}  verdict"
    )
    lines = [head, "-" * len(head)]
    for r in res["rows"]:
        s = r["share"]
        period = "-" if r["period_us"] is None else f"{r['period_us'] / 1000:g} ms"
        mode = {"child": "child", "child-free": "free", "thread": "thread",
                "process": "proc"}.get(r.get("scope", "-"), "-")
        lines.append(
            f"{'none' if s is None else f'{s:g}':>5} {mode:>6} {r['threads']:>3} "
            f"{r['in_quota']:>3} {period:>7} {r['got_share'] or 0:>5.2f} "
            f"{r['process_share'] or 0:>5.2f} {r['proc_p50_ms']:>8.1f} {r['proc_p99_ms']:>8.1f} "
            f"{r['ratio_1cpu']:>6.2f} {'-' if s is None else f'{1 / s:.2f}':>5} "
            f"{r['jitter']:>7.2f} {r['jitter_rel']:>5.2f} "
            f"{r['recv_p50_ms']:>8.2f} {r['recv_p99_ms']:>8.2f} {r['recv_max_ms']:>8.1f}  "
            f"{r['verdict']}"
        )
    w = res["work"]
    mechanisms = sorted({r["mechanism"] for r in res["rows"] if r["share"] is not None})
    item = (
        f"{w['reps']} matmuls {w['matmul']}x{w['matmul']}" if w["workload"] == "mm"
        else "one LASP model step" if w["workload"] == "model"
        else f"{w['reps']} tiny-op rounds"
    )
    lines.append(
        f"(workload {w['workload']}: item = {item}, {w['items']} items; mechanisms "
        f"{', '.join(mechanisms)}; {res['cpus']} CPUs; ticks every {w['tick_ms']:g} ms; "
        f"load avg {res['loadavg_before'][0]:.2f} before, {res['loadavg_after'][0]:.2f} after; "
        f"thr = torch threads, inq = threads in the quota cgroup, got = CPU share of the "
        f"quota's threads, proc = of the whole process; targets: recv p99 <= "
        f"{res['targets']['recv_p99_ms']:g} ms, rel <= {res['targets']['jitter_rel']:g}, "
        f"x 1CPU within {res['targets']['speed_tol']:.0%} of 1/s)"
    )
    return "\n".join(lines)


def record(res: dict, period_us: int, out_dir: str) -> None:
    """bench/results/bench_throttle.json: the worker's default mode (`child`) at each share
    beside the three targets of issue 10; the other modes' receive delay beside them."""
    rows = [r for r in res["rows"] if r["period_us"] == period_us or r["share"] is None]
    one = next(r for r in rows if r["share"] is None and r["threads"] == 1)
    measured: dict = {"workload": res["work"]["workload"], "items": res["work"]["items"],
                      "unthrottled, 1 thread: item p50 (ms)": one["proc_p50_ms"],
                      "unthrottled, 1 thread: p99/p50": one["jitter"]}
    target = {}
    for r in rows:
        if r.get("scope") != "child":
            continue
        s = f"child, {r['share']:g} CPU"
        cells = (
            (f"{s}: receive p99 (ms)", r["recv_p99_ms"],
             bound("<=", TARGET_RECV_P99_MS, "receive delay p99 at every share")),
            (f"{s}: p99/p50 over unthrottled", r["jitter_rel"],
             bound("<=", TARGET_JITTER_REL, "the item times' p99/p50 within 1.2x unthrottled")),
            (f"{s}: |item p50 x share / unthrottled - 1|", abs(r["ratio_1cpu"] * r["share"] - 1),
             bound("<=", TARGET_SPEED_TOL, "item p50 within 20 % of 1/s x unthrottled")),
        )
        for key, value, b in cells:
            measured[key], target[key] = value, b
    for r in rows:
        if r.get("scope") in ("child-free", "thread"):
            measured[f"{r['scope']}, {r['share']:g} CPU: receive p99 (ms)"] = r["recv_p99_ms"]
    write_bench_record("bench_throttle", measured, target, out_dir)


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
    p.add_argument(
        "--compare-process",
        action="store_true",
        help="also run every share with the whole process under the quota (the fallback)",
    )
    p.add_argument("--workload", choices=("mm", "pyops", "model"), default="mm")
    p.add_argument("--receiver-nice", type=int, default=0,
                   help="niceness of the receiving process (the detector's --nice)")
    p.add_argument("--items", type=int, default=40)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--work-ms", type=float, default=40.0, help="unthrottled item time, 1 thread")
    p.add_argument("--tick-ms", type=float, default=2.0, help="receive probe interval")
    p.add_argument("--json", metavar="FILE", help="write the rows (with every item time) here")
    p.add_argument("--record", metavar="DIR", help="also write DIR/bench_throttle.json "
                   "(bench/results: bench/README.md's table)")
    p.add_argument("--child", help=argparse.SUPPRESS)
    p.add_argument("--calibrate", type=float, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        print(json.dumps(child(json.loads(args.child))))
        return
    if args.calibrate:
        print(calibrate(args.calibrate, args.workload))
        return
    if any(s <= 0 for s in args.shares):
        p.error("shares must be > 0")
    res = measure(args)
    print(table(res))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
    if args.record:
        record(res, args.period_us, args.record)


if __name__ == "__main__":
    main()
