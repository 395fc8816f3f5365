"""`lasp profile record`: a platform latency profile measured from a run's log.

Run the real detector on the platform (`lasp bench` without `--profile`), then
record the per-frame compute times it achieved; the profile file can then pad a
faster machine to that platform (`--profile FILE`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("profile", help="latency profiles of platforms")
    psub = p.add_subparsers(dest="profile_command", metavar="ACTION", required=True)
    rec = psub.add_parser("record", help="measure a profile from a run log")
    rec.add_argument("--log", required=True, help="run.log of a run on the platform")
    rec.add_argument("--name", required=True, help="profile name, e.g. my-orin")
    rec.add_argument("--out", required=True, help="profile JSON to write")
    rec.add_argument("--worker", default=None, help="worker to measure (default: the only one)")
    rec.add_argument("--measure", choices=("compute", "processing"), default="compute",
                     help="compute: time inside the detector; processing: start to result sent")
    rec.set_defaults(func=_record)


def _record(args: argparse.Namespace) -> int:
    import numpy as np

    from lasp.shared.profiles import ProfileError, profile_from_latencies
    from lasp.shared.scoring.records import parse_records
    from lasp.shared.scoring.runlog import RunLogError, iter_log

    try:
        run = parse_records(iter_log(args.log))
    except RunLogError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    workers = sorted({d.worker for _, d in run.detections})
    if not workers:
        print(f"error: {args.log} holds no detections", file=sys.stderr)
        return 2
    worker = args.worker or (workers[0] if len(workers) == 1 else None)
    if worker not in workers:
        print(f"error: pass --worker, one of {', '.join(workers)}", file=sys.stderr)
        return 2
    dets = [d for _, d in run.detections if d.worker == worker]
    if args.measure == "compute":
        ms = np.array([float(d.info.get("compute_ms", np.nan)) for d in dets])
    else:
        ms = np.array([(d.w_end - d.w_start) / 1e3 for d in dets])
    desc = (f"measured by `lasp profile record` from {Path(args.log).resolve()} "
            f"({worker}, {dets[0].detector}, {args.measure} time)")
    try:
        doc = profile_from_latencies(args.name, ms, desc)
    except ProfileError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    Path(args.out).write_text(json.dumps(doc, indent=1))
    print(json.dumps({k: doc[k] for k in ("name", "median_ms", "sigma", "min_ms", "max_ms",
                                          "samples")}))
    return 0
