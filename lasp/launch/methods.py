"""The topology's compensators, written from the compensation registry (`lasp compose methods`).

One compose service per method, the replayer's `--wait-for` and `depends_on`, the
Prometheus targets.

The registry (shared/compensation/registry.py `METHODS`) is the one list of methods;
`lasp compose methods` rewrites docker-compose.yml's generated parts and
deploy/prometheus/prometheus.yml from it (and re-renders deploy/kubernetes/, which is made
from the compose file), and tests/test_method_registry.py fails when any of them is stale.
Everything else in those files is hand-written and left as it is. A method keeps the
metrics port its service has; a new one gets the lowest port from 9103 up that no service
of the file uses.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import yaml

from lasp.shared.compensation.registry import METHODS, method_label
from lasp.shared.contract import compensator_name

from .compose import DEFAULT_COMPOSE, REPO, ComposeError, command_of, method_of, serves

PROMETHEUS = REPO / "deploy" / "prometheus" / "prometheus.yml"
BEGIN = "  # compensators: begin"
END = "  # compensators: end"
FIRST_PORT = 9103  # the compensators' metrics ports start here (router 9100, scorer 9101, ...)
_WAIT_FOR = re.compile(r'("--wait-for",\s*")([^"]*)(")')
_DEPENDS = re.compile(r"^ {6}compensator-[\w.-]+: \{condition: service_started\}\n", re.M)
_TARGET = re.compile(r'^ {6}- targets: \["compensator-[\w.-]+:\d+"\]\n'
                     r"^ {8}labels: \{service: compensator-[\w.-]+, run: __LASP_RUN__\}\n", re.M)


def metrics_ports(compose_text: str) -> dict[str, int]:
    """Every service's `--metrics-port` in the compose file, by service name."""
    services = (yaml.safe_load(compose_text) or {}).get("services") or {}
    out = {}
    for name, svc in services.items():
        c = command_of(svc)
        if "--metrics-port" in c and c.index("--metrics-port") + 1 < len(c):
            out[name] = int(c[c.index("--metrics-port") + 1])
    return out


def compose_methods(compose_text: str) -> dict[str, str]:
    """The compose file's compensator services: service name -> its `--method`."""
    services = (yaml.safe_load(compose_text) or {}).get("services") or {}
    return {n: method_of(s) or "" for n, s in services.items() if serves(s, "compensator")}


def assign_ports(compose_text: str, methods: Sequence[str]) -> dict[str, int]:
    """Each method's metrics port: the one its service has, else the lowest free one."""
    ports = metrics_ports(compose_text)
    used = set(ports.values())
    out = {}
    for m in methods:
        port = ports.get(compensator_name(m))
        if port is None:
            port = FIRST_PORT
            while port in used:
                port += 1
            used.add(port)
        out[m] = port
    return out


def _block(method: str, port: int) -> str:
    """One compensator service, as the hand-written services are laid out."""
    name = compensator_name(method)
    label = method_label(method)
    said = f'  # the report\'s "{label}" row\n' if label != method else ""
    health = (f"\"import urllib.request as u; u.urlopen('http://127.0.0.1:{port}/metrics', "
              "timeout=2)\"")
    return (f"{said}  {name}:\n"
            "    <<: *lasp-service\n"
            f'    command: ["lasp", "serve", "compensator", "--method", "{method}",\n'
            f'              "--metrics-port", "{port}"]\n'
            "    healthcheck:\n"
            "      <<: *metrics-health\n"
            f'      test: ["CMD", "python", "-c", {health}]\n')


def render_compose(compose_text: str, methods: Sequence[str] | None = None) -> str:
    """The compose file with its compensator services, the replayer's `--wait-for` and
    `depends_on` entries written for `methods` (default: the registry's, in its order)."""
    methods = list(METHODS if methods is None else methods)
    ports = assign_ports(compose_text, methods)
    head, begin, rest = compose_text.partition(BEGIN)
    old, end, tail = rest.partition(END)
    if not begin or not end:
        raise ComposeError(f"the compose file has no {BEGIN.strip()!r} ... {END.strip()!r}")
    header = old.split("\n", 1)[0]  # the begin line's own comment, kept
    blocks = "\n".join(_block(m, ports[m]) for m in methods)
    text = f"{head}{begin}{header}\n{_header_comment()}\n{blocks}\n{end}{tail}"

    def wait_for(match: re.Match) -> str:
        kept = [x for x in match[2].split(",") if x and not x.startswith("compensator-")]
        return f"{match[1]}{','.join([*kept, *map(compensator_name, methods)])}{match[3]}"

    text, n = _WAIT_FOR.subn(wait_for, text)
    if n != 1:
        raise ComposeError(f"the compose file has {n} `--wait-for` arguments, not 1")
    entries = "".join(f"      {compensator_name(m)}: {{condition: service_started}}\n"
                      for m in methods)
    return _replace_run(text, _DEPENDS, entries,
                        "the replayer's depends_on names no compensator to replace",
                        "the compensators of the replayer's depends_on are not together")


def _replace_run(text: str, pattern: re.Pattern, new: str, none: str, apart: str) -> str:
    """`text` with the one contiguous run of `pattern`'s matches replaced by `new`
    (ComposeError `none` when there is no match, `apart` when the matches are not together)."""
    found = list(pattern.finditer(text))
    if not found:
        raise ComposeError(none)
    start, stop = found[0].start(), found[-1].end()
    if "".join(m[0] for m in found) != text[start:stop]:
        raise ComposeError(apart)
    return text[:start] + new + text[stop:]


def _header_comment() -> str:
    return ("  # One service per method of shared/compensation/registry.py, in its order, all "
            "answering\n  # from the one detector stream: written by `lasp compose methods` "
            "(edit the registry,\n  # not these lines; tests/test_method_registry.py fails "
            "when they are stale).")


def render_prometheus(prometheus_text: str, ports: Mapping[str, int]) -> str:
    """prometheus.yml with one target per compensator (`ports`: method -> metrics port) in
    place of the compensator targets it had."""
    targets = "".join(
        f'      - targets: ["{compensator_name(m)}:{p}"]\n'
        f"        labels: {{service: {compensator_name(m)}, run: __LASP_RUN__}}\n"
        for m, p in ports.items())
    return _replace_run(prometheus_text, _TARGET, targets,
                        "prometheus.yml has no compensator target to replace",
                        "prometheus.yml's compensator targets are not together")


def rendered(compose: Path = DEFAULT_COMPOSE, prometheus: Path = PROMETHEUS,
             methods: Sequence[str] | None = None) -> dict[Path, str]:
    """The compose file and prometheus.yml as the registry (or `methods`) makes them."""
    methods = list(METHODS if methods is None else methods)
    compose_text = render_compose(compose.read_text(), methods)
    ports = assign_ports(compose_text, methods)
    return {compose: compose_text,
            prometheus: render_prometheus(prometheus.read_text(), ports)}


def stale(compose: Path = DEFAULT_COMPOSE, prometheus: Path = PROMETHEUS) -> list[Path]:
    """The files whose compensator parts differ from what the registry makes."""
    return [path for path, text in rendered(compose, prometheus).items()
            if path.read_text() != text]
