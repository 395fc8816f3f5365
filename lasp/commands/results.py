"""`lasp results noisy-gt`: a stand-in detector's results file from ground truth plus noise."""

from __future__ import annotations

import argparse
import json
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("results", help="make detection-results files")
    rsub = p.add_subparsers(dest="results_command", metavar="ACTION", required=True)
    n = rsub.add_parser(
        "noisy-gt",
        help="ground truth with detector-like noise, misses and "
        "false alarms (labelled as such; not a detector)",
    )
    n.add_argument("--data", required=True)
    n.add_argument("--out", required=True)
    n.add_argument("--seed", type=int, default=0)
    n.add_argument("--scenes", default=None, help="comma-separated scene names (default: all)")
    n.set_defaults(func=_noisy)
    pub = rsub.add_parser(
        "publish",
        help="write docs/results.md from experiment folders (their tables, plots, commands)",
    )
    pub.add_argument("experiments", nargs="+", help="experiment folders (runs/experiments/NAME)")
    pub.add_argument("--out", default="docs/results.md", help="the page to write")
    pub.add_argument("--reading", default=None,
                     help="a Markdown file of prose put after the tables (the reading)")
    pub.set_defaults(func=_publish)


def _noisy(args: argparse.Namespace) -> int:
    from ..shared.data.errors import DatasetError
    from ..shared.detectors.noisy_gt import write_noisy_results

    try:
        meta = write_noisy_results(
            args.data,
            args.out,
            seed=args.seed,
            scenes=args.scenes.split(",") if args.scenes else None,
            progress=sys.stderr.isatty(),
        )
    except DatasetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"out": args.out, **meta}))
    return 0


def _publish(args: argparse.Namespace) -> int:
    from pathlib import Path

    from ..experiment.publish import PublishError, publish

    try:
        written = publish([Path(e) for e in args.experiments], Path(args.out),
                          Path(args.reading) if args.reading else None)
    except PublishError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out} ({len(written)} plots beside it)")
    return 0
