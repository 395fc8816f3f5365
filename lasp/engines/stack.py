"""docker-compose.yml as a Docker Swarm stack file, and the swarm operations of `lasp swarm`.

`docker stack deploy` reads a compose file but ignores or refuses much of what
docker-compose.yml says for one host, so the stack file is generated from it (read with
:func:`~lasp.launch.compose.load_compose`, the reader `lasp bench` uses) and the two
cannot drift. Per service:

* `cpu_period`/`cpu_quota` (which stack deploy does not know) become
  `deploy.resources.limits.cpus`. The engine applies that with the kernel's 100 ms period;
  the detector reports it (`cgroup-inherited:1 period 100 ms`), see docs/deploy.md.
* `restart: "no"` and `depends_on` (both ignored by swarm) become `deploy.restart_policy`
  (on-failure, 1 s delay) and, for a dependency that must be healthy, a wait for its TCP
  port before the command starts (:data:`WAIT_PY`). A one-shot that others need to have
  completed (`inputs`) is not waited for: its dependants fail and are restarted until its
  output is there. The scorer is the stack's one-shot job: it collects the run into the
  report, exits, and is never restarted (`condition: none`).
* `ipc: host` (ignored by stack deploy) is dropped and Zenoh's shared memory turned off:
  frames between containers go over TCP through the router.
* `init: true`: docker's init is PID 1 and passes SIGTERM on, so an update or `stack rm`
  stops a task at once rather than after the 10 s grace period.
* `deploy.endpoint_mode: dnsrr` on every service: a service name resolves to its tasks'
  addresses (the kernel here has no IPVS, so a virtual IP resolves but never connects),
  published ports in `mode: host`; all on one attachable overlay network.
* Zenoh authentication through Docker secrets: the router reads the admitted credentials
  from `/run/secrets/zenoh_users`, every session its password from
  `/run/secrets/zenoh_password` (LASP_ZENOH_PASSWORD_FILE); no password in any environment.
* Placement: the detector (and the one-shot that feeds it) on nodes labelled
  `lasp.role=edge`; everything else on a manager (the scorer there, so the report lands in
  the manager's runs folder). On one node that is all the same node.
* One Zenoh router per host (`edge_router=True`, :func:`with_edge_router`), as Zenoh is
  deployed across hosts: `router-edge`, a copy of the router placed on the edge, dials the
  router (routers link to each other), and the edge services dial `router-edge`, so only
  the routers' link crosses between the hosts.
* Bind mounts get absolute host paths (they must exist on the node a task runs on).
"""

from __future__ import annotations

import copy
import json
import os
import secrets
import subprocess
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import yaml

from lasp.launch.compose import (
    DEFAULT_COMPOSE,
    ComposeError,
    command_of,
    cpu_share_of,
    depends_of,
    environment_of,
    host_path,
    load_compose,
    mounts_of,
    serves,
)

STACK = "lasp"  # the default stack name
NETWORK = "lasp"  # the overlay network (the stack prefixes it: lasp_lasp)
EDGE_LABEL, EDGE = "lasp.role", "edge"  # docker node update --label-add lasp.role=edge NODE
EDGE_ROUTER = "router-edge"  # the edge hosts' own Zenoh router (with_edge_router)
ON_EDGE = f"node.labels.{EDGE_LABEL} == {EDGE}"
ON_MANAGER = "node.role == manager"
USERS_SECRET, PASSWORD_SECRET = "zenoh_users", "zenoh_password"
SECRETS_MOUNT = "/run/secrets"
ZENOH_USER = "lasp"
RESTART_DELAY = "1s"
# Wait until host:port accepts a TCP connection, then exec the command (argv[3:]).
WAIT_PY = (
    "import os, socket, sys, time\n"
    "while True:\n"
    "    try:\n"
    "        socket.create_connection((sys.argv[1], int(sys.argv[2])), 2).close()\n"
    "        break\n"
    "    except OSError:\n"
    "        time.sleep(0.5)\n"
    "os.execvp(sys.argv[3], sys.argv[3:])\n"
)
_AUTH_ENV = ("LASP_ZENOH_USER", "LASP_ZENOH_PASSWORD", "LASP_ZENOH_AUTH_FILE",
             "LASP_ZENOH_PASSWORD_FILE")
# compose keys that swarm ignores (warned) or that this module rewrites
_DROPPED = {"build", "ipc", "depends_on", "restart", "cpu_period", "cpu_quota", "cpus",
            "container_name", "volumes", "ports", "environment", "command", "deploy", "init"}


class SwarmError(RuntimeError):
    """A docker command of `lasp swarm` failed (the message says which and why)."""


def make_secrets(folder: Path, user: str = ZENOH_USER) -> dict[str, Path]:
    """The two secret files in `folder` (made once, mode 600): the router's credentials
    list (`user:password`) and the password the sessions present."""
    folder.mkdir(parents=True, exist_ok=True)
    users, password = folder / f"{USERS_SECRET}.txt", folder / f"{PASSWORD_SECRET}.txt"
    if not (users.is_file() and password.is_file()):
        pw = secrets.token_hex(16)
        for path, text in ((password, pw + "\n"), (users, f"{user}:{pw}\n")):
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w") as f:
                f.write(text)
    return {USERS_SECRET: users.resolve(), PASSWORD_SECRET: password.resolve()}


def listen_port(svc: dict) -> int | None:
    c = command_of(svc)
    if "--listen" in c and c.index("--listen") + 1 < len(c):
        endpoint = c[c.index("--listen") + 1]
        if endpoint.startswith("tcp/") and endpoint.rsplit(":", 1)[-1].isdigit():
            return int(endpoint.rsplit(":", 1)[-1])
    return None


def stack_volume(v: object, project_dir: Path, named: set[str]) -> dict:
    if isinstance(v, dict):
        return dict(v)
    parts = str(v).split(":")
    src, dst = parts[0], parts[1]
    ro = len(parts) > 2 and "ro" in parts[2].split(",")
    if src in named:
        out = {"type": "volume", "source": src, "target": dst}
    else:
        host = Path(src) if os.path.isabs(src) else project_dir / src
        out = {"type": "bind", "source": str(host.resolve()), "target": dst}
    if ro:
        out["read_only"] = True
    return out


def host_port(p: object) -> dict:
    if isinstance(p, dict):
        return {**p, "mode": "host"}
    published, _, target = str(p).rpartition(":")
    return {"target": int(target), "published": int(published or target),
            "protocol": "tcp", "mode": "host"}


def user_ids(user: object) -> tuple[str, str]:
    uid, _, gid = str(user or "0").partition(":")
    return uid, gid or uid


def selected(all_services: Mapping[str, dict], services: Sequence[str] | None,
             compose: Path) -> list[str]:
    """The names in `services` (default: every service of the file); ComposeError naming
    any that the file does not have, so a typo never deploys a smaller topology."""
    names = list(all_services) if services is None else list(services)
    unknown = [n for n in names if n not in all_services]
    if unknown:
        raise ComposeError(f"no services {unknown} in {compose.name} (there: {list(all_services)})")
    return names


def session_env(svc: dict) -> tuple[dict[str, str], list[str]]:
    """A service's environment under an orchestrator, and the secrets it must mount at
    SECRETS_MOUNT (none for a service with no Zenoh session): every credential variable
    replaced by the secrets' files, shared memory off (no shared IPC namespace)."""
    senv = environment_of(svc)
    zenoh = "LASP_ZENOH_MODE" in senv
    for k in _AUTH_ENV:
        senv.pop(k, None)
    if not zenoh:
        return senv, []
    senv["LASP_ZENOH_SHM"] = "false"  # no shared IPC namespace under an orchestrator: TCP
    senv["LASP_ZENOH_USER"] = ZENOH_USER
    senv["LASP_ZENOH_PASSWORD_FILE"] = f"{SECRETS_MOUNT}/{PASSWORD_SECRET}"
    mounted = [PASSWORD_SECRET]
    if senv.get("LASP_ZENOH_MODE") == "router":
        mounted.append(USERS_SECRET)
        senv["LASP_ZENOH_AUTH_FILE"] = f"{SECRETS_MOUNT}/{USERS_SECRET}"
    return senv, mounted


def router_wait(svc: dict, all_services: Mapping[str, dict]) -> tuple[str, int] | None:
    """(service, port) that `svc` must find accepting TCP before its command starts: its
    first dependency that must be healthy and listens on a port (the router), else None."""
    for dep, cond in depends_of(svc).items():
        port = listen_port(all_services.get(dep, {}))
        if cond == "service_healthy" and port is not None:
            return dep, port
    return None


def _labels(svc: dict) -> dict[str, str]:
    labels = svc.get("labels") or {}
    if isinstance(labels, list):
        return dict(str(x).partition("=")[::2] for x in labels)
    return {str(k): str(v) for k, v in labels.items()}


def placement_role(name: str, all_services: Mapping[str, dict]) -> str | None:
    """EDGE for the detector and the one-shots that feed it (they share its files), and for
    a service labelled lasp.role=edge (the edge router); "manager" for the router and the
    scorer (the report lands on a known node), else None."""
    feeds = {dep: n for n, s in all_services.items() for dep, cond in depends_of(s).items()
             if cond == "service_completed_successfully"}
    if serves(all_services[feeds.get(name, name)], "detector"):
        return EDGE
    if _labels(all_services[name]).get(EDGE_LABEL) == EDGE:
        return EDGE
    svc = all_services[name]
    return "manager" if serves(svc, "router") or serves(svc, "scorer") else None


def with_edge_router(services: Mapping[str, dict]) -> dict[str, dict]:
    """`services` (compose form) with one Zenoh router per host: EDGE_ROUTER, the router's
    copy labelled for the edge, listening as the router does (in a container of its own),
    dialling the router (its LASP_ZENOH_CONNECT: routers link as peers of each other) once
    that accepts connections, with a name of its own and no published port; the edge
    services dial it instead of the router and wait for it. Unchanged when there is no
    router or nothing is placed on the edge."""
    router = next((n for n, s in services.items() if serves(s, "router")), None)
    port = listen_port(services[router]) if router else None
    edge = [n for n in services if placement_role(n, services) == EDGE]
    if router is None or port is None or not edge or EDGE_ROUTER in services:
        return dict(services)
    out: dict[str, dict] = {}
    for name, svc in services.items():
        if name in edge:
            svc = copy.deepcopy(svc)
            svc["environment"] = {**environment_of(svc),
                                  "LASP_ZENOH_CONNECT": f"tcp/{EDGE_ROUTER}:{port}"}
            svc["depends_on"] = {EDGE_ROUTER if d == router else d: {"condition": c}
                                 for d, c in depends_of(svc).items()}
        out[name] = svc
        if name == router:
            r = {k: copy.deepcopy(v) for k, v in svc.items() if k != "ports"}
            r["command"] = [*command_of(svc), "--name", EDGE_ROUTER]
            r["environment"] = {**environment_of(svc),
                                "LASP_ZENOH_CONNECT": f"tcp/{router}:{port}"}
            r["depends_on"] = {router: {"condition": "service_healthy"}}
            r["labels"] = {**_labels(svc), EDGE_LABEL: EDGE}
            out[EDGE_ROUTER] = r
    return out


def stack_doc(compose: Path = DEFAULT_COMPOSE, env: Mapping[str, str] | None = None, *,
              secret_files: Mapping[str, Path] | None = None,
              services: Sequence[str] | None = None, project_dir: Path | None = None,
              edge_router: bool = False) -> dict:
    """The stack file for `compose` (interpolated with `env`, default os.environ), with the
    services named in `services` (default: all of them). `secret_files` maps the secret
    names to the files `docker stack deploy` reads (default: placeholders beside the file).
    `edge_router`: one Zenoh router per host (:func:`with_edge_router`; EDGE_ROUTER is
    deployed with the edge services it serves, also when `services` does not name it)."""
    env = dict(os.environ if env is None else env)
    doc = load_compose(compose, env)
    project_dir = (project_dir or compose.parent).resolve()
    all_services = doc["services"]
    if edge_router:
        all_services = with_edge_router(all_services)
    names = selected(all_services, services, compose)
    dials = f"tcp/{EDGE_ROUTER}:"
    if EDGE_ROUTER not in names and any(
            environment_of(all_services[n]).get("LASP_ZENOH_CONNECT", "").startswith(dials)
            for n in names):  # the edge services' router goes where they go
        routers = [i for i, n in enumerate(names) if serves(all_services[n], "router")]
        names.insert(routers[0] + 1 if routers else 0, EDGE_ROUTER)
    named = set(doc.get("volumes") or {})
    if secret_files is None:
        secret_files = {s: project_dir / ".cache" / "swarm" / f"{s}.txt"
                        for s in (USERS_SECRET, PASSWORD_SECRET)}
    out_services: dict[str, dict] = {}
    for name in names:
        svc = all_services[name]
        out: dict = {k: v for k, v in svc.items() if k not in _DROPPED}
        command = command_of(svc)
        senv, mounted = session_env(svc)
        if mounted:
            uid, gid = user_ids(svc.get("user"))
            out["secrets"] = [{"source": s, "target": s, "uid": uid, "gid": gid, "mode": 0o400}
                              for s in mounted]
        wait = router_wait(svc, all_services)
        if wait is not None and command:
            command = ["python", "-c", WAIT_PY, wait[0], str(wait[1]), *command]
        if command:
            out["command"] = command
        if senv:
            out["environment"] = senv
        if svc.get("volumes"):
            out["volumes"] = [stack_volume(v, project_dir, named) for v in svc["volumes"]]
        if svc.get("ports"):
            out["ports"] = [host_port(p) for p in svc["ports"]]
        out["init"] = True
        deploy: dict = {"mode": "replicated", "replicas": 1, "endpoint_mode": "dnsrr",
                        "restart_policy": {"condition": "on-failure", "delay": RESTART_DELAY}}
        share = cpu_share_of(svc)
        if share is not None and float(share) > 0:
            deploy["resources"] = {"limits": {"cpus": share}}
        # not on the edge: on a manager (the server), never where the detector's CPU is
        deploy["placement"] = {"constraints": [
            ON_EDGE if placement_role(name, all_services) == EDGE else ON_MANAGER]}
        if serves(svc, "scorer"):
            deploy["restart_policy"] = {"condition": "none"}  # the one-shot report job
        out["deploy"] = deploy
        out["networks"] = [NETWORK]
        out_services[name] = out
    stack: dict = {"version": "3.8", "services": out_services,
                   "networks": {NETWORK: {"driver": "overlay", "attachable": True}}}
    used = {v["source"] for s in out_services.values() for v in s.get("volumes", [])
            if v.get("type") == "volume"}
    if used:
        stack["volumes"] = {v: (doc["volumes"] or {}).get(v) or {} for v in sorted(used)}
    if any("secrets" in s for s in out_services.values()):
        stack["secrets"] = {s: {"file": str(Path(p))} for s, p in secret_files.items()}
    return stack


def escape_dollars(x: object) -> object:
    """`$` as `$$`: docker stack deploy interpolates the file again."""
    if isinstance(x, str):
        return x.replace("$", "$$")
    if isinstance(x, list):
        return [escape_dollars(v) for v in x]
    if isinstance(x, dict):
        return {k: escape_dollars(v) for k, v in x.items()}
    return x


def render(stack: dict, source: Path = DEFAULT_COMPOSE) -> str:
    head = (f"# Generated from {source.name} by `lasp swarm up` (lasp/engines/stack.py): "
            "edit that file, not this one.\n")
    return head + yaml.safe_dump(escape_dollars(stack), sort_keys=False, width=100)


# --- the engine --------------------------------------------------------------------------


def docker(*args: str, timeout: float = 120.0, check: bool = True) -> str:
    """Run `docker ARGS`; its stdout (SwarmError with its stderr when it fails)."""
    try:
        res = subprocess.run(["docker", *args], capture_output=True, text=True, timeout=timeout)
    except FileNotFoundError:
        raise SwarmError("no docker command") from None
    except subprocess.TimeoutExpired:
        raise SwarmError(f"docker {' '.join(args[:3])} did not finish in {timeout:g} s") from None
    if check and res.returncode != 0:
        raise SwarmError(f"docker {' '.join(args[:3])}: {(res.stderr or res.stdout).strip()}")
    return res.stdout


def swarm_state() -> tuple[str, bool]:
    """(LocalNodeState, ControlAvailable) of the engine: ('active', True) on a manager."""
    info = json.loads(docker("info", "--format", "{{json .Swarm}}"))
    return info.get("LocalNodeState", ""), bool(info.get("ControlAvailable"))


def ensure_edge_node() -> str | None:
    """Make sure a node carries lasp.role=edge. On a single-node swarm the label is added
    to that node (returned); with several nodes and none labelled, SwarmError."""
    nodes = docker("node", "ls", "--format", "{{.ID}}").split()
    labelled = []
    for node in nodes:
        labels = json.loads(docker("node", "inspect", "--format", "{{json .Spec.Labels}}",
                                   node) or "null") or {}
        if labels.get(EDGE_LABEL) == EDGE:
            labelled.append(node)
    if labelled:
        return None
    if len(nodes) != 1:
        raise SwarmError(f"no node is labelled {EDGE_LABEL}={EDGE} for the detector: "
                         f"docker node update --label-add {EDGE_LABEL}={EDGE} <node>")
    docker("node", "update", "--label-add", f"{EDGE_LABEL}={EDGE}", nodes[0])
    return nodes[0]


def deploy(stack_file: Path, name: str = STACK) -> None:
    """`docker stack deploy --resolve-image never`: the local images, no registry asked."""
    docker("stack", "deploy", "--resolve-image", "never", "--prune", "-c", str(stack_file),
           name, timeout=300)


def remove(name: str = STACK, timeout: float = 120.0) -> float:
    """`docker stack rm`, then wait until its containers and network are gone (stack rm
    returns at once); the seconds that took."""
    t0 = time.monotonic()
    docker("stack", "rm", name, check=False)
    label = f"label=com.docker.stack.namespace={name}"
    while time.monotonic() - t0 < timeout:
        left = (docker("ps", "-aq", "--filter", label, check=False).split()
                + docker("network", "ls", "-q", "--filter", label, check=False).split())
        if not left:
            return time.monotonic() - t0
        time.sleep(0.5)
    raise SwarmError(f"stack {name} still has containers or networks after {timeout:g} s")


def task_states(service: str) -> list[str]:
    """The current states of a service's tasks, newest first (e.g. 'Complete 2 seconds ago')."""
    out = docker("service", "ps", "--no-trunc", "--format", "{{.CurrentState}}|{{.Error}}",
                 service, check=False)
    return [line for line in out.splitlines() if line.strip()]


def wait_scorer(name: str = STACK, timeout: float = 600.0, poll: float = 1.0) -> str:
    """Wait until the stack's scorer task has ended; its state line ('Complete ...' when the
    report is written, 'Failed ...' with the error otherwise)."""
    service = f"{name}_scorer"
    t0 = time.monotonic()
    while True:
        states = task_states(service)
        if states and states[0].split()[0] in ("Complete", "Failed", "Rejected", "Shutdown"):
            return states[0]
        if time.monotonic() - t0 > timeout:
            raise SwarmError(f"{service} has not finished after {timeout:g} s "
                             f"(state: {states[0] if states else 'no task'})")
        time.sleep(poll)


def report_path(stack: dict) -> Path:
    """Where the scorer's report lands on the scorer's node (its --out under the runs mount)."""
    scorer = next((s for s in stack["services"].values()
                   if "scorer" in (s.get("command") or [])), None)
    if scorer is None:
        raise SwarmError("the stack has no scorer")
    c = [str(x).replace("$$", "$") for x in scorer["command"]]
    out = c[c.index("--out") + 1]
    binds = [{"source": v["source"].replace("$$", "$"), "target": v["target"]}
             for v in scorer.get("volumes", []) if v.get("type") == "bind"]
    host = host_path(out, mounts_of(binds, Path("/")))
    if host is None:
        raise SwarmError(f"the scorer's --out {out} is on no bind mount")
    return Path(host) / "report.json"
