"""`lasp swarm up / down / report`: the topology of docker-compose.yml on Docker Swarm.

This module parses and prints; the runs themselves are lasp/engines/swarm_run.py.

`up` writes the stack file generated from docker-compose.yml (lasp/engines/stack.py;
the same variables as compose: LASP_DETECTOR, LASP_CPUS, LASP_DATA_HOST, ...), makes the
Zenoh secrets once, labels the node of a single-node swarm lasp.role=edge when no node
has the label, and runs `docker stack deploy --resolve-image never` (the local images).
`--routers per-host` (the default on a swarm of several nodes) gives the edge nodes a Zenoh
router of their own, linked to the router, as Zenoh is deployed across hosts.
`report` waits for the scorer (the stack's one-shot job) and prints the report's
summary; `down` runs `docker stack rm` and waits until the stack is gone.
Plain `docker stack` commands do the same on the written file (docs/deploy.md).
`faults` deploys the run's services, kills, freezes and cuts off tasks while the run
plays (lasp/engines/swarm_faults.py), waits for the report, removes the stack and
prints the fault table (lasp/engines/fault_table.py); 1 if the run broke the contract.
`netns-node up / down` (root) brings up, or takes down, a second node on this machine: a
Docker engine in a network namespace of its own, joined as a worker labelled for the edge
(lasp/engines/netns_engine.py), to try the stack on two nodes without a second host.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import error

ROUTERS = ("auto", "one", "per-host")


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
    up.add_argument("--routers", choices=ROUTERS, default="auto",
                    help="one Zenoh router, or one per host (router-edge on the edge nodes, "
                    "linked to the router; the edge services dial it); auto (default): per "
                    "host when the swarm has more than one node")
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

    flt = psub.add_parser("faults", help="deploy the run, inject faults into it with docker "
                          "kill/pause/network, print the fault table, remove the stack")
    common(flt)
    flt.add_argument("--hold", type=float, default=3.0,
                     help="seconds a task stays frozen or cut off (default 3)")
    flt.add_argument("--compensator", default="kalman",
                     help="the method whose compensator is cut off (default kalman)")
    flt.add_argument("--start-timeout", type=float, default=300.0,
                     help="seconds to wait for the run's first tick (default 300)")
    flt.add_argument("--timeout", type=float, default=900.0,
                     help="seconds to wait for the report after the faults (default 900)")
    flt.add_argument("--doc", default=None,
                     help="also write the table between the swarm-faults markers of this "
                     "file (docs/deploy.md)")
    # a stack and a run of its own: it deploys, and at the end removes, what it names
    flt.set_defaults(func=_faults, stack="lasp-faults")

    node = psub.add_parser("netns-node", help="a second swarm node on this machine (root): a "
                           "Docker engine in a network namespace, joined as an edge worker")
    nsub = node.add_subparsers(dest="node_command", metavar="ACTION", required=True)
    nup = nsub.add_parser("up", help="start the engine, copy the images, join the swarm "
                          "(made if there is none) as a worker labelled lasp.role=edge")
    nup.add_argument("--image", action="append", default=None,
                     help="an image to copy to it (default: the images of the services placed "
                     "on the edge)")
    nup.add_argument("--rate-mbit", type=float, default=None,
                     help="limit the link to the node with tc's tbf (both directions)")
    ndown = nsub.add_parser("down", help="the node leaves the swarm, its engine, namespace, "
                            "veth and files are removed (and a swarm it made is left)")
    for q in (nup, ndown):
        q.add_argument("--root", default=None,
                       help="the engine's own folder: data, exec root, socket (default "
                       ".cache/swarm/netns-node beside the compose file)")
        q.add_argument("--compose", default=None,
                       help="the compose file (default: the repo's docker-compose.yml)")
    nup.set_defaults(func=_node_up)
    ndown.set_defaults(func=_node_down)


def _paths(args: argparse.Namespace) -> tuple[Path, Path]:
    from lasp.engines import swarm_run as sr

    compose = sr.compose_file(args.compose)
    return compose, sr.state_dir(compose, args.dir)


def _up(args: argparse.Namespace) -> int:
    from lasp.engines import stack as st
    from lasp.engines import swarm_run as sr
    from lasp.launch.compose import ComposeError

    compose, state = _paths(args)
    try:
        names = sr.chosen_services(compose, args.services, args.without)
        edge_router = sr.per_host(args.routers)
        out, doc = sr.write_stack(compose, state, args.stack, names, edge_router=edge_router)
    except (ComposeError, OSError) as exc:
        return error(str(exc))
    if args.dry_run:
        print(out)
        return 0
    try:
        sr.deploy(out, args.stack)
    except st.SwarmError as exc:
        return error(str(exc))
    routers = f"one Zenoh router per host ({st.EDGE_ROUTER} on the edge)" if edge_router \
        else "one Zenoh router"
    print(f"deployed stack {args.stack} from {out} ({len(doc['services'])} services, "
          f"{routers}); `lasp swarm report --stack {args.stack}` waits for its report")
    return 0


def _down(args: argparse.Namespace) -> int:
    from lasp.engines import stack as st

    try:
        took = st.remove(args.stack)
    except st.SwarmError as exc:
        return error(str(exc))
    print(f"stack {args.stack} removed in {took:.1f} s")
    return 0


def _report(args: argparse.Namespace) -> int:
    from lasp.engines import stack as st
    from lasp.engines import swarm_run as sr

    _, state = _paths(args)
    try:
        path, ended = sr.wait_report(state, args.stack, args.timeout)
    except OSError as exc:
        return error(f"{state / f'{args.stack}.yml'}: {exc.strerror} "
                     "(was the stack deployed by `lasp swarm up`?)")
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


def _faults(args: argparse.Namespace) -> int:
    from lasp.engines import stack as st
    from lasp.engines import swarm_run as sr
    from lasp.launch.compose import ComposeError
    from lasp.launch.signals import Interrupted, owned_signals

    compose, state = _paths(args)
    try:
        out, run_dir = sr.prepare_faults(compose, state, args.stack)
    except (ComposeError, OSError, st.SwarmError) as exc:
        return error(str(exc))
    with owned_signals():  # a stop signal still removes the stack (the finally below)
        try:
            sr.deploy(out, args.stack)
            run = sr.inject_and_wait(args.stack, run_dir, args.hold, args.compensator,
                                     args.start_timeout, args.timeout,
                                     say=lambda line: print(line, flush=True))
        except st.SwarmError as exc:
            return error(str(exc))
        except Interrupted as exc:
            print(f"error: stopped by {exc.name}", file=sys.stderr)
            return 128 + exc.signum
        finally:
            sr.remove_quietly(args.stack, warn=lambda line: print(line, file=sys.stderr))
    try:
        table, problems = sr.tabulate(run)
    except FileNotFoundError as exc:
        return error(str(exc))
    print(table)
    if args.doc:
        from lasp.engines.fault_table import MARKERS
        from lasp.results.records import replace_between

        doc = Path(args.doc)
        doc.write_text(replace_between(doc.read_text(), table, *MARKERS))
        print(f"written between the markers of {doc}")
    for p in problems:
        print(f"error: {p}", file=sys.stderr)
    return 1 if problems else 0


def _node_up(args: argparse.Namespace) -> int:
    from lasp.engines import netns_engine as ne
    from lasp.engines import stack as st
    from lasp.engines import swarm_run as sr
    from lasp.launch.compose import ComposeError
    from lasp.launch.netns import NetnsError

    root = sr.node_root(args.compose, args.root)
    try:
        two, images = sr.node_up(root, sr.compose_file(args.compose), args.image,
                                 args.rate_mbit)
    except (ComposeError, ne.EngineError, st.SwarmError, NetnsError, OSError) as exc:
        return error(str(exc))
    shaped = f", link limited to {args.rate_mbit:g} Mbit/s" if args.rate_mbit else ""
    print(f"node {two.engine.node_id} ({two.engine.hostname}) joined as a worker labelled "
          f"{st.EDGE_LABEL}={st.EDGE}{shaped}: {', '.join(images)} copied in "
          f"{two.load_s:.0f} s; its engine: docker -H {two.engine.url}; its namespace "
          f"{two.link.ns} ({two.link.node_addr}, veth {two.link.host_dev} here). "
          f"`lasp swarm netns-node down{' --root ' + str(root) if args.root else ''}` "
          "removes it all")
    return 0


def _node_down(args: argparse.Namespace) -> int:
    from lasp.engines import netns_engine as ne
    from lasp.engines import swarm_run as sr

    try:
        sr.node_down(sr.node_root(args.compose, args.root))
    except ne.EngineError as exc:
        return error(str(exc))
    print("node removed: engine stopped, namespace, veth and its files deleted")
    return 0
