"""The grid file of `lasp experiment`: its axes, checked before anything runs.

A grid file (YAML or JSON) lists the axes; every combination is one point, run as a
complete bench (its own run id and run folder) and summarised from its report:

    name: latency_sweep            # default: the file's stem
    description: free text
    cpus: [1.0]                    # detector CPU share (LASP_CPUS; 0 = unlimited)
    profiles: [rtx3090, orin]      # latency profiles: names in deploy/profiles or files
    net: [local]                   # local, or a link between two test hosts (below)
    methods: [zero-hold, kalman]   # the compensators started and reported
    vary: {LASP_RATE: ["1.0"]}     # any other compose variable, one axis each
    plot_latency: processing       # or end_to_end: the x axis of the latency plots
    env: {LASP_SPLIT: val}         # compose variables for every point
    timeout_s: 600                 # per point

A `net` entry other than `local` puts the detector worker on its own test host (a
Linux network namespace joined to the rest by a veth pair, lasp.shared.netns; root
only): `{name: veth}` is the bare link, `rate_mbit: 8` adds a tbf rate limit and
`delay_ms: 20` a netem delay, which needs the kernel's sch_netem: on a kernel without
it the grid is refused before anything runs, with that reason. Network delay is
never simulated inside the transport: what the link does is what the run measures.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from lasp.shared.netns import LinkShape, netem_unavailable, netns_unavailable
from lasp.shared.profiles import ProfileError, load_profile

KNOWN_KEYS = {
    "name", "description", "cpus", "profiles", "net", "methods", "vary", "env", "timeout_s",
    "plot_latency",
}  # fmt: skip
LATENCY_AXES = {  # plot_latency: which measured latency the plots put on their x axis
    "processing": ("processing_ms_p50", "detector latency p50 (ms)"),
    "end_to_end": ("end_to_end_ms_p50", "end-to-end latency p50, frame to detection (ms)"),
}


class GridError(ValueError):
    """The grid file cannot be run as written (the message says what to change)."""


@dataclass(frozen=True)
class Net:
    """Where the detector worker runs relative to the rest: the same host, or across a link."""

    name: str = "local"
    two_hosts: bool = False
    link: LinkShape = field(default_factory=LinkShape)

    def describe(self) -> str:
        return "one host" if not self.two_hosts else f"two hosts, {self.link.describe()}"


@dataclass
class Grid:
    """A checked grid file: every axis a list, profiles resolved to what the worker loads."""

    name: str
    path: Path
    cpus: list[float]
    profiles: list[str]  # as written
    profile_args: list[str]  # what LASP_PROFILE gets: a name or an absolute path
    net: list[Net]
    methods: list[str]
    vary: dict[str, list[str]] = field(default_factory=dict)
    env: dict[str, str] = field(default_factory=dict)
    timeout_s: float = 600.0
    description: str = ""
    plot_latency: str = "processing"

    @property
    def needs_hosts(self) -> bool:
        return any(n.two_hosts for n in self.net)

    @property
    def needs_netem(self) -> bool:
        return any(n.link.delay_ms for n in self.net)


@dataclass
class Point:
    """One combination of the axes: one full bench run."""

    index: int
    cpus: float
    profile: str
    profile_arg: str
    net: Net
    vary: dict[str, str]

    @property
    def id(self) -> str:
        return f"p{self.index:02d}"

    @property
    def label(self) -> str:
        parts = [f"cpus={self.cpus:g}", f"profile={self.profile}", f"net={self.net.name}"]
        parts += [f"{k}={v}" for k, v in self.vary.items()]
        return " ".join(parts)


def _list(doc: dict, key: str, default: list | None = None) -> list:
    val = doc.get(key, default)
    if val is None:
        raise GridError(f"the grid needs '{key}': a list of values")
    if not isinstance(val, list):
        val = [val]
    if not val:
        raise GridError(f"'{key}' is empty: give at least one value")
    return val


def _net(entry: object, i: int) -> Net:
    if entry == "local":
        return Net()
    if isinstance(entry, str):
        entry = {"name": entry}
    if not isinstance(entry, dict):
        raise GridError(f"net[{i}]: 'local' or a mapping with name/rate_mbit/delay_ms")
    unknown = set(entry) - {"name", "rate_mbit", "delay_ms", "burst_kbit", "queue_ms"}
    if unknown:
        raise GridError(f"net[{i}]: unknown keys {sorted(unknown)}")
    if entry.get("name") == "local" and len(entry) > 1:
        raise GridError(f"net[{i}]: 'local' has no link to constrain")
    if entry.get("name") == "local":
        return Net()
    try:
        link = LinkShape(
            rate_mbit=None if entry.get("rate_mbit") is None else float(entry["rate_mbit"]),
            delay_ms=None if entry.get("delay_ms") is None else float(entry["delay_ms"]),
            burst_kbit=float(entry.get("burst_kbit", 32.0)),
            queue_ms=float(entry.get("queue_ms", 400.0)),
        )
    except (TypeError, ValueError) as exc:
        raise GridError(f"net[{i}]: {exc}") from None
    name = str(entry.get("name") or link.describe().replace(" ", ""))
    return Net(name=name, two_hosts=True, link=link)


def load_grid(path: str | Path) -> Grid:
    """Read and check a grid file; profiles are loaded so a typo fails before any run."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise GridError(f"{p}: cannot read: {exc.strerror}") from None
    try:
        doc = json.loads(text) if p.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        kind = "JSON" if p.suffix == ".json" else "YAML"
        raise GridError(f"{p}: not valid {kind}: {exc}") from None
    if not isinstance(doc, dict):
        raise GridError(f"{p}: a grid is a mapping of axes (cpus, profiles, net, methods, ...)")
    unknown = set(doc) - KNOWN_KEYS
    if unknown:
        raise GridError(f"{p}: unknown keys {sorted(unknown)} (known: {sorted(KNOWN_KEYS)})")
    try:
        cpus = [float(c) for c in _list(doc, "cpus", [1.0])]
    except (TypeError, ValueError):
        raise GridError(f"{p}: cpus must be numbers (a CPU share, 0 = unlimited)") from None
    if any(c < 0 or math.isnan(c) for c in cpus):
        raise GridError(f"{p}: cpus must be >= 0")
    profiles = [str(x) for x in _list(doc, "profiles", ["orin"])]
    args = []
    for prof in profiles:
        arg = prof
        if Path(prof).suffix:  # a file: relative to the grid file
            arg = str((p.parent / prof).resolve()) if not Path(prof).is_absolute() else prof
        try:
            load_profile(arg)
        except ProfileError as exc:
            raise GridError(f"{p}: profile {prof!r}: {exc}") from None
        args.append(arg)
    nets = [_net(e, i) for i, e in enumerate(_list(doc, "net", ["local"]))]
    methods = [str(m) for m in _list(doc, "methods")]
    if len(set(methods)) != len(methods):
        raise GridError(f"{p}: methods are listed twice")
    vary = doc.get("vary") or {}
    env = doc.get("env") or {}
    if not isinstance(vary, dict) or not all(isinstance(v, list) and v for v in vary.values()):
        raise GridError(f"{p}: vary maps compose variables to non-empty lists of values")
    if not isinstance(env, dict):
        raise GridError(f"{p}: env maps compose variables to values")
    owned = {"LASP_CPUS", "LASP_PROFILE", "LASP_RUN", "LASP_ROUTER_PORT"}
    for key in [*vary, *env]:
        if key in owned:
            raise GridError(f"{p}: {key} is set by the experiment (use cpus/profiles)")
    plot_latency = str(doc.get("plot_latency", "processing"))
    if plot_latency not in LATENCY_AXES:
        raise GridError(f"{p}: plot_latency is one of {sorted(LATENCY_AXES)}")
    try:
        timeout_s = float(doc.get("timeout_s", 600.0))
    except (TypeError, ValueError):
        raise GridError(f"{p}: timeout_s must be a number of seconds") from None
    return Grid(
        name=str(doc.get("name") or p.stem),
        path=p,
        cpus=cpus,
        profiles=profiles,
        profile_args=args,
        net=nets,
        methods=methods,
        vary={str(k): [str(x) for x in v] for k, v in vary.items()},
        env={str(k): str(v) for k, v in env.items()},
        timeout_s=timeout_s,
        description=str(doc.get("description") or ""),
        plot_latency=plot_latency,
    )


def points(grid: Grid) -> list[Point]:
    """Every combination of the axes, in the order the file lists them."""
    keys = list(grid.vary)
    out = []
    combos = itertools.product(
        grid.cpus,
        list(zip(grid.profiles, grid.profile_args, strict=True)),
        grid.net,
        *(grid.vary[k] for k in keys),
    )
    for i, (cpus, (prof, arg), net, *rest) in enumerate(combos, 1):
        out.append(Point(i, cpus, prof, arg, net, dict(zip(keys, rest, strict=True))))
    return out


def check_prerequisites(grid: Grid) -> None:
    """Refuse a grid this machine cannot run faithfully, before any point runs."""
    if grid.needs_hosts:
        reason = netns_unavailable()
        if reason:
            raise GridError(
                f"the net axis needs two test hosts (network namespaces), but {reason}; "
                "use net: [local] here"
            )
    if grid.needs_netem:
        reason = netem_unavailable()
        if reason:
            raise GridError(
                f"a net delay_ms needs tc's netem, but {reason}; a rate limit (rate_mbit, "
                "tbf) is what this machine can do, and delay is never faked in the transport"
            )


def grid_summary(grid: Grid) -> str:
    """What `--dry-run` prints: the points and how each would run."""
    rows = [f"{grid.name}: {len(points(grid))} points; methods {', '.join(grid.methods)}"]
    for p in points(grid):
        rows.append(f"  {p.id}  {p.label}  ({p.net.describe()})")
    return "\n".join(rows)
