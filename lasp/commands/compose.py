"""`lasp compose cpus SHARE`: the detector container at another CPU share.

docker-compose.yml states the detector's 1 CPU as a CFS quota with a 10 ms period in
literal numbers (compose v1 and v2 read an interpolated quota differently). This
writes docker-compose.override.yml, which `docker compose up` merges by itself, with
the quota of SHARE and the detector's LASP_CPUS to match (it refuses any other).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compose", help="helpers for docker-compose.yml (the detector's CPU share)")
    psub = p.add_subparsers(dest="compose_command", metavar="ACTION", required=True)
    cpus = psub.add_parser("cpus", help="write the override file for a detector CPU share")
    cpus.add_argument("share", help="CPU share in cores, e.g. 0.5; unlimited or 0 = no limit")
    cpus.add_argument("--out", default=None,
                      help="file to write (default: docker-compose.override.yml beside the "
                      "repo's docker-compose.yml)")
    cpus.set_defaults(func=_cpus)


def _cpus(args: argparse.Namespace) -> int:
    from lasp.launch.compose import DEFAULT_COMPOSE, OVERRIDE, ComposeError, cpu_override

    try:
        text = cpu_override(args.share)
    except ComposeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else DEFAULT_COMPOSE.parent / OVERRIDE
    try:
        out.write_text(text)
    except OSError as exc:
        print(f"error: cannot write {out}: {exc.strerror}", file=sys.stderr)
        return 2
    print(f"wrote {out}: docker compose up now runs the detector at {args.share} CPUs")
    return 0
