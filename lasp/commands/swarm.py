"""`lasp swarm up / down / report`: the topology of docker-compose.yml on Docker Swarm.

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
import os
import sys
from pathlib import Path

from . import error

STATE = Path(".cache") / "swarm"  # under the compose file's folder: stack files, secrets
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
    from lasp.launch.compose import DEFAULT_COMPOSE

    compose = Path(args.compose).resolve() if args.compose else DEFAULT_COMPOSE
    return compose, Path(args.dir).resolve() if args.dir else compose.parent / STATE


def _write_stack(args: argparse.Namespace, names: list[str],
                 env: dict[str, str] | None = None, edge_router: bool = False
                 ) -> tuple[Path, dict]:
    """The stack file of `names` (compose variables from `env`, default the environment)
    written to the state folder (secrets made once); `edge_router`: one router per host."""
    from lasp.engines import stack as st

    compose, state = _paths(args)
    secret_files = st.make_secrets(state)
    doc = st.stack_doc(compose, env, secret_files=secret_files, services=names,
                       edge_router=edge_router)
    out = state / f"{args.stack}.yml"
    out.write_text(st.render(doc, compose))
    return out, doc


def _deploy(stack_file: Path, stack: str) -> None:
    """Deploy on this engine, a swarm manager (SwarmError otherwise), labelling the node of
    a single-node swarm for the detector."""
    from lasp.engines import stack as st

    node_state, manager = st.swarm_state()
    if node_state != "active" or not manager:
        raise st.SwarmError(f"this engine is not a swarm manager (state {node_state or '?'}): "
                            "docker swarm init --advertise-addr <address>, e.g. 127.0.0.1")
    labelled = st.ensure_edge_node()
    if labelled:
        print(f"labelled the only node {labelled[:12]} {st.EDGE_LABEL}={st.EDGE}")
    st.deploy(stack_file, stack)


def _per_host(routers: str) -> bool:
    """Whether the stack gets one Zenoh router per host: asked for, or (auto) this engine
    manages a swarm of more than one node (one node: its one router serves the host)."""
    from lasp.engines import stack as st

    if routers != "auto":
        return routers == "per-host"
    try:
        state, manager = st.swarm_state()
        return state == "active" and manager and len(st.docker("node", "ls", "-q").split()) > 1
    except (st.SwarmError, ValueError):  # no engine answers: one router (up then says why)
        return False


def _up(args: argparse.Namespace) -> int:
    from lasp.engines import stack as st
    from lasp.launch.compose import ComposeError, load_compose

    compose, _ = _paths(args)
    try:
        names = (args.services.split(",") if args.services
                 else list(load_compose(compose, dict(os.environ))["services"]))
        without = {x for x in args.without.split(",") if x}
        names = [n for n in names if n and n not in without]
        edge_router = _per_host(args.routers)
        out, doc = _write_stack(args, names, edge_router=edge_router)
    except (ComposeError, OSError) as exc:
        return error(str(exc))
    if args.dry_run:
        print(out)
        return 0
    try:
        _deploy(out, args.stack)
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
    import yaml

    from lasp.engines import stack as st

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


def _faults(args: argparse.Namespace) -> int:
    from lasp.engines import stack as st
    from lasp.launch.compose import ComposeError, load_compose
    from lasp.launch.signals import Interrupted, owned_signals

    compose, _ = _paths(args)
    # the replay detector unless told otherwise: the table is about the engine, not a model
    env = {"LASP_RUN": "faults", "LASP_DETECTOR": "replay", **os.environ}
    try:  # the run's own services: monitoring (lasp.bench: skip) plays no part in it
        services = load_compose(compose, env)["services"]
        names = [n for n, s in services.items()
                 if (s.get("labels") or {}).get("lasp.bench") != "skip"]
        out, doc = _write_stack(args, names, env)
        run_dir = st.report_path(doc).parent
        if args.stack in st.docker("stack", "ls", "--format", "{{.Name}}").split():
            return error(f"stack {args.stack} is deployed already: `lasp swarm faults` "
                         "deploys its own (--stack NAME) and removes it at the end")
    except (ComposeError, OSError, st.SwarmError) as exc:
        return error(str(exc))
    if (run_dir / "run.log").exists():
        return error(f"{run_dir} holds a run already: set another LASP_RUN or remove it")
    run_dir.parent.mkdir(parents=True, exist_ok=True)  # the runs mount must exist to bind it
    with owned_signals():  # a stop signal still removes the stack (the finally below)
        try:
            _deploy(out, args.stack)
            measured = _inject_and_wait(args, run_dir)
        except st.SwarmError as exc:
            return error(str(exc))
        except Interrupted as exc:
            print(f"error: stopped by {exc.name}", file=sys.stderr)
            return 128 + exc.signum
        finally:
            _remove_quietly(args.stack)
    return _tabulate(args, run_dir, *measured)


def _remove_quietly(stack: str) -> None:
    """`docker stack rm` and the wait, saying (not raising) what went wrong."""
    from lasp.engines import stack as st

    try:
        print(f"stack {stack} removed in {st.remove(stack):.1f} s")
    except st.SwarmError as exc:
        print(f"warning: {exc}", file=sys.stderr)


def _inject_and_wait(args: argparse.Namespace, run_dir: Path) -> tuple:
    """The faults injected into the deployed stack's run, and the scorer's end."""
    from lasp.engines import stack as st
    from lasp.engines import swarm_faults as sf

    faults = sf.standard_faults(args.hold, args.compensator)
    try:
        injected, watch = sf.inject_all(args.stack, run_dir / "run.log", faults, args.hold,
                                        start_timeout_s=args.start_timeout)
    except sf.FaultError as exc:  # with what the engine says of each task
        raise sf.FaultError(f"{exc}; the stack's tasks:\n{sf.stack_tasks(args.stack)}") from None
    for inj in injected:
        print(f"{inj.fault.title}: back on the bus after {inj.back_s:.1f} s", flush=True)
    ended = st.wait_scorer(args.stack, args.timeout)
    engine = (f"Docker {st.docker('version', '--format', '{{.Server.Version}}').strip()}, "
              f"swarm of {len(st.docker('node', 'ls', '-q').split())} node(s)")
    return injected, watch.first_tick_us, ended, engine


def _tabulate(args: argparse.Namespace, run_dir: Path, injected: list, origin_us: int,
              ended: str, engine: str) -> int:
    """Print (and write beside the report, and into --doc) the fault table; 1 if the run
    broke the contract."""
    from lasp.engines import fault_table as ft
    from lasp.launch.provenance import provenance
    from lasp.results.records import replace_between
    from lasp.shared.scoring.ledger import detection_ledger

    path = run_dir / "report.json"
    if not path.is_file():
        return error(f"the scorer ended ({ended}) without a report at {path}")
    report = json.loads(path.read_text())
    ledger = detection_ledger(run_dir / "run.log", report)
    rows = ft.fault_rows(injected, report, origin_us, ledger)
    problems = ft.violations(rows, report, ledger)
    table = ft.markdown(rows, report, ledger, provenance(), engine)
    (run_dir / "faults.json").write_text(json.dumps(
        {"rows": rows, "ledger": ledger.to_dict(), "violations": problems,
         "outcome": report.get("outcome"), "engine": engine}, indent=1))
    (run_dir / "faults.md").write_text(table + "\n")
    print(table)
    if args.doc:
        doc = Path(args.doc)
        doc.write_text(replace_between(doc.read_text(), table, *ft.MARKERS))
        print(f"written between the markers of {doc}")
    for p in problems:
        print(f"error: {p}", file=sys.stderr)
    return 1 if problems else 0


def _node_root(args: argparse.Namespace) -> Path:
    from lasp.launch.compose import DEFAULT_COMPOSE

    compose = Path(args.compose).resolve() if args.compose else DEFAULT_COMPOSE
    return Path(args.root).resolve() if args.root else compose.parent / STATE / "netns-node"


def _node_up(args: argparse.Namespace) -> int:
    from lasp.engines import netns_engine as ne
    from lasp.engines import stack as st
    from lasp.launch.compose import DEFAULT_COMPOSE, ComposeError, load_compose
    from lasp.launch.netns import LinkShape, NetnsError

    root = _node_root(args)
    if (root / ne.STATE_FILE).exists():
        return error(f"a node is up at {root} already: `lasp swarm netns-node down`")
    reason = ne.engine_unavailable()
    if reason:
        return error(f"no second node on this machine: {reason}")
    try:
        compose = Path(args.compose).resolve() if args.compose else DEFAULT_COMPOSE
        services = load_compose(compose, dict(os.environ))["services"]
        images = args.image or sorted({services[n]["image"] for n in services
                                       if st.placement_role(n, services) == st.EDGE})
        two = ne.TwoNodeSwarm(root, images, labels=[f"{st.EDGE_LABEL}={st.EDGE}"]).up()
        if args.rate_mbit:
            two.link.shape(LinkShape(rate_mbit=args.rate_mbit))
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

    try:
        ne.TwoNodeSwarm.attach(_node_root(args)).down()
    except ne.EngineError as exc:
        return error(str(exc))
    print("node removed: engine stopped, namespace, veth and its files deleted")
    return 0
