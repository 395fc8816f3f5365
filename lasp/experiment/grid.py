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
    dilation: auto                 # playback rate per point: auto (slower only where the
                                   # host's compute cannot reach the profile; a LASP_RATE
                                   # the file sets wins), or one rate for every point
    paper: {...}                   # a table with the paper's figures (lasp/experiment/paper.py)

Instead of the axes cpus / profiles / vary, `points:` may list the runs one by one, for
experiments that pair settings rather than cross them (a checkpoint with its own rate):

    points:
      - {name: baseline-orin, profile: orin_streampetr, env: {LASP_CHECKPOINT: a.pt}}
      - {name: lasp-orin, profile: orin, cpus: 1.0}

A `net` entry other than `local` puts the detector worker on its own test host (a
Linux network namespace joined to the rest by a veth pair, lasp.launch.netns; root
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

from lasp.launch.netns import LinkShape, netem_unavailable, netns_unavailable
from lasp.shared.profiles import RATE_PREFIX, ProfileError, load_profile

KNOWN_KEYS = {
    "name", "description", "cpus", "profiles", "net", "methods", "vary", "env", "timeout_s",
    "plot_latency", "points", "dilation", "paper",
}  # fmt: skip
POINT_KEYS = {"name", "profile", "cpus", "env", "optional"}
LATENCY_AXES = {  # plot_latency: which measured latency the plots put on their x axis
    "processing": ("processing_ms_p50", "detector latency p50 (ms)"),
    "end_to_end": ("end_to_end_ms_p50", "end-to-end latency p50, frame to detection (ms)"),
}


# libyaml's loader where built in: it refuses nesting beyond 1000 levels at once, where the
# pure-Python one took seconds to end in a RecursionError at a few hundred (the fuzzer's)
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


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
    explicit: list[ExplicitPoint] = field(default_factory=list)  # `points:` instead of axes
    dilation: str = "auto"  # "auto" or a playback rate, e.g. "0.25"
    paper: dict | None = None  # the paper-table spec, checked by lasp.experiment.paper

    @property
    def needs_hosts(self) -> bool:
        return any(n.two_hosts for n in self.net)

    @property
    def needs_netem(self) -> bool:
        return any(n.link.delay_ms for n in self.net)


@dataclass(frozen=True)
class ExplicitPoint:
    """One run of a `points:` list, as written (its profile resolved)."""

    name: str
    profile: str
    profile_arg: str
    cpus: float
    env: dict[str, str]
    optional: bool = False  # a point whose checkpoint is still to be trained is skipped


@dataclass
class Point:
    """One combination of the axes (or one entry of `points:`): one full bench run."""

    index: int
    cpus: float
    profile: str
    profile_arg: str
    net: Net
    vary: dict[str, str]
    name: str = ""  # the entry's name in a `points:` list
    optional: bool = False  # skipped (and said so) while its checkpoint does not exist

    @property
    def id(self) -> str:
        return f"p{self.index:02d}"

    @property
    def label(self) -> str:
        parts = [self.name] if self.name else []
        parts += [f"cpus={self.cpus:g}", f"profile={self.profile}", f"net={self.net.name}"]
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
    except (TypeError, ValueError, OverflowError) as exc:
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
    except UnicodeDecodeError as exc:  # the fuzzer's (tests/test_fuzz.py): was a traceback
        raise GridError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    kind = "JSON" if p.suffix == ".json" else "YAML"
    try:
        doc = json.loads(text) if p.suffix == ".json" else yaml.load(text, Loader=_YAML_LOADER)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        reason = " ".join(str(exc).split())
        raise GridError(f"{p}: not valid {kind}: {reason}") from None
    except RecursionError:  # nesting deeper than the parser's stack
        raise GridError(f"{p}: not valid {kind}: nested too deep") from None
    if not isinstance(doc, dict):
        raise GridError(f"{p}: a grid is a mapping of axes (cpus, profiles, net, methods, ...)")
    unknown = set(doc) - KNOWN_KEYS
    if unknown:
        raise GridError(f"{p}: unknown keys {sorted(unknown)} (known: {sorted(KNOWN_KEYS)})")
    try:
        cpus = [float(c) for c in _list(doc, "cpus", [1.0])]
    except (TypeError, ValueError, OverflowError):
        raise GridError(f"{p}: cpus must be numbers (a CPU share, 0 = unlimited)") from None
    if any(c < 0 or not math.isfinite(c) for c in cpus):
        raise GridError(f"{p}: cpus must be finite and >= 0")
    profiles = [str(x) for x in _list(doc, "profiles", ["orin"])]
    args = [_profile_arg(p, prof) for prof in profiles]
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
    explicit = _explicit_points(p, doc, cpus[0])
    owned = {"LASP_CPUS", "LASP_PROFILE", "LASP_RUN", "LASP_ROUTER_PORT"}
    dilation = str(doc.get("dilation", "auto"))
    if dilation != "auto":
        owned.add("LASP_RATE")  # one playback rate for all: the experiment's
        try:
            rate = float(dilation)
        except ValueError:
            rate = -1.0
        if not 0 < rate <= 1:
            raise GridError(f"{p}: dilation is auto or a playback rate in (0, 1], got "
                            f"{dilation!r}")
    for key in [*vary, *env, *(k for e in explicit for k in e.env)]:
        if key in owned:
            raise GridError(f"{p}: {key} is set by the experiment (use cpus/profiles/dilation)")
    plot_latency = str(doc.get("plot_latency", "processing"))
    if plot_latency not in LATENCY_AXES:
        raise GridError(f"{p}: plot_latency is one of {sorted(LATENCY_AXES)}")
    try:
        timeout_s = float(doc.get("timeout_s", 600.0))
    except (TypeError, ValueError, OverflowError):
        raise GridError(f"{p}: timeout_s must be a number of seconds") from None
    if not (timeout_s > 0 and math.isfinite(timeout_s)):
        raise GridError(f"{p}: timeout_s must be a number of seconds > 0")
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
        explicit=explicit,
        dilation=dilation,
        paper=_paper(p, doc, explicit, methods),
    )


def _profile_arg(grid_path: Path, prof: str) -> str:
    """What LASP_PROFILE gets for a profile as written: a name, `fps:N`, or an absolute
    path (a file is found beside the grid file); checked by loading it."""
    arg = prof
    if Path(prof).suffix and not prof.startswith(RATE_PREFIX):  # a file: beside the grid
        arg = str((grid_path.parent / prof).resolve()) if not Path(prof).is_absolute() else prof
    try:
        load_profile(arg)
    except ProfileError as exc:
        raise GridError(f"{grid_path}: profile {prof!r}: {exc}") from None
    return arg


def _explicit_points(p: Path, doc: dict, default_cpus: float) -> list[ExplicitPoint]:
    """The `points:` list, checked; it replaces the cpus / profiles / vary axes."""
    raw = doc.get("points")
    if raw is None:
        return []
    crossed = sorted({"profiles", "vary", "cpus"} & set(doc))
    if crossed:
        raise GridError(f"{p}: points: lists every run; it cannot be crossed with {crossed} "
                        "(give each point its own profile / cpus / env)")
    if not isinstance(raw, list) or not raw:
        raise GridError(f"{p}: points: is a non-empty list of runs")
    out = []
    for i, entry in enumerate(raw):
        if not isinstance(entry, dict) or "profile" not in entry:
            raise GridError(f"{p}: points[{i}] needs at least a profile")
        unknown = set(entry) - POINT_KEYS
        if unknown:
            raise GridError(f"{p}: points[{i}]: unknown keys {sorted(unknown)} "
                            f"(known: {sorted(POINT_KEYS)})")
        env = entry.get("env") or {}
        if not isinstance(env, dict):
            raise GridError(f"{p}: points[{i}]: env maps compose variables to values")
        try:
            cpus = float(entry.get("cpus", default_cpus))
        except (TypeError, ValueError, OverflowError):
            raise GridError(f"{p}: points[{i}]: cpus must be a number") from None
        if cpus < 0 or not math.isfinite(cpus):
            raise GridError(f"{p}: points[{i}]: cpus must be finite and >= 0")
        prof = str(entry["profile"])
        out.append(ExplicitPoint(
            name=str(entry.get("name") or f"point{i + 1}"), profile=prof,
            profile_arg=_profile_arg(p, prof), cpus=cpus,
            env={str(k): str(v) for k, v in env.items()},
            optional=bool(entry.get("optional", False)),
        ))
    names = [e.name for e in out]
    if len(set(names)) != len(names):
        raise GridError(f"{p}: points: names must be unique, got {names}")
    return out


def _paper(p: Path, doc: dict, explicit: list[ExplicitPoint], methods: list[str]
           ) -> dict | None:
    """The paper-table spec, checked against the points and methods it refers to."""
    if doc.get("paper") is None:
        return None
    from .paper import PaperSpecError, check_paper_spec

    try:
        return check_paper_spec(doc["paper"], [e.name for e in explicit], methods)
    except PaperSpecError as exc:
        raise GridError(f"{p}: paper: {exc}") from None


def points(grid: Grid) -> list[Point]:
    """Every combination of the axes (or the `points:` list), in the order the file lists
    them; with several nets, each explicit point runs on each."""
    if grid.explicit:
        combos = itertools.product(grid.explicit, grid.net)
        return [Point(i, e.cpus, e.profile, e.profile_arg, net, dict(e.env), e.name,
                      e.optional) for i, (e, net) in enumerate(combos, 1)]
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


REPO = Path(__file__).resolve().parents[2]


def checkpoint_path(value: str) -> Path:
    """A LASP_CHECKPOINT as written in an experiment file: relative to the repository
    root (where deploy/models is), or absolute."""
    path = Path(value)
    return path if path.is_absolute() else REPO / path


def missing_checkpoint(env: dict[str, str]) -> Path | None:
    """The checkpoint the compose variables `env` name, where it does not exist (a model
    still to be trained, or a wrong path); None if it exists or none is named."""
    ckpt = env.get("LASP_CHECKPOINT")
    return None if not ckpt or checkpoint_path(ckpt).is_file() else checkpoint_path(ckpt)


def check_prerequisites(grid: Grid) -> None:
    """Refuse a grid this machine cannot run faithfully, before any point runs: a missing
    checkpoint is refused unless its point is `optional` (a model still to be trained)."""
    for p in points(grid):
        ckpt = {**grid.env, **p.vary}.get("LASP_CHECKPOINT")
        if missing_checkpoint({**grid.env, **p.vary}) and not p.optional:
            raise GridError(f"{p.id} ({p.label}): checkpoint {ckpt} does not exist; fix the "
                            "path, or mark the point optional: true if it is still to be trained")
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
