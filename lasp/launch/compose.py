"""Reading docker-compose.yml: interpolation, and the same topology as local processes.

`lasp bench` runs what compose would run, from the same file: each service's
command and environment, with `${VAR:-default}` interpolated, volume targets
mapped back to their host paths, service host names mapped to 127.0.0.1, every
listening endpoint and metrics port bound to loopback (inside compose's own
network `tcp/0.0.0.0:...` is right; on a host it would open the run to the LAN),
`--metrics-port` values moved to free ports, and the detector's `cpu_quota`/`cpu_period`
handed to it as LASP_CPUS (the worker applies it as a CFS quota on its compute child, with
its own period setting, as docker does on the container).

The CPU share has one name, LASP_CPUS. compose's `cpus:` is not used: it fixes the
kernel's 100 ms period, and a spent quota would freeze the whole container for up to half
of it (docs/architecture.md#3-processes); the file gives `cpu_period`/`cpu_quota` instead
(see `_apply_cpu_share`).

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

from lasp.launch.ports import free_port
from lasp.shared.compute.cpu_budget import DEFAULT_PERIOD_US, cfs_budget, check_period
from lasp.shared.settings import WORKER, cpu_share
from lasp.shared.topics import NAME

REPO = Path(__file__).resolve().parents[2]  # the checkout: lasp/, shared/, services/ in it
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
    return _apply_cpu_share(_walk(doc, env))


NO_QUOTA = -1  # docker's cpu_quota for no limit
OVERRIDE = "docker-compose.override.yml"  # docker compose reads it beside the file by itself


def _apply_cpu_share(doc: dict) -> dict:
    """Give each service with a `cpu_quota` the quota of its LASP_CPUS (share x period).

    docker-compose.yml states 1 CPU as literal numbers: compose v1 reads an interpolated
    `cpu_quota` as a duration ("5000us") and v2 as an integer, so no variable can serve
    both. The loaded document is what the containers get with `lasp compose cpus SHARE`'s
    override file; a bad share is refused in the words the services use.
    """
    for name, svc in doc["services"].items():
        raw = str((svc.get("environment") or {}).get("LASP_CPUS", "")).strip()
        if "cpu_quota" not in svc or not raw:
            continue
        svc["cpu_period"], svc["cpu_quota"] = cpu_budget(raw, svc.get("cpu_period"), name)
    return doc


def cpu_budget(share: str, period: object = None, who: str = "detector") -> tuple[int, int]:
    """(cpu_period, cpu_quota) for a LASP_CPUS value; quota -1 for no limit."""
    period = period or DEFAULT_PERIOD_US
    try:
        budget = cfs_budget(cpu_share(share), period)  # checks the period too
    except ValueError as exc:
        raise ComposeError(f"{who}: LASP_CPUS={share}: {exc}") from None
    return (check_period(period), NO_QUOTA) if budget is None else budget


def cpu_override(share: str, service: str = "detector") -> str:
    """The override file that runs `service` at `share` CPUs in containers (10 ms period)."""
    period, quota = cpu_budget(share, None, service)
    return (f"# written by `lasp compose cpus {share}`: the {service} at {share} CPUs "
            f"(CFS quota {quota} us per {period} us)\n"
            f"services:\n  {service}:\n    cpu_period: {period}\n    cpu_quota: {quota}\n"
            f"    environment:\n      LASP_CPUS: \"{share}\"\n")


def cpu_share_of(svc: dict) -> str | None:
    """LASP_CPUS for a service's `cpu_quota`/`cpu_period`, if it has them."""
    if "cpu_quota" not in svc:
        return None
    quota = int(svc["cpu_quota"])
    period = int(svc.get("cpu_period") or 100_000)  # the kernel's default period
    return f"{quota / period:g}" if quota > 0 else "0"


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
        for dep, cond in depends_of(s).items()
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
        mounts = mounts_of(svc.get("volumes") or [], project_dir)
        env = {k: _localise(str(v), mounts, hosts) for k, v in environment_of(svc).items()}
        argv = [_localise(str(a), mounts, hosts) for a in command]
        port = None
        if "--metrics-port" in argv:
            i = argv.index("--metrics-port") + 1
            port = int(argv[i]) if keep_ports else free_port()
            argv[i] = str(port)
        env["LASP_METRICS_ADDR"] = LOOPBACK
        share = cpu_share_of(svc)
        if share is not None and "--cpus" not in argv:
            env["LASP_CPUS"] = share
        if argv[0] == "lasp":
            argv = [sys.executable, "-m", "lasp.cli", *argv[1:]]
        out.append(
            LocalService(
                name, argv, env, name in one_shot, [d for d in depends_of(svc) if d in names], port
            )
        )
    return out


def depends_of(svc: dict) -> dict[str, str]:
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
        for d in depends_of(services[n]):
            if d in names:
                visit(d)
        visiting.discard(n)
        done.append(n)

    for n in names:
        visit(n)
    return done


def environment_of(svc: dict) -> dict[str, str]:
    env = svc.get("environment") or {}
    if isinstance(env, list):
        env = dict(
            item.split("=", 1) if "=" in item else (item, os.environ.get(item, "")) for item in env
        )
    return {k: "" if v is None else str(v) for k, v in env.items()}


def mounts_of(volumes: list, project_dir: Path) -> list[tuple[str, str]]:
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


def host_path(value: str, mounts: list[tuple[str, str]]) -> str | None:
    """The host path of container path `value` under `mounts` (:func:`mounts_of`, longest
    first); None when no mount holds it."""
    for dst, src in mounts:
        if value == dst or value.startswith(dst + "/"):
            return src + value[len(dst) :]
    return None


def _localise(value: str, mounts: list[tuple[str, str]], hosts: set[str]) -> str:
    value = host_path(value, mounts) or value
    for host in (*hosts, "0.0.0.0"):  # tcp/router:7447 -> tcp/127.0.0.1:7447, and listen there
        value = value.replace(f"/{host}:", f"/{LOOPBACK}:")
    return value


def command_of(svc: dict) -> list[str]:
    c = svc.get("command") or []
    return c.split() if isinstance(c, str) else [str(x) for x in c]


def serves(svc: dict, what: str) -> bool:
    c = command_of(svc)
    return "serve" in c and c.index("serve") + 1 < len(c) and c[c.index("serve") + 1] == what


def method_of(svc: dict) -> str | None:
    c = command_of(svc)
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
    comps = {n: method_of(s) for n, s in services.items() if serves(s, "compensator")}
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
    detectors = [n for n, s in services.items() if serves(s, "detector")]
    return doc, detectors


def _worker_of(svc: dict) -> str:
    """A detector service's worker name (its --name, else the worker's default)."""
    c = command_of(svc)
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
    detectors = [n for n, s in services.items() if serves(s, "detector")]
    if not detectors:
        raise ComposeError("the topology has no detector service to replace")
    if worker in services:
        raise ComposeError(f"external detector name {worker!r} is a service of the topology")
    replaced = {_worker_of(services[n]) for n in detectors}
    needed_by_them = {dep for n in detectors for dep, cond in depends_of(services[n]).items()
                      if cond == "service_completed_successfully"}
    for n in detectors:
        del services[n]
    still_needed = {dep for s in services.values() for dep in depends_of(s)}
    dropped = set(detectors) | (needed_by_them - still_needed)
    for n in needed_by_them - still_needed:
        del services[n]
    replayers = [s for s in services.values() if serves(s, "replayer")]
    if not replayers:
        raise ComposeError("the topology has no replayer to wait for the external detector")
    for svc in services.values():
        _drop_dependencies(svc, dropped)
    def waits(names: str) -> str:
        return ",".join([*(x for x in names.split(",") if x and x not in replaced), worker])

    for svc in replayers:
        cmd = svc["command"] = command_of(svc)
        env = environment_of(svc)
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
