"""`lasp swarm`'s runs on a Docker Swarm: write and deploy the stack, wait for its report,
run the fault table, bring a second node up or down.

The command module (lasp/commands/swarm.py) parses the options and prints; everything
that talks to docker or reads the compose file is here, so it can be called and tested
without argparse. Progress lines go to `say` (default print), as the command showed them.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from lasp.launch.compose import DEFAULT_COMPOSE, load_compose
from lasp.launch.netns import LinkShape
from lasp.launch.provenance import provenance
from lasp.shared.scoring.ledger import detection_ledger

from . import fault_table as ft
from . import netns_engine as ne
from . import stack as st
from . import swarm_faults as sf

STATE = Path(".cache") / "swarm"  # under the compose file's folder: stack files, secrets

Say = Callable[[str], None]


def compose_file(compose: str | None) -> Path:
    """The compose file named, or the repo's docker-compose.yml."""
    return Path(compose).resolve() if compose else DEFAULT_COMPOSE


def state_dir(compose: Path, folder: str | None) -> Path:
    """Where the stack files and Zenoh secrets are kept: `folder`, or .cache/swarm beside
    the compose file."""
    return Path(folder).resolve() if folder else compose.parent / STATE


def write_stack(compose: Path, state: Path, stack: str, names: Sequence[str],
                env: Mapping[str, str] | None = None, edge_router: bool = False
                ) -> tuple[Path, dict]:
    """The stack file of `names` (compose variables from `env`, default the environment)
    written to the state folder (secrets made once); `edge_router`: one router per host."""
    secret_files = st.make_secrets(state)
    doc = st.stack_doc(compose, env, secret_files=secret_files, services=list(names),
                       edge_router=edge_router)
    out = state / f"{stack}.yml"
    out.write_text(st.render(doc, compose))
    return out, doc


def deploy(stack_file: Path, stack: str, say: Say = print) -> None:
    """Deploy on this engine, a swarm manager (SwarmError otherwise), labelling the node of
    a single-node swarm for the detector."""
    node_state, manager = st.swarm_state()
    if node_state != "active" or not manager:
        raise st.SwarmError(f"this engine is not a swarm manager (state {node_state or '?'}): "
                            "docker swarm init --advertise-addr <address>, e.g. 127.0.0.1")
    labelled = st.ensure_edge_node()
    if labelled:
        say(f"labelled the only node {labelled[:12]} {st.EDGE_LABEL}={st.EDGE}")
    st.deploy(stack_file, stack)


def per_host(routers: str) -> bool:
    """Whether the stack gets one Zenoh router per host: asked for, or (auto) this engine
    manages a swarm of more than one node (one node: its one router serves the host)."""
    if routers != "auto":
        return routers == "per-host"
    try:
        state, manager = st.swarm_state()
        return state == "active" and manager and len(st.docker("node", "ls", "-q").split()) > 1
    except (st.SwarmError, ValueError):  # no engine answers: one router (up then says why)
        return False


def chosen_services(compose: Path, services: str | None, without: str) -> list[str]:
    """`--services` (comma-separated; default every service of the file) less `--without`."""
    names = (services.split(",") if services
             else list(load_compose(compose, dict(os.environ))["services"]))
    left_out = {x for x in without.split(",") if x}
    return [n for n in names if n and n not in left_out]


def wait_report(state: Path, stack: str, timeout_s: float) -> tuple[Path, str]:
    """The report path of the deployed stack (from its stack file) and how the scorer
    ended, once it has; OSError when the stack file is missing."""
    import yaml

    doc = yaml.safe_load((state / f"{stack}.yml").read_text())
    path = st.report_path(doc)
    return path, st.wait_scorer(stack, timeout_s)


def remove_quietly(stack: str, say: Say = print, warn: Say = print) -> None:
    """`docker stack rm` and the wait, saying (not raising) what went wrong."""
    try:
        say(f"stack {stack} removed in {st.remove(stack):.1f} s")
    except st.SwarmError as exc:
        warn(f"warning: {exc}")


@dataclass
class FaultRun:
    """What a fault run measured: the faults injected, the run's first tick, the scorer's
    end and the engine it ran on."""

    run_dir: Path
    injected: list[sf.Injected]
    origin_us: int
    ended: str
    engine: str


def prepare_faults(compose: Path, state: Path, stack: str) -> tuple[Path, Path]:
    """The fault run's stack file (its own services; the replay detector unless told
    otherwise) and run folder, refused when that stack is deployed or the folder holds a
    run (SwarmError)."""
    # the replay detector unless told otherwise: the table is about the engine, not a model
    env = {"LASP_RUN": "faults", "LASP_DETECTOR": "replay", **os.environ}
    # the run's own services: monitoring (lasp.bench: skip) plays no part in it
    services = load_compose(compose, env)["services"]
    names = [n for n, s in services.items()
             if (s.get("labels") or {}).get("lasp.bench") != "skip"]
    out, doc = write_stack(compose, state, stack, names, env)
    run_dir = st.report_path(doc).parent
    if stack in st.docker("stack", "ls", "--format", "{{.Name}}").split():
        raise st.SwarmError(f"stack {stack} is deployed already: `lasp swarm faults` "
                            "deploys its own (--stack NAME) and removes it at the end")
    if (run_dir / "run.log").exists():
        raise st.SwarmError(f"{run_dir} holds a run already: set another LASP_RUN or "
                            "remove it")
    run_dir.parent.mkdir(parents=True, exist_ok=True)  # the runs mount must exist to bind it
    return out, run_dir


def inject_and_wait(stack: str, run_dir: Path, hold_s: float, method: str,
                    start_timeout_s: float, timeout_s: float, say: Say = print) -> FaultRun:
    """The faults injected into the deployed stack's run, and the scorer's end."""
    faults = sf.standard_faults(hold_s, method)
    try:
        injected, watch = sf.inject_all(stack, run_dir / "run.log", faults, hold_s,
                                        start_timeout_s=start_timeout_s)
    except sf.FaultError as exc:  # with what the engine says of each task
        raise sf.FaultError(f"{exc}; the stack's tasks:\n{sf.stack_tasks(stack)}") from None
    for inj in injected:
        say(f"{inj.fault.title}: back on the bus after {inj.back_s:.1f} s")
    ended = st.wait_scorer(stack, timeout_s)
    engine = (f"Docker {st.docker('version', '--format', '{{.Server.Version}}').strip()}, "
              f"swarm of {len(st.docker('node', 'ls', '-q').split())} node(s)")
    return FaultRun(run_dir, injected, watch.first_tick_us, ended, engine)


def tabulate(run: FaultRun) -> tuple[str, list[str]]:
    """The fault table (also written beside the report as faults.md and faults.json) and
    the ways the run broke the contract; FileNotFoundError when there is no report."""
    path = run.run_dir / "report.json"
    if not path.is_file():
        raise FileNotFoundError(f"the scorer ended ({run.ended}) without a report at {path}")
    report = json.loads(path.read_text())
    ledger = detection_ledger(run.run_dir / "run.log", report)
    rows = ft.fault_rows(run.injected, report, run.origin_us, ledger)
    problems = ft.violations(rows, report, ledger)
    table = ft.markdown(rows, report, ledger, provenance(), run.engine)
    (run.run_dir / "faults.json").write_text(json.dumps(
        {"rows": rows, "ledger": ledger.to_dict(), "violations": problems,
         "outcome": report.get("outcome"), "engine": run.engine}, indent=1))
    (run.run_dir / "faults.md").write_text(table + "\n")
    return table, problems


def node_root(compose: str | None, root: str | None) -> Path:
    """The second node's own folder: `root`, or .cache/swarm/netns-node beside the compose
    file."""
    return Path(root).resolve() if root else compose_file(compose).parent / STATE / "netns-node"


def node_up(root: Path, compose: Path, images: Sequence[str] | None,
            rate_mbit: float | None) -> tuple[ne.TwoNodeSwarm, list[str]]:
    """A second swarm node on this machine, with `images` (default: those of the services
    placed on the edge) copied to it; EngineError when it cannot be brought up."""
    if (root / ne.STATE_FILE).exists():
        raise ne.EngineError(f"a node is up at {root} already: `lasp swarm netns-node down`")
    reason = ne.engine_unavailable()
    if reason:
        raise ne.EngineError(f"no second node on this machine: {reason}")
    services = load_compose(compose, dict(os.environ))["services"]
    chosen = list(images) if images else sorted(
        {services[n]["image"] for n in services if st.placement_role(n, services) == st.EDGE})
    two = ne.TwoNodeSwarm(root, chosen, labels=[f"{st.EDGE_LABEL}={st.EDGE}"]).up()
    if rate_mbit:
        two.link.shape(LinkShape(rate_mbit=rate_mbit))
    return two, chosen


def node_down(root: Path) -> None:
    """The node leaves the swarm; its engine, namespace, veth and files are removed."""
    ne.TwoNodeSwarm.attach(root).down()
