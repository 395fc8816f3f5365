"""Reading docker-compose.yml: interpolation, and the same topology as local processes.

`lasp bench` runs what compose would run, from the same file: each service's
command and environment, with `${VAR:-default}` interpolated, volume targets
mapped back to their host paths, service host names mapped to 127.0.0.1, every
listening endpoint and metrics port bound to loopback (inside compose's own
network `tcp/0.0.0.0:...` is right; on a host it would open the run to the LAN),
`--metrics-port` values moved to free ports, and `cpus:` handed to the service
as LASP_CPUS (the detector worker applies it as a CFS quota, as compose does).

`lasp experiment` rewrites the topology before that (`derive_compose`): only the
compensators a grid reports are started, which frees CPU for the rest.
`lasp bench --external-detector NAME` leaves the detector out (`without_detector`):
a detector run by someone else (lasp.client) joins the run as worker NAME.
"""

from __future__ import annotations

import copy
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from .ports import free_port
from .settings import WORKER
from .topics import NAME

REPO = Path(__file__).resolve().parents[1]  # shared/ and services/ sit side by side in it
DEFAULT_COMPOSE = REPO / "docker-compose.yml"
LOOPBACK = "127.0.0.1"  # where a local run binds and dials
_VAR = re.compile(
    r"\$(?:\$|\{([A-Za-z_][A-Za-z0-9_]*)(?:(:?[-?])([^}]*))?\}|([A-Za-z_][A-Za-z0-9_]*))"
)


class ComposeError(ValueError):
    """The compose file cannot be read or describes something the local launcher cannot run."""


def interpolate(value: str, env: dict[str, str]) -> str:
    """Compose's variable substitution: $VAR, ${VAR}, ${VAR:-default}, ${VAR-default}, $$."""

    def sub(m: re.Match) -> str:
        if m.group(0) == "$$":
            return "$"
        name = m.group(1) or m.group(4)
        op, default = m.group(2), m.group(3) or ""
        val = env.get(name)
        if op == ":-":
            return val if val else default
        if op == "-":
            return default if val is None else val
        if op in (":?", "?"):
            if not val:
                raise ComposeError(f"variable {name} is required: {default}")
            return val
        return val or ""

    return _VAR.sub(sub, value)


def _walk(x, env):
    if isinstance(x, str):
        return interpolate(x, env)
    if isinstance(x, list):
        return [_walk(v, env) for v in x]
    if isinstance(x, dict):
        return {k: _walk(v, env) for k, v in x.items()}
    return x


def load_compose(path: str | Path, env: dict[str, str]) -> dict:
    """The compose document with anchors merged and variables substituted."""
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise ComposeError(f"{p}: cannot read: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise ComposeError(f"{p}: not valid YAML: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("services"), dict):
        raise ComposeError(f"{p}: no services")
    return _walk(doc, env)


@dataclass
class LocalService:
    name: str
    argv: list[str]
    env: dict[str, str]
    one_shot: bool = False  # others wait for it to complete
    depends_on: list[str] = field(default_factory=list)
    metrics_port: int | None = None


def local_plan(doc: dict, project_dir: Path, keep_ports: bool = False) -> list[LocalService]:
    """The services to start locally, in dependency order (skipping `lasp.bench: skip`)."""
    services = doc["services"]
    names = [n for n, s in services.items() if (s.get("labels") or {}).get("lasp.bench") != "skip"]
    one_shot = {
        dep
        for s in services.values()
        for dep, cond in _depends(s).items()
        if cond == "service_completed_successfully"
    }
    hosts = set(services)
    out = []
    for name in _order(names, services):
        svc = services[name]
        command = svc.get("command")
        if isinstance(command, str):
            command = command.split()
        if not command:
            raise ComposeError(f"service {name} has no command")
        mounts = _mounts(svc.get("volumes") or [], project_dir)
        env = {k: _localise(str(v), mounts, hosts) for k, v in _environment(svc).items()}
        argv = [_localise(str(a), mounts, hosts) for a in command]
        port = None
        if "--metrics-port" in argv:
            i = argv.index("--metrics-port") + 1
            port = int(argv[i]) if keep_ports else free_port()
            argv[i] = str(port)
        env["LASP_METRICS_ADDR"] = LOOPBACK
        if "cpus" in svc and "--cpus" not in argv:
            env["LASP_CPUS"] = str(svc["cpus"])
        if argv[0] == "lasp":
            argv = [sys.executable, "-m", "lasp.cli", *argv[1:]]
        out.append(
            LocalService(
                name, argv, env, name in one_shot, [d for d in _depends(svc) if d in names], port
            )
        )
    return out


def _depends(svc: dict) -> dict[str, str]:
    d = svc.get("depends_on") or {}
    if isinstance(d, list):
        return {k: "service_started" for k in d}
    return {k: (v or {}).get("condition", "service_started") for k, v in d.items()}


def _order(names: list[str], services: dict) -> list[str]:
    done: list[str] = []
    visiting: set[str] = set()

    def visit(n: str) -> None:
        if n in done:
            return
        if n in visiting:
            raise ComposeError(f"dependency cycle at {n}")
        visiting.add(n)
        for d in _depends(services[n]):
            if d in names:
                visit(d)
        visiting.discard(n)
        done.append(n)

    for n in names:
        visit(n)
    return done


def _environment(svc: dict) -> dict[str, str]:
    env = svc.get("environment") or {}
    if isinstance(env, list):
        env = dict(
            item.split("=", 1) if "=" in item else (item, os.environ.get(item, "")) for item in env
        )
    return {k: "" if v is None else str(v) for k, v in env.items()}


def _mounts(volumes: list, project_dir: Path) -> list[tuple[str, str]]:
    out = []
    for v in volumes:
        if isinstance(v, dict):
            src, dst = v.get("source"), v.get("target")
        else:
            parts = str(v).split(":")
            if len(parts) < 2:
                continue
            src, dst = parts[0], parts[1]
        if not src or not dst:
            continue
        host = Path(src) if os.path.isabs(src) else (project_dir / src)
        out.append((dst.rstrip("/"), str(host.resolve())))
    return sorted(out, key=lambda m: -len(m[0]))  # longest container path first


def _localise(value: str, mounts: list[tuple[str, str]], hosts: set[str]) -> str:
    for dst, src in mounts:
        if value == dst or value.startswith(dst + "/"):
            value = src + value[len(dst) :]
            break
    for host in (*hosts, "0.0.0.0"):  # tcp/router:7447 -> tcp/127.0.0.1:7447, and listen there
        value = value.replace(f"/{host}:", f"/{LOOPBACK}:")
    return value


def _command(svc: dict) -> list[str]:
    c = svc.get("command") or []
    return c.split() if isinstance(c, str) else [str(x) for x in c]


def _serves(svc: dict, what: str) -> bool:
    c = _command(svc)
    return "serve" in c and c.index("serve") + 1 < len(c) and c[c.index("serve") + 1] == what


def _method_of(svc: dict) -> str | None:
    c = _command(svc)
    if "--method" in c and c.index("--method") + 1 < len(c):
        return c[c.index("--method") + 1]
    return None


def derive_compose(methods: list[str], compose: Path = DEFAULT_COMPOSE) -> tuple[dict, list[str]]:
    """The compose topology with only the compensators of `methods`; and the detector
    services (placed on their own host when a point has a link).

    The document is read without interpolation: the rewrite is written out as a compose
    file of its own, which `lasp bench` interpolates when it runs it."""
    try:
        doc = yaml.safe_load(compose.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise ComposeError(f"{compose}: cannot read the topology: {exc}") from None
    services = doc.get("services") or {}
    comps = {n: _method_of(s) for n, s in services.items() if _serves(s, "compensator")}
    missing = [m for m in methods if m not in comps.values()]
    if missing:
        raise ComposeError(
            f"methods {missing} have no compensator in {compose.name} "
            f"(there: {sorted(m for m in comps.values() if m)})"
        )
    dropped = {n for n, m in comps.items() if m not in methods}
    for n in dropped:
        del services[n]
    for svc in services.values():
        cmd = svc.get("command")
        if isinstance(cmd, list) and "--wait-for" in cmd:
            i = cmd.index("--wait-for") + 1
            cmd[i] = ",".join(x for x in str(cmd[i]).split(",") if x not in dropped)
        _drop_dependencies(svc, dropped)
    detectors = [n for n, s in services.items() if _serves(s, "detector")]
    return doc, detectors


def _worker_of(svc: dict) -> str:
    """A detector service's worker name (its --name, else the worker's default)."""
    c = _command(svc)
    return c[c.index("--name") + 1] if "--name" in c and c.index("--name") + 1 < len(c) else WORKER


def without_detector(doc: dict, worker: str) -> dict:
    """The topology with its detector service(s) left out, and the replayer waiting for
    `worker` in their place: a detector that runs outside the launcher (lasp.client)
    joins the run under that name, and playing starts once it holds its liveliness token.

    One-shot services that only the detectors needed (the stand-in's `inputs`) go too:
    nothing would wait for them, and the launcher would take their exit for a failure.
    `doc` is a loaded compose document (load_compose); a changed copy is returned.
    """
    if not NAME.fullmatch(worker):
        raise ComposeError(f"external detector name {worker!r} is not a name "
                           "([A-Za-z0-9_.-], 1-64 chars)")
    doc = copy.deepcopy(doc)
    services = doc["services"]
    detectors = [n for n, s in services.items() if _serves(s, "detector")]
    if not detectors:
        raise ComposeError("the topology has no detector service to replace")
    if worker in services:
        raise ComposeError(f"external detector name {worker!r} is a service of the topology")
    replaced = {_worker_of(services[n]) for n in detectors}
    needed_by_them = {dep for n in detectors for dep, cond in _depends(services[n]).items()
                      if cond == "service_completed_successfully"}
    for n in detectors:
        del services[n]
    still_needed = {dep for s in services.values() for dep in _depends(s)}
    dropped = set(detectors) | (needed_by_them - still_needed)
    for n in needed_by_them - still_needed:
        del services[n]
    replayers = [s for s in services.values() if _serves(s, "replayer")]
    if not replayers:
        raise ComposeError("the topology has no replayer to wait for the external detector")
    for svc in services.values():
        _drop_dependencies(svc, dropped)
    def waits(names: str) -> str:
        return ",".join([*(x for x in names.split(",") if x and x not in replaced), worker])

    for svc in replayers:
        cmd = svc["command"] = _command(svc)
        env = _environment(svc)
        if "--wait-for" in cmd and cmd.index("--wait-for") + 1 < len(cmd):
            i = cmd.index("--wait-for") + 1
            cmd[i] = waits(cmd[i])
        elif env.get("LASP_WAIT_FOR"):
            svc["environment"] = {**env, "LASP_WAIT_FOR": waits(env["LASP_WAIT_FOR"])}
        else:
            cmd += ["--wait-for", worker]
    return doc


def _drop_dependencies(svc: dict, dropped: set[str]) -> None:
    """Remove the services in `dropped` from `svc`'s depends_on (map or list form)."""
    deps = svc.get("depends_on")
    if isinstance(deps, dict):
        for n in dropped:
            deps.pop(n, None)
    elif isinstance(deps, list):
        svc["depends_on"] = [d for d in deps if d not in dropped]
