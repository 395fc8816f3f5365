"""`lasp compose cpus SHARE` and `lasp compose methods`: the detector container at
another CPU share; the compensators written from the registry.

docker-compose.yml states the detector's 1 CPU as a CFS quota with a 10 ms period in
literal numbers (compose v1 and v2 read an interpolated quota differently). This
writes docker-compose.override.yml, which `docker compose up` merges by itself, with
the quota of SHARE and the detector's LASP_CPUS to match (it refuses any other).

`methods` writes docker-compose.yml's compensator services, the replayer's `--wait-for`
and `depends_on`, deploy/prometheus/prometheus.yml's targets and deploy/kubernetes/ from
shared/compensation/registry.py (lasp/launch/methods.py); `--check` writes nothing and
exits 1 naming the stale files.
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
    methods = psub.add_parser("methods", help="write the compensator services, Prometheus "
                              "targets and Kubernetes tree from the compensation registry")
    methods.add_argument("--check", action="store_true",
                         help="write nothing; exit 1 naming the files that are stale")
    methods.set_defaults(func=_methods)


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


def _methods(args: argparse.Namespace) -> int:
    from lasp.engines import kube
    from lasp.launch import methods
    from lasp.launch.compose import DEFAULT_COMPOSE, ComposeError

    tree = DEFAULT_COMPOSE.parent / "deploy" / "kubernetes"
    try:
        files = methods.rendered()
        if args.check:  # the Kubernetes tree as rendered from the compose file on disk
            tree_files = {tree / n: t for n, t in kube.render_tree(DEFAULT_COMPOSE, {}).items()}
            stale = [p for p, text in {**files, **tree_files}.items()
                     if not p.is_file() or p.read_text() != text]
            for p in stale:
                print(f"stale: {p} (`lasp compose methods` writes it)", file=sys.stderr)
            return 1 if stale else 0
        for path, text in files.items():
            path.write_text(text)
        kube.write_tree(tree, kube.render_tree(DEFAULT_COMPOSE, {}))
    except (ComposeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {', '.join(str(p) for p in files)} and {tree} from the registry's "
          f"{len(methods.METHODS)} methods")
    return 0
