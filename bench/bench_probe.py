"""How much of a run's transport figures is the harness's: a bare Zenoh subscriber beside
a real `lasp bench` run stamps the same frames and detections the services do.

    .venv/bin/python bench/bench_probe.py [--data data/synth] [--nice -10] [--json FILE]

The report's frame transport (replayer wall -> the detector's stamp) and detection
transport (the worker's w_end -> the scorer's stamp) include the project's message
layer and each receiving service's scheduling. This runs the whole topology as
`./dev bench` does (same compose file, same defaults) and, in a process of its own,
a plain `zenoh` session subscribed to the run's frames and detections whose callback
only takes the time and keeps the payload (decoded after the run). Both stamps use
this host's wall clock, so each message gets a paired difference: what the service
adds over a bare receiver. The probe is one more subscriber (the fan-out grows by
one), which it costs the run itself: its figures are a floor, not a replay.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from lasp.launch.launcher import BenchConfig, run_bench
from lasp.launch.ports import free_port
from lasp.shared.messages import Detections, Frame, MessageError, decode
from lasp.shared.scoring.latency import stats_ms
from lasp.shared.scoring.records import parse_records
from lasp.shared.scoring.runlog import read_log

CONNECT_TIMEOUT_S = 60.0


def _retry(open_session: Callable[[], Any], endpoint: str) -> Any:
    deadline = time.monotonic() + CONNECT_TIMEOUT_S
    while True:
        try:
            return open_session()
        except Exception:
            if time.monotonic() > deadline:
                raise SystemExit(f"probe: no router at {endpoint}") from None
            time.sleep(0.2)


def probe(endpoint: str, run: str, nice: int, out: str, how: str, late_s: float) -> None:
    """Child: stamp every frame and detections sample of `run` until SIGTERM, then write
    (arrival µs, kind, key fields, sender stamp) rows to `out`.

    `how`: "bare", a plain zenoh session with a plain callback; "bus", the project's
    `Bus.on_raw` (the scorer's recorder path) with a callback that only stamps; "bus-all",
    that, also subscribed to everything else the scorer takes (ticks, stream, control)."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError as exc:
        print(f"probe: niceness {nice} refused ({exc.strerror})", file=sys.stderr)
    if late_s > 0:  # join after the services: last in the router's delivery order
        time.sleep(late_s)
    got: list[tuple[int, bytes]] = []
    keys = [f"lasp/{run}/{k}" for k in ("frames", "detections/*")]
    subs: list[Any] = []  # held until the end: a dropped subscriber may stop delivering
    if how == "bare":
        import zenoh  # the bare library: none of the project's transport

        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        session = _retry(lambda: zenoh.open(conf), endpoint)

        def stamp(sample: zenoh.Sample) -> None:
            got.append((time.time_ns() // 1000, sample.payload.to_bytes()))

        subs += [session.declare_subscriber(k, stamp) for k in keys]
        close = session.close
    else:
        from lasp.shared.bus import Bus, BusConfig

        bus = _retry(lambda: Bus(BusConfig(mode="client", connect=(endpoint,),
                                           multicast_scouting=False), run), endpoint)
        if how == "bus-all":
            keys += [f"lasp/{run}/{k}" for k in ("ticks", "stream/*", "control")]
        subs += [bus.on_raw(k, lambda _k, payload, at: got.append((at, payload))) for k in keys]
        close = bus.close
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    stop.wait()
    subs.clear()
    close()
    rows = []
    for arrival, payload in got:
        try:
            msg = decode(payload, (Frame, Detections))
        except MessageError:
            continue
        if isinstance(msg, Frame):
            rows.append([arrival, "frame", msg.scene, msg.index, msg.wall])
        else:
            rows.append([arrival, "det", msg.worker, msg.seq, msg.w_end])
    Path(out).write_text(json.dumps(rows))


def stats(x_us: np.ndarray) -> str:
    """One line of the report's delay statistics (shared/scoring/latency.py's stats_ms)."""
    st = stats_ms(x_us)
    if not st["count"]:
        return "nothing"
    return (f"n {st['count']:4d}  p50 {st['p50']:6.2f}  p95 {st['p95']:6.2f}  "
            f"p99 {st['p99']:6.2f} ms")


def compare(run_dir: Path, rows: list) -> dict:
    """Paired stamps of the services and the probe, per message."""
    records, _ = read_log(run_dir / "run.log")
    run = parse_records(records)
    probe_frame = {(r[2], r[3]): r[0] for r in rows if r[1] == "frame"}
    probe_det = {(r[2], r[3]): r[0] for r in rows if r[1] == "det"}
    det_svc, det_bare, fr_svc, fr_bare = [], [], [], []
    for recv, d in run.detections:
        bare = probe_det.get((d.worker, d.seq))
        seen = probe_frame.get((d.scene, d.index))
        if bare is not None:
            det_svc.append(recv - d.w_end)
            det_bare.append(bare - d.w_end)
        if seen is not None:
            fr_svc.append(d.w_recv - d.w_frame)
            fr_bare.append(seen - d.w_frame)
    out = {}
    for name, svc, bare in (("detection", det_svc, det_bare), ("frame", fr_svc, fr_bare)):
        s, b = np.asarray(svc, np.int64), np.asarray(bare, np.int64)
        out[name] = {"service": s, "bare": b, "added": s - b}
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/synth", help="dataroot (./dev bench writes it)")
    p.add_argument("--runs", default="runs")
    p.add_argument("--nice", type=int, default=0, help="the probe's niceness")
    p.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                   help="compose variables for the run (LASP_CPUS=0.5, ...)")
    p.add_argument("--json", metavar="FILE", help="write the per-message pairs here")
    p.add_argument("--how", nargs="+", choices=("bare", "bus", "bus-all"), default=["bare"],
                   help="probes: bare zenoh, the project's Bus.on_raw, that with the scorer's "
                   "other topics too (one process each)")
    p.add_argument("--late", type=float, default=0.0, metavar="S",
                   help="the probes subscribe S seconds after the launch (after the services)")
    p.add_argument("--probe", nargs=6, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.probe:
        probe(*args.probe[:2], int(args.probe[2]), *args.probe[3:5], float(args.probe[5]))
        return 0
    data = Path(args.data)
    if not (data / "splits.json").is_file():
        print(f"error: {data} is not a generated world: run ./dev bench once", file=sys.stderr)
        return 2
    bad = [kv for kv in args.env if "=" not in kv]
    if bad:
        print(f"error: --env wants KEY=VALUE, got {bad[0]!r}", file=sys.stderr)
        return 2
    env = dict(kv.split("=", 1) for kv in args.env)
    port = free_port()
    run = time.strftime("probe-%Y%m%d-%H%M%S")
    folder = Path(args.runs) / run
    folder.mkdir(parents=True, exist_ok=True)
    outs = {how: folder / f"probe-{how}.json" for how in args.how}
    children = {how: subprocess.Popen([sys.executable, __file__, "--probe",
                                       f"tcp/127.0.0.1:{port}", run, str(args.nice), str(out),
                                       how, str(args.late)]) for how, out in outs.items()}
    try:
        result = run_bench(BenchConfig(data=data, runs=Path(args.runs), run=run,
                                       env={**env, "LASP_ROUTER_PORT": str(port)}))
    finally:
        for child in children.values():
            child.send_signal(signal.SIGTERM)
            child.wait(120)
    status = (result.report or {}).get("outcome", {}).get("status")
    codes = {how: c.returncode for how, c in children.items()}
    if status != "complete" or any(codes.values()) or not all(o.is_file() for o in outs.values()):
        print(f"error: the run was not complete ({status}, {result.error}; probe exits "
              f"{codes}): nothing to compare", file=sys.stderr)
        return 1
    print(f"run {result.run_dir} (probe niceness {args.nice}, {len(outs)} probe(s)); "
          "stamps on this host's clock")
    pairs = {how: compare(result.run_dir, json.loads(out.read_text()))
             for how, out in outs.items()}
    for name, who in (("detection", "scorer"), ("frame", "detector")):
        print(f"{name} transport")
        first = next(iter(pairs.values()))[name]
        print(f"  {who:<16} {stats(first['service'])}")
        for how, pr in pairs.items():
            print(f"  probe {how:<10} {stats(pr[name]['bare'])}")
            print(f"  {who} - {how:<{9 - len(who) + 6}} {stats(pr[name]['added'])}")
    if args.json:
        Path(args.json).write_text(json.dumps(
            {how: {k: {kk: vv.tolist() for kk, vv in v.items()} for k, v in pr.items()}
             for how, pr in pairs.items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
