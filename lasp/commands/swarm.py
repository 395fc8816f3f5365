"""`lasp swarm up / down / report`: the topology of docker-compose.yml on Docker Swarm.

`up` writes the stack file generated from docker-compose.yml (lasp/experiment/stack.py;
the same variables as compose: LASP_DETECTOR, LASP_CPUS, LASP_DATA_HOST, ...), makes the
Zenoh secrets once, labels the node of a single-node swarm lasp.role=edge when no node
has the label, and runs `docker stack deploy --resolve-image never` (the local images).
`report` waits for the scorer (the stack's one-shot job) and prints the report's
summary; `down` runs `docker stack rm` and waits until the stack is gone.
Plain `docker stack` commands do the same on the written file (docs/deploy.md).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from . import error

STATE = Path(".cache") / "swarm"  # under the compose file's folder: stack files, secrets


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("swarm", help="run docker-compose.yml's topology as a Docker Swarm stack")
    psub = p.add_subparsers(dest="swarm_command", metavar="ACTION", required=True)

    def common(q: argparse.ArgumentParser) -> None:
        q.add_argument("--stack", default="lasp", help="stack name (default lasp)")
        q.add_argument("--compose", default=None,
                       help="the compose file (default: the repo's docker-compose.yml)")
        q.add_argument("--dir", default=None,
                       help="where the stack file and the Zenoh secrets are kept "
                       "(default .cache/swarm beside the compose file)")

    up = psub.add_parser("up", help="generate the stack file and docker stack deploy it")
    common(up)
    up.add_argument("--services", default=None,
                    help="comma-separated services to deploy (default: all of the file's)")
    up.add_argument("--without", default="",
                    help="comma-separated services to leave out, e.g. grafana")
    up.add_argument("--dry-run", action="store_true",
                    help="write the stack file and print its path; deploy nothing")
    up.set_defaults(func=_up)

    down = psub.add_parser("down", help="docker stack rm, and wait until it is gone")
    common(down)
    down.set_defaults(func=_down)

    rep = psub.add_parser("report", help="wait for the scorer and print the run's report")
    common(rep)
    rep.add_argument("--timeout", type=float, default=900.0,
                     help="seconds to wait for the scorer (default 900)")
    rep.add_argument("--json", action="store_true", help="print the whole report.json")
    rep.set_defaults(func=_report)


def _paths(args: argparse.Namespace) -> tuple[Path, Path]:
    from lasp.experiment.compose import DEFAULT_COMPOSE

    compose = Path(args.compose).resolve() if args.compose else DEFAULT_COMPOSE
    return compose, Path(args.dir).resolve() if args.dir else compose.parent / STATE


def _up(args: argparse.Namespace) -> int:
    from lasp.experiment import stack as st
    from lasp.experiment.compose import ComposeError, load_compose

    compose, state = _paths(args)
    try:
        names = (args.services.split(",") if args.services
                 else list(load_compose(compose, dict(os.environ))["services"]))
        without = {x for x in args.without.split(",") if x}
        names = [n for n in names if n and n not in without]
        secret_files = st.make_secrets(state)
        doc = st.stack_doc(compose, secret_files=secret_files, services=names)
    except (ComposeError, OSError) as exc:
        return error(str(exc))
    out = state / f"{args.stack}.yml"
    out.write_text(st.render(doc, compose))
    if args.dry_run:
        print(out)
        return 0
    try:
        node_state, manager = st.swarm_state()
        if node_state != "active" or not manager:
            return error(f"this engine is not a swarm manager (state {node_state or '?'}): "
                         "docker swarm init --advertise-addr <address>, e.g. 127.0.0.1")
        labelled = st.ensure_edge_node()
        if labelled:
            print(f"labelled the only node {labelled[:12]} {st.EDGE_LABEL}={st.EDGE}")
        st.deploy(out, args.stack)
    except st.SwarmError as exc:
        return error(str(exc))
    print(f"deployed stack {args.stack} from {out} ({len(names)} services); "
          f"`lasp swarm report --stack {args.stack}` waits for its report")
    return 0


def _down(args: argparse.Namespace) -> int:
    from lasp.experiment import stack as st

    try:
        took = st.remove(args.stack)
    except st.SwarmError as exc:
        return error(str(exc))
    print(f"stack {args.stack} removed in {took:.1f} s")
    return 0


def _report(args: argparse.Namespace) -> int:
    import yaml

    from lasp.experiment import stack as st

    _, state = _paths(args)
    stack_file = state / f"{args.stack}.yml"
    try:
        doc = yaml.safe_load(stack_file.read_text())
        path = st.report_path(doc)
        ended = st.wait_scorer(args.stack, args.timeout)
    except OSError as exc:
        return error(f"{stack_file}: {exc.strerror} (was the stack deployed by `lasp swarm up`?)")
    except st.SwarmError as exc:
        return error(str(exc))
    if not path.is_file():
        return error(f"the scorer ended ({ended}) without a report at {path}")
    report = json.loads(path.read_text())
    outcome = report.get("outcome") or {}
    status = outcome.get("status")
    if args.json:
        print(json.dumps(report, indent=1))
    if status != "complete":  # the reasons, never a table of a broken run
        print(f"error: {path}: the run is {status} (scorer: {ended}):", file=sys.stderr)
        for why in outcome.get("reasons") or []:
            print(f"  - {why}", file=sys.stderr)
        return 1
    if not args.json:
        from lasp.shared.scoring.report import format_table

        print(f"{path}: complete (scorer: {ended})\n")
        print(format_table(report))
    return 0
