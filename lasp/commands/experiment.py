"""`lasp experiment --grid FILE`: a matrix of full benchmark runs, one table and plots.

Each point of the grid (CPU share x latency profile x network link x other compose
variables) is a complete `lasp bench` run; the compensators of `methods` run side by
side on each point's one detector stream. Writes experiment.json, experiment.md and
experiment.png / score_vs_fps.png / ratio.png into --out. See lasp/experiment/grid.py
for the grid format and deploy/experiments/ for examples.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "experiment",
        help="run a grid of benchmark runs (CPU share x profile x network x method)",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("grid_file", nargs="?", default=None, metavar="FILE",
                   help="experiment file (YAML or JSON), e.g. deploy/experiments/paper_table4.yaml")
    p.add_argument("--grid", default=None, help="the experiment file, as an option")
    p.add_argument("--data", default="data/synth", help="dataroot (the shipped world if missing)")
    p.add_argument("--out", default=None, help="output folder (default runs/experiments/<name>)")
    p.add_argument("--detector", default=None, choices=("lasp", "replay"),
                   help="run every point with this detector plugin (replay: the noisy-GT "
                   "stand-in, to read a result without the model; output <name>-replay)")
    p.add_argument("--dry-run", action="store_true", help="list the points and exit")
    p.add_argument("--verbose", action="store_true", help="show the launcher's log lines")
    p.set_defaults(func=_experiment)


def _experiment(args: argparse.Namespace) -> int:
    from lasp.experiment.grid import GridError, check_prerequisites, grid_summary, load_grid
    from lasp.experiment.report import table
    from lasp.experiment.run import run_experiment
    from lasp.launch.signals import Interrupted, owned_signals

    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s experiment %(message)s",
    )
    path = args.grid_file or args.grid
    if not path or (args.grid_file and args.grid and args.grid_file != args.grid):
        print("error: give one experiment file (FILE or --grid FILE)", file=sys.stderr)
        return 2
    try:
        grid = load_grid(path)
        if args.detector:
            grid.env["LASP_DETECTOR"] = args.detector
            grid.name = f"{grid.name}-{args.detector}" if args.detector == "replay" else grid.name
        if args.dry_run:
            print(grid_summary(grid))
            return 0
        check_prerequisites(grid)
    except GridError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    data = Path(args.data)
    if not (data / "splits.json").is_file():
        if data.exists() and any(data.iterdir()):
            print(f"error: {data} exists but is not a dataroot (no splits.json)", file=sys.stderr)
            return 2
        from lasp.commands.bench import BENCH_WORLD
        from lasp.shared.synth.generate import SynthConfig, generate

        print(f"generating the synthetic world in {data} ({BENCH_WORLD})", file=sys.stderr)
        generate(SynthConfig(out=str(data), **BENCH_WORLD), progress=True)
    out = Path(args.out) if args.out else Path("runs") / "experiments" / grid.name

    def progress(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    with owned_signals():
        try:
            result = run_experiment(grid, data, out, progress=progress)
        except GridError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        except Interrupted as exc:
            print(f"error: stopped by {exc.name}; the points done so far are in "
                  f"{out / 'experiment.json'}", file=sys.stderr)
            return exc.exit_code
    print()
    print(table(result))
    skipped = [f"{p['id']} ({p['error']})" for p in result["points"]
               if p["status"] == "skipped"]
    if skipped:
        print(f"{len(skipped)} points not run yet: {'; '.join(skipped)}")
    bad = [f"{p['id']} ({p['status']})" for p in result["points"]
           if p["status"] not in ("ok", "skipped")]
    print(f"\nexperiment: {out / 'experiment.md'} (experiment.json and plots beside it)")
    if bad:
        print(f"{len(bad)} of {len(result['points'])} points did not complete: {', '.join(bad)}")
        return 1
    return 0
