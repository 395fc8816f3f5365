"""Soak: does any service's memory grow over a long run? (target: < 0.05 MB/s each)

Runs `lasp bench --detector replay` for `--duration` seconds of playback (the
replayer loops its scene list enough times; the loop is set in a copy of the
compose file, so nothing in the repo changes), samples the RSS and CPU of every
service process (from `<run>/pids.json`, each with its descendants) every
`--interval` seconds, then stops the run (SIGINT to the launcher, which stops its
services) and reports each service's RSS slope over the samples after `--warmup`
(least squares, MB/s) as a table and as JSON. The run's final scoring is not part
of the soak: it happens once, after the run. The soak is about memory, not scores:
looped playback repeats each (scene, t), so the final report drops the repeats as
duplicates (and its outcome says partial).

    .venv/bin/python bench/soak.py --duration 540 --out /tmp/soak.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
TARGET_MB_S = 0.05
PAGE_MB = os.sysconf("SC_PAGE_SIZE") / 2**20
TICK_S = 1 / os.sysconf("SC_CLK_TCK")


@dataclass
class Series:
    """One service's samples: seconds since the first sample, RSS (MB), CPU seconds."""

    t: list[float] = field(default_factory=list)
    rss: list[float] = field(default_factory=list)
    cpu: list[float] = field(default_factory=list)

    def summary(self, warmup_s: float) -> dict:
        t, rss, cpu = (np.asarray(x, np.float64) for x in (self.t, self.rss, self.cpu))
        keep = t >= warmup_s
        if keep.sum() < 3:
            return {"samples": len(t), "slope_mb_s": None}
        tk, rk, ck = t[keep], rss[keep], cpu[keep]
        slope = float(np.polyfit(tk, rk, 1)[0])
        half = len(tk) // 2  # CPU share of the first and second half of the measured span

        def share(a: slice) -> float:
            span = tk[a][-1] - tk[a][0]
            return float((ck[a][-1] - ck[a][0]) / span * 100) if span > 0 else math.nan

        return {
            "samples": int(keep.sum()),
            "span_s": round(float(tk[-1] - tk[0]), 1),
            "rss_start_mb": round(float(rk[0]), 1),
            "rss_end_mb": round(float(rk[-1]), 1),
            "rss_max_mb": round(float(rk.max()), 1),
            "slope_mb_s": round(slope, 4),
            "cpu_first_half_pct": round(share(slice(0, half + 1)), 1),
            "cpu_second_half_pct": round(share(slice(half, None)), 1),
            "ok": abs(slope) < TARGET_MB_S,
        }


def _proc_table() -> dict[int, tuple[int, float, float]]:
    """pid -> (parent pid, RSS MB, CPU seconds) of every process now."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "
        ppid, utime, stime, rss = int(fields[1]), int(fields[11]), int(fields[12]), int(fields[21])
        out[int(d)] = (ppid, rss * PAGE_MB, (utime + stime) * TICK_S)
    return out


def _tree(pid: int, table: dict[int, tuple[int, float, float]]) -> tuple[float, float] | None:
    """RSS (MB) and CPU seconds of `pid` and all its descendants, None if it is gone."""
    if pid not in table:
        return None
    children: dict[int, list[int]] = {}
    for p, (pp, _, _) in table.items():
        children.setdefault(pp, []).append(p)
    rss = cpu = 0.0
    todo = [pid]
    while todo:
        p = todo.pop()
        rss += table[p][1]
        cpu += table[p][2]
        todo += children.get(p, [])
    return rss, cpu


def soak_compose(loops: int, out: Path) -> Path:
    """A copy of the repo's compose file whose replayer loops `loops` times (relative
    host paths made absolute, since the copy lives elsewhere)."""
    doc = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    for svc in doc["services"].values():
        svc["volumes"] = [_absolute(v) if isinstance(v, str) else v
                          for v in svc.get("volumes") or []]
    doc["services"]["replayer"]["command"] += ["--loop", str(loops)]
    path = out / "soak-compose.yml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _absolute(volume: str) -> str:
    return volume.replace(":-./", f":-{REPO}/") if not volume.startswith("./") else (
        f"{REPO}/{volume[2:]}")


def pass_seconds(data: Path, split: str, rate: float) -> float:
    """Seconds one pass over the split's scenes takes (plus the replayer's scene gaps)."""
    from lasp.shared.data.reader import Dataset

    ds = Dataset(data, split=split)
    play = sum((s.frames[-1].timestamp - s.frames[0].timestamp) / 1e6 for s in ds.scenes)
    return play / rate + 0.5 * len(ds.scenes)


def run(args: argparse.Namespace) -> dict:
    runs = Path(args.runs).resolve()
    run_id = args.run or time.strftime("soak-%Y%m%d-%H%M%S")
    run_dir = runs / run_id
    run_dir.mkdir(parents=True, exist_ok=True)
    loops = math.ceil((args.duration + args.lead) / pass_seconds(Path(args.data), "val",
                                                                  args.rate)) + 1
    compose = soak_compose(loops, run_dir)
    cmd = [sys.executable, "-m", "lasp.cli", "bench", "--detector", "replay",
           "--data", str(args.data), "--runs", str(runs), "--run", run_id,
           "--compose", str(compose), "--rate", f"{args.rate:g}",
           "--timeout", str(args.duration + args.lead + 600)]
    print(f"soak: {' '.join(cmd)} (replayer --loop {loops})", file=sys.stderr)
    with open(run_dir / "soak-bench.log", "wb") as log:
        bench = subprocess.Popen(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    series: dict[str, Series] = {}
    try:
        pids = _await_pids(run_dir / "pids.json", bench, args.lead)
        t0 = time.monotonic()
        while time.monotonic() - t0 < args.duration and bench.poll() is None:
            pids = _read_pids(run_dir / "pids.json") or pids
            table, now = _proc_table(), time.monotonic() - t0
            for name, pid in pids.items():
                got = _tree(int(pid), table)
                if got is not None:
                    s = series.setdefault(name, Series())
                    s.t.append(now)
                    s.rss.append(got[0])
                    s.cpu.append(got[1])
            time.sleep(args.interval)
    finally:
        ended_early = bench.poll() is not None
        if not ended_early:
            bench.send_signal(signal.SIGINT)  # the launcher stops its services
        try:
            bench.wait(180)
        except subprocess.TimeoutExpired:
            bench.kill()
            bench.wait()
    services = {n: s.summary(args.warmup) for n, s in series.items()}
    return {
        "command": cmd,
        "loops": loops,
        "duration_s": args.duration,
        "interval_s": args.interval,
        "warmup_s": args.warmup,
        "run_dir": str(run_dir),
        "bench_ended_before_duration": ended_early,
        "target_mb_s": TARGET_MB_S,
        "services": services,
        "all_ok": all(v.get("ok") for v in services.values() if v.get("slope_mb_s") is not None),
    }


def _await_pids(path: Path, bench: subprocess.Popen, lead_s: float) -> dict:
    """The services' pids once every one has started (pids.json stops growing), then
    `lead_s` more seconds for the replayer to begin playing."""
    last, stable_since = None, time.monotonic()
    while True:
        if bench.poll() is not None:
            raise RuntimeError(f"lasp bench exited with {bench.returncode} before the run began")
        pids = _read_pids(path)
        if pids != last:
            last, stable_since = pids, time.monotonic()
        elif pids and "replayer" in pids and time.monotonic() - stable_since > 2:
            time.sleep(lead_s)
            return pids
        time.sleep(0.5)


def _read_pids(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):  # not written yet, or caught mid-write
        return None


def table(result: dict) -> str:
    head = ("| service | samples | RSS start (MB) | RSS end (MB) | RSS max (MB) | slope (MB/s) "
            "| CPU 1st half (%) | CPU 2nd half (%) | < target |")
    lines = [head, "|" + "---|" * 9]
    for name, s in sorted(result["services"].items()):
        if s.get("slope_mb_s") is None:
            lines.append(f"| {name} | {s['samples']} | (exited) | | | | | | |")
            continue
        lines.append(
            f"| {name} | {s['samples']} | {s['rss_start_mb']} | {s['rss_end_mb']} | "
            f"{s['rss_max_mb']} | {s['slope_mb_s']:+.4f} | {s['cpu_first_half_pct']} | "
            f"{s['cpu_second_half_pct']} | {'yes' if s['ok'] else '**no**'} |")
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=540.0, help="seconds of sampling")
    p.add_argument("--interval", type=float, default=5.0, help="seconds between samples")
    p.add_argument("--warmup", type=float, default=60.0,
                   help="seconds of samples left out of the slope (start-up, first pass)")
    p.add_argument("--lead", type=float, default=5.0,
                   help="seconds between the last service starting and the first sample")
    p.add_argument("--data", default=str(REPO / "data" / "synth"), help="dataroot (val split)")
    p.add_argument("--rate", type=float, default=1.0, help="playback rate")
    p.add_argument("--runs", default="/tmp/lasp-soak", help="folder of run folders")
    p.add_argument("--run", default=None, help="run id (default soak-<time>)")
    p.add_argument("--out", default=None, help="JSON result (default <run>/soak.json)")
    args = p.parse_args()
    result = run(args)
    out = Path(args.out) if args.out else Path(result["run_dir"]) / "soak.json"
    out.write_text(json.dumps(result, indent=1))
    print(table(result))
    print(f"\n{'every service under' if result['all_ok'] else 'NOT every service under'} "
          f"{TARGET_MB_S} MB/s; JSON: {out}")
    return 0 if result["all_ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
