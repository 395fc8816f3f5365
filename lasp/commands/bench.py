"""`lasp bench`: the full streaming benchmark, every service its own process, one table.

With no arguments it generates the shipped synthetic world if it is missing and
runs on its val scenes with the default detector: the LASP model of the shipped
checkpoint (deploy/models/lasp_small.pt) on one CPU under an Orin-like latency
profile. `--detector replay` serves the noisy-GT stand-in instead.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from lasp.arguments import add_passed_on, checked
from lasp.shared.settings import SETTINGS, playback_rate, seconds

if TYPE_CHECKING:
    from lasp.launch.launcher import BenchResult

BENCH_WORLD = {"scenes": 6, "seed": 0, "split_val": 1 / 3}
# the services' own settings, passed on to the topology as their variables (unset: the
# compose file's default): the same flag, check, choices and help as the service's
PASSED_ON = {env: SETTINGS[env] for env in (
    "LASP_CPUS", "LASP_PROFILE", "LASP_RATE", "LASP_SPLIT", "LASP_GRACE_MS", "LASP_DETECTOR",
    "LASP_CHECKPOINT", "LASP_PRECISION", "LASP_CLOCK", "LASP_SIM_LATENCY", "LASP_SIM_FACTOR")}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run the streaming benchmark (the compose topology, locally)")
    p.add_argument("--data", default="data/synth", help="dataroot (generated if missing)")
    p.add_argument("--runs", default="runs", help="folder of run folders")
    p.add_argument("--run", default=None, help="run id (default bench-<time>)")
    p.add_argument("--compose", default=None, help="compose file (default: the repo's)")
    add_passed_on(p, PASSED_ON["LASP_CPUS"])
    add_passed_on(p, PASSED_ON["LASP_PROFILE"])
    add_passed_on(p, PASSED_ON["LASP_RATE"], type=checked(_rate_or_auto), extra_help=(
        "; or auto: slower than real time where the profile is faster than this host's "
        "measured compute (time dilation; latencies stay the profile's in data time)"))
    add_passed_on(p, PASSED_ON["LASP_SPLIT"])
    add_passed_on(p, PASSED_ON["LASP_GRACE_MS"])
    add_passed_on(p, PASSED_ON["LASP_DETECTOR"])
    add_passed_on(p, PASSED_ON["LASP_CHECKPOINT"], extra_help="; a host path is fine")
    add_passed_on(p, PASSED_ON["LASP_PRECISION"])
    add_passed_on(p, PASSED_ON["LASP_CLOCK"])
    add_passed_on(p, PASSED_ON["LASP_SIM_LATENCY"])
    add_passed_on(p, PASSED_ON["LASP_SIM_FACTOR"])
    p.add_argument("--external-detector", default=None, metavar="NAME",
                   help="leave the detector out: a program of your own (lasp.client) joins as "
                   "worker NAME and the replayer waits for it; the router listens on "
                   "LASP_ROUTER_PORT (default 7447 then)")
    p.add_argument(
        "--env", action="append", default=[], metavar="KEY=VALUE", help="any other compose variable"
    )
    p.add_argument("--timeout", type=checked(seconds), default=900.0,
                   help="seconds before giving up")
    p.set_defaults(func=_bench)


def _rate_or_auto(v: str) -> float | str:
    return "auto" if str(v).strip().lower() == "auto" else playback_rate(v)


def _auto_rate(args: argparse.Namespace) -> float:
    """The playback rate `--rate auto` picks for this profile and checkpoint on this host."""
    from lasp.experiment.dilation_plan import auto_dilation

    env = {"LASP_DETECTOR": args.detector or "lasp",
           **({"LASP_CHECKPOINT": args.checkpoint} if args.checkpoint else {}),
           **({"LASP_PRECISION": args.precision} if args.precision else {})}
    chosen = auto_dilation(args.profile or "orin", env, 1, {},
                           progress=lambda line: print(line, file=sys.stderr))
    print(f"--rate auto: {chosen.describe()}", file=sys.stderr)
    return chosen.rate


def _bench(args: argparse.Namespace) -> int:
    from lasp.launch.compose import DEFAULT_COMPOSE, ComposeError
    from lasp.launch.launcher import BenchConfig, run_bench
    from lasp.launch.signals import Interrupted, owned_signals

    logging.basicConfig(level=logging.INFO, format="%(asctime)s bench %(message)s")
    data = Path(args.data)
    if not (data / "splits.json").is_file():
        if data.exists() and any(data.iterdir()):
            print(
                f"error: {data} exists but is not a generated world (no splits.json)",
                file=sys.stderr,
            )
            return 2
        from lasp.shared.synth.generate import SynthConfig, generate

        print(f"generating the synthetic world in {data} ({BENCH_WORLD})", file=sys.stderr)
        generate(SynthConfig(out=str(data), **BENCH_WORLD), progress=True)
    if args.rate == "auto":
        args.rate = _auto_rate(args)
    if args.checkpoint:  # the services run elsewhere: an absolute path
        args.checkpoint = str(Path(args.checkpoint).resolve())
    env = {}
    for key, setting in PASSED_ON.items():
        val = getattr(args, setting.dest)
        if val is not None:
            env[key] = f"{val:g}" if isinstance(val, float) else str(val)
    for item in args.env:
        if "=" not in item:
            print(f"error: --env wants KEY=VALUE, got {item!r}", file=sys.stderr)
            return 2
        k, v = item.split("=", 1)
        env[k] = v
    if args.external_detector and env.get("LASP_CLOCK") == "sim":
        print("error: --clock sim needs every member of the barrier to speak it; an external "
              "detector (lasp.client) does not", file=sys.stderr)
        return 2
    if args.external_detector:  # the client needs a known endpoint (lasp.client's default)
        env.setdefault("LASP_ROUTER_PORT", "7447")
    cfg = BenchConfig(
        data=data,
        runs=Path(args.runs),
        run=args.run or time.strftime("bench-%Y%m%d-%H%M%S"),
        compose=Path(args.compose) if args.compose else DEFAULT_COMPOSE,
        env=env,
        timeout_s=args.timeout,
        external_detector=args.external_detector,
    )
    if cfg.external_detector:
        print(f"external detector {cfg.external_detector}: connect it to "
              f"tcp/127.0.0.1:{env['LASP_ROUTER_PORT']} with run {cfg.run!r}; the replayer "
              "waits for it before playing (up to 120 s)", file=sys.stderr)
    with owned_signals():
        try:
            result = run_bench(cfg)
        except Interrupted as exc:
            print(f"error: stopped by {exc.name} before the run started", file=sys.stderr)
            return exc.exit_code
        except ComposeError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        return _verdict(result)


def _verdict(result: BenchResult) -> int:
    """The table of a complete run (exit 0); else the reasons, and a non-zero exit:
    128 + the signal if the launcher was stopped by one, 1 for a run that went wrong."""
    from lasp.shared.scoring.report import format_table

    for note in result.notes:
        print(f"note: {note}", file=sys.stderr)
    problems = result.problems()
    if problems:
        print(f"error: run {result.run_dir.name} is not complete:", file=sys.stderr)
        for why in problems:
            print(f"  - {why}", file=sys.stderr)
        where = result.run_dir / ("report.md" if result.report else "logs")
        print(f"see {where} (logs in {result.run_dir / 'logs'})", file=sys.stderr)
        return 128 + result.interrupted if result.interrupted else 1
    r = result.report
    print()
    if r.get("detector"):
        print(f"detector: {r['detector']}")
    print(format_table(r))
    print(f"\nreport: {result.run_dir / 'report.md'} (plots and report.json beside it)")
    return 0
