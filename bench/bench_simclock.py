"""Wall seconds per data second: the simulated clock against the wall clock.

Runs `lasp bench` (every service its own process, the compose topology) once per clock
on the same world and detector and reports, per run, the wall seconds the playback took
(the replayer's "playing" line to its end of stream, from its log) and the whole run took
(launcher start to report), each divided by the data seconds played (the report's
`played_s`). On the wall clock playback is real time by construction (about 1.0 at rate
1); the simulated clock runs as fast as the services compute, so its figure is what the
lockstep costs: rounds over the bus, the compensators' and the scorer's work, and the
detector's compute (with `--detector lasp`, the model's real inference per taken frame).

    .venv/bin/python bench/bench_simclock.py                      # stand-in, both clocks
    .venv/bin/python bench/bench_simclock.py --detector lasp --out /tmp/simclock.json

The world (BENCH_WORLD of `lasp bench`: 6 scenes, the 2 val ones played) is generated
into `--data` if missing. Figures depend on the host's load: state it with them.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import statistics
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
STAMP = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) ")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _stamp(line: str) -> float:
    m = STAMP.match(line)
    if m is None:
        raise ValueError(f"no timestamp in {line!r}")
    return datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()


def playback_seconds(replayer_log: Path) -> float:
    """Wall seconds from the first scene starting to play to the end of stream."""
    lines = replayer_log.read_text(errors="replace").splitlines()
    start = next(_stamp(x) for x in lines if " playing " in x)
    end = next(_stamp(x) for x in reversed(lines) if " end of stream: " in x)
    return end - start


def one_run(data: Path, runs: Path, clock: str, detector: str, timeout_s: float,
            seed: int = 0) -> dict:
    """One `lasp bench` run on `clock` (profile draws of `seed`): its figures (and whether
    it was complete)."""
    from lasp.launch.launcher import BenchConfig, run_bench

    run = f"simspeed-{clock}-{detector}-{seed}-{int(time.time())}"
    env = {"LASP_ROUTER_PORT": str(_free_port()), "LASP_DETECTOR": detector,
           "LASP_CLOCK": clock, "LASP_SEED": str(seed)}
    t0 = time.monotonic()
    result = run_bench(BenchConfig(data=data, runs=runs, run=run, env=env, timeout_s=timeout_s))
    total_s = time.monotonic() - t0
    report = result.report or {}
    data_s = float(report.get("played_s") or 0.0)
    playback_s = playback_seconds(result.run_dir / "logs" / "replayer.log")
    return {
        "clock": clock, "detector": detector, "run": run, "seed": seed,
        "complete": not result.problems(),
        "problems": result.problems(),
        "data_s": round(data_s, 3), "playback_wall_s": round(playback_s, 3),
        "total_wall_s": round(total_s, 3),
        "playback_wall_per_data_s": round(playback_s / data_s, 4) if data_s else None,
        "total_wall_per_data_s": round(total_s / data_s, 4) if data_s else None,
        "online_mAP": {m: e["online"]["mAP"] for m, e in report.get("methods", {}).items()},
        "offline_mAP": report.get("offline", {}).get("detector-0", {}).get("mAP"),
    }


def agreement(sim: list[dict], wall: list[dict]) -> list[str]:
    """Per method: online mAP on each clock (mean ± sd, range) and whether the simulated
    runs' mean lies within the wall-clock runs' range widened by their sd; last, the
    worker's offline mAP (which frames it took)."""
    lines = ["| method | wall mean ± sd | wall range | sim mean ± sd | sim range | sim in wall "
             "spread |", "|---|---|---|---|---|---|"]
    for method in [*sorted(wall[0]["online_mAP"]), "offline"]:
        w = [r["offline_mAP"] if method == "offline" else r["online_mAP"][method] for r in wall]
        s = [r["offline_mAP"] if method == "offline" else r["online_mAP"][method] for r in sim]
        sd = statistics.stdev(w) if len(w) > 1 else 0.0
        inside = min(w) - sd <= statistics.fmean(s) <= max(w) + sd
        lines.append(f"| {method} | {statistics.fmean(w):.4f} ± {sd:.4f} | "
                     f"{min(w):.4f}-{max(w):.4f} | {statistics.fmean(s):.4f} ± "
                     f"{statistics.stdev(s) if len(s) > 1 else 0.0:.4f} | "
                     f"{min(s):.4f}-{max(s):.4f} | {'yes' if inside else 'no'} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "lasp-bench-world",
                   help="world to play (the bench world is generated here if missing)")
    p.add_argument("--detector", default="replay", help="replay (the stand-in) or lasp")
    p.add_argument("--clocks", default="sim,wall", help="comma-separated: sim, wall")
    p.add_argument("--timeout", type=float, default=900.0, help="seconds per run")
    p.add_argument("--repeat", type=int, default=1,
                   help="runs per clock; with 2 or more, also the agreement table: each "
                   "method's online mAP on both clocks, mean, sd and range")
    p.add_argument("--seeds", default="0", help="comma-separated seeds of the latency draws, "
                   "taken in turn by the repeats (LASP_SEED; both clocks get the same ones)")
    p.add_argument("--out", type=Path, default=None, help="also write the figures as JSON")
    args = p.parse_args(argv)
    sys.path.insert(0, str(REPO))
    if not (args.data / "splits.json").is_file():
        from lasp.commands.bench import BENCH_WORLD
        from lasp.shared.synth.generate import SynthConfig, generate

        print(f"generating {args.data} ({BENCH_WORLD})", file=sys.stderr)
        generate(SynthConfig(out=str(args.data), **BENCH_WORLD), progress=False)
    rows = []
    with tempfile.TemporaryDirectory(prefix="simclock-") as runs:
        seeds = [int(x) for x in args.seeds.split(",")]
        for i in range(args.repeat):
            for clock in args.clocks.split(","):
                rows.append(one_run(args.data, Path(runs), clock.strip(), args.detector,
                                    args.timeout, seeds[i % len(seeds)]))
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    load = os.getloadavg()
    print("| clock | detector | data s | playback wall s | per data s | whole run wall s "
          "| per data s | complete |\n|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['clock']} | {r['detector']} | {r['data_s']:.1f} | {r['playback_wall_s']:.1f} "
              f"| {r['playback_wall_per_data_s']} | {r['total_wall_s']:.1f} "
              f"| {r['total_wall_per_data_s']} | {r['complete']} |")
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["clock"], []).append(r)
    if {"sim", "wall"} <= set(by):
        def mean(clock: str, key: str) -> float:
            return statistics.fmean(r[key] for r in by[clock])

        play = mean("wall", "playback_wall_s") / mean("sim", "playback_wall_s")
        whole = mean("wall", "total_wall_s") / mean("sim", "total_wall_s")
        print(f"\nplayback: the simulated clock is {play:.1f}x faster than the wall clock; "
              f"whole run {whole:.1f}x (means of {args.repeat} run(s) per clock)")
        if args.repeat >= 2:
            print("", *agreement(by["sim"], by["wall"]), sep="\n")
    print(f"host: {os.cpu_count()} CPUs, load average "
          f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}")
    if args.out:
        args.out.write_text(json.dumps({"rows": rows, "loadavg": load,
                                        "cpus": os.cpu_count()}, indent=1) + "\n")
    return 0 if all(r["complete"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
