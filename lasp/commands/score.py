"""`lasp score --log FILE`: re-score a run from its durable log (the live scorer's numbers)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lasp.shared.settings import GRACE_MS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("score", help="re-score a run from its run log")
    p.add_argument("--log", required=True, help="run.log written by the scorer")
    p.add_argument("--data", default=None, help="dataroot (default: the one in the log)")
    p.add_argument("--grace-ms", type=float, default=None, help="default: the run's")
    p.add_argument("--out", default=None, help="report folder (default: beside the log)")
    p.set_defaults(func=_score)


def _score(args: argparse.Namespace) -> int:
    from lasp.shared.data.errors import DatasetError
    from lasp.shared.data.reader import Dataset
    from lasp.shared.scoring.report import format_table, skipped_line
    from lasp.shared.scoring.run import score_and_report
    from lasp.shared.scoring.runlog import RunLogError, iter_log, meta_of

    try:
        meta = meta_of(iter_log(args.log))
        data = args.data or meta.get("dataroot")
        if not data:
            print("error: the log names no dataroot; pass --data", file=sys.stderr)
            return 2
        ds = Dataset(data)
    except (RunLogError, DatasetError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    grace = args.grace_ms if args.grace_ms is not None else float(meta.get("grace_ms", GRACE_MS))
    out = Path(args.out) if args.out else Path(args.log).parent
    report = score_and_report(Path(args.log), ds, grace, out)
    if warning := skipped_line(report):
        print(f"warning: {warning}", file=sys.stderr)
    print(format_table(report))
    print(f"\nreport: {out / 'report.md'}")
    return 0
