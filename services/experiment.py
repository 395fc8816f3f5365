"""`lasp experiment`: a grid of full `lasp bench` runs, one table and the paper's Fig. 4 plots.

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

Methods are not a run axis: the compensators run side by side on the one detector
stream of a point (DESIGN section 2), so `methods` chooses which of them are started
(the others are dropped from the topology, which frees CPU) and reported.

A point that fails (no report, a service exited with an error, the run timed out) is
recorded with its reason and its log folder, and the experiment goes on.
"""

from __future__ import annotations

import itertools
import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from lasp.shared.netns import LinkShape

KNOWN_KEYS = {
    "name",
    "description",
    "cpus",
    "profiles",
    "net",
    "methods",
    "vary",
    "env",
    "timeout_s",
    "plot_latency",
}
LATENCY_AXES = {  # plot_latency: which measured latency the plots put on their x axis
    "processing": ("processing_ms_p50", "detector latency p50 (ms)"),
    "end_to_end": ("end_to_end_ms_p50", "end-to-end latency p50, frame to detection (ms)"),
}
REPO = Path(__file__).resolve().parents[1]
DEFAULT_COMPOSE = REPO / "docker-compose.yml"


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
    from lasp.shared.profiles import ProfileError, load_profile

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
    from lasp.shared.netns import netem_unavailable, netns_unavailable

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


# ---------------------------------------------------------------------------- topology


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
    services (placed on their own host when a point has a link)."""
    try:
        doc = yaml.safe_load(compose.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise GridError(f"{compose}: cannot read the topology: {exc}") from None
    services = doc.get("services") or {}
    comps = {n: _method_of(s) for n, s in services.items() if _serves(s, "compensator")}
    missing = [m for m in methods if m not in comps.values()]
    if missing:
        raise GridError(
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
        deps = svc.get("depends_on")
        if isinstance(deps, dict):
            for n in dropped:
                deps.pop(n, None)
        elif isinstance(deps, list):
            svc["depends_on"] = [d for d in deps if d not in dropped]
    detectors = [n for n, s in services.items() if _serves(s, "detector")]
    return doc, detectors


# ---------------------------------------------------------------------------- running


def summarise(report: dict, methods: list[str]) -> dict:
    """The numbers of one point: detector latency, streaming rate, per-method scores."""
    workers = report.get("workers") or {}
    wname = sorted(workers)[0] if workers else None
    w = workers.get(wname, {}) if wname else {}

    def stat(key: str, q: str) -> float | None:
        return (w.get(key) or {}).get(q)

    offline = (report.get("offline") or {}).get(wname, {}) if wname else {}
    return {
        "worker": wname,
        "processing_ms_p50": stat("processing_ms", "p50"),
        "processing_ms_p95": stat("processing_ms", "p95"),
        "worker_latency_ms_p50": stat("worker_latency_ms", "p50"),
        "end_to_end_ms_p50": stat("end_to_end_ms", "p50"),
        "frame_transport_ms_p50": stat("frame_transport_ms", "p50"),
        "frame_transport_ms_p95": stat("frame_transport_ms", "p95"),
        "fps": w.get("fps"),
        "frames_processed": w.get("frames_processed"),
        "played_s": report.get("played_s"),
        "drop_rate": w.get("drop_rate"),
        "cpu_share": w.get("cpu_share"),
        "threads": w.get("threads"),
        "throttle": w.get("throttle"),
        "clock_offset_us": w.get("clock_offset_us"),
        "offline_mAP": offline.get("mAP"),
        "offline_NDS": offline.get("NDS"),
        "methods": {
            m: {
                "online_mAP": e["online"].get("mAP"),
                "online_NDS": e["online"].get("NDS"),
                "online_mATE": e["online"].get("mATE"),
                "ratio": e.get("online_offline_ratio"),
                "detection_age_ms_p50": (e.get("detection_age_ms") or {}).get("p50"),
            }
            for m, e in (report.get("methods") or {}).items()
            if m in methods
        },
    }


def run_point(
    grid: Grid, point: Point, data: Path, out: Path, compose: Path, detectors: list[str]
) -> dict:
    """One full bench run; never raises for a failed run (the record says what failed)."""
    from lasp.services.launcher import BenchConfig, run_bench
    from lasp.shared.compose import ComposeError
    from lasp.shared.netns import NetnsError, Placement, TwoHosts

    run = f"{grid.name}-{point.id}"
    runs = out / "runs"
    run_dir = runs / run
    if run_dir.exists():
        shutil.rmtree(run_dir)  # a previous experiment's point of the same name
    env = {
        **grid.env,
        "LASP_CPUS": f"{point.cpus:g}",
        "LASP_PROFILE": point.profile_arg,
        **point.vary,
    }
    rec: dict = {
        "id": point.id,
        "label": point.label,
        "run": run,
        "run_dir": str(run_dir),
        "logs": str(run_dir / "logs"),
        "axes": {
            "cpus": point.cpus,
            "profile": point.profile,
            "net": point.net.name,
            "net_detail": point.net.describe(),
            **point.vary,
        },
        "status": "failed",
        "error": None,
    }
    start = time.monotonic()
    cfg = BenchConfig(
        data=data,
        runs=runs,
        run=run,
        compose=compose,
        env=env,
        timeout_s=grid.timeout_s,
        project_dir=DEFAULT_COMPOSE.parent,
    )
    hosts = None
    try:
        if point.net.two_hosts:
            hosts = TwoHosts().up()
            hosts.shape(point.net.link)
            cfg.placement = Placement(hosts, {d: "a" for d in detectors}, default="b")
            rec["hosts"] = {
                "detector": f"{hosts.ns['a']} ({hosts.address('a')})",
                "rest": f"{hosts.ns['b']} ({hosts.address('b')})",
            }
        result = run_bench(cfg)
        if hosts is not None:
            rec["qdiscs"] = hosts.qdiscs()
    except (ComposeError, NetnsError, RuntimeError, OSError) as exc:
        rec["error"] = f"{type(exc).__name__}: {exc}"
        result = None
    finally:
        if hosts is not None:
            hosts.down()
    rec["duration_s"] = round(time.monotonic() - start, 1)
    if result is None:
        return rec
    rec["exit_codes"] = result.exit_codes
    bad = {n: c for n, c in result.exit_codes.items() if c != 0}
    report = result.report
    if result.error:
        rec["error"] = result.error
    elif report is None:
        rec["error"] = "no report was written"
    elif report.get("error"):
        rec["error"] = f"the scorer reported: {report['error']}"
    elif bad:
        rec["error"] = "services exited with errors: " + ", ".join(
            f"{n} ({c})" for n, c in sorted(bad.items())
        )
    elif not report.get("workers"):
        rec["error"] = "no detections reached the scorer"
    else:
        rec["status"] = "ok"
    if report is not None and report.get("workers"):
        rec["summary"] = summarise(report, grid.methods)
    return rec


def run_experiment(
    grid: Grid,
    data: Path,
    out: Path,
    progress: Callable[[str], None] = print,
    compose: Path = DEFAULT_COMPOSE,
) -> dict:
    """Run every point of the grid; write experiment.json, experiment.md and the plots."""
    check_prerequisites(grid)
    out.mkdir(parents=True, exist_ok=True)
    doc, detectors = derive_compose(grid.methods, compose)
    derived = out / "compose.yml"
    derived.write_text(
        "# generated by lasp experiment from " + str(compose) + "\n" + yaml.safe_dump(doc)
    )
    pts = points(grid)
    result = {
        "name": grid.name,
        "description": grid.description,
        "grid_file": str(grid.path),
        "data": str(data),
        "methods": grid.methods,
        "plot_latency": grid.plot_latency,
        "compose": str(derived),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "points": [],
    }
    progress(f"experiment {grid.name}: {len(pts)} points, methods {', '.join(grid.methods)}")
    for point in pts:
        progress(f"[{point.index}/{len(pts)}] {point.id} {point.label}: running")
        try:
            rec = run_point(grid, point, data, out, derived, detectors)
        except Exception as exc:  # a bug must not lose the other points: record it, go on
            rec = {
                "id": point.id, "label": point.label, "run": f"{grid.name}-{point.id}",
                "run_dir": str(out / "runs" / f"{grid.name}-{point.id}"),
                "logs": str(out / "runs" / f"{grid.name}-{point.id}" / "logs"),
                "axes": {"cpus": point.cpus, "profile": point.profile, "net": point.net.name,
                         "net_detail": point.net.describe(), **point.vary},
                "status": "failed", "error": f"internal error: {type(exc).__name__}: {exc}",
                "duration_s": 0.0,
            }  # fmt: skip
        result["points"].append(rec)
        progress(f"[{point.index}/{len(pts)}] {point.id} " + _progress_line(rec, grid.methods))
        _write(result, out)  # after every point, so a stopped experiment keeps what it did
    result["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    _write(result, out)
    return result


def _progress_line(rec: dict, methods: list[str]) -> str:
    s = rec.get("summary") or {}
    if rec["status"] != "ok":
        return f"FAILED after {rec['duration_s']:.0f} s: {rec['error']} (logs: {rec['logs']})"
    first = methods[0]
    m = s["methods"].get(first, {})
    return (
        f"done in {rec['duration_s']:.0f} s: detector latency p50 {_f(s['processing_ms_p50'], 1)}"
        f" ms, {_f(s['fps'], 2)} FPS, {first} online mAP {_f(m.get('online_mAP'))}"
    )


def _write(result: dict, out: Path) -> None:
    (out / "experiment.json").write_text(json.dumps(result, indent=1))
    (out / "experiment.md").write_text(markdown(result))
    ok = [p for p in result["points"] if p["status"] == "ok"]
    if ok:
        plot(result, out)


# ---------------------------------------------------------------------------- output


def _f(x: float | None, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    return f"{x:.{digits}f}"


def table(result: dict) -> str:
    """The experiment table (Markdown): one row per point."""
    methods = result["methods"]
    head = (
        "| point | CPU share | profile | net | detector latency p50 / p95 (ms) | end-to-end p50 "
        "(ms) | frame transport p50 (ms) | streaming FPS | drop rate | offline mAP | "
        + " | ".join(f"{m}: online mAP / NDS / ratio" for m in methods)
        + " |"
    )
    lines = [head, "|" + "---|" * (10 + len(methods))]
    for p in result["points"]:
        a = p["axes"]
        s = p.get("summary")
        if p["status"] != "ok" or not s:
            lines.append(
                f"| {p['id']} | {a['cpus']:g} | {a['profile']} | {a['net']} | failed: "
                f"{p['error']} (logs `{p['logs']}`) |" + " |" * (5 + len(methods))
            )
            continue
        cells = [
            p["id"],
            f"{a['cpus']:g}",
            str(a["profile"]),
            str(a["net"]),
            f"{_f(s['processing_ms_p50'], 1)} / {_f(s['processing_ms_p95'], 1)}",
            _f(s["end_to_end_ms_p50"], 1),
            _f(s["frame_transport_ms_p50"], 1),
            _f(s["fps"], 2),
            _f(s["drop_rate"], 2),
            _f(s["offline_mAP"]),
        ]
        for m in methods:
            e = s["methods"].get(m)
            cells.append(
                "—"
                if not e
                else f"{_f(e['online_mAP'])} / {_f(e['online_NDS'])} / {_f(e['ratio'], 2)}"
            )
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown(result: dict) -> str:
    n_ok = sum(p["status"] == "ok" for p in result["points"])
    lines = [f"# Experiment `{result['name']}`", ""]
    if result.get("description"):
        lines += [result["description"].strip(), ""]
    lines += [
        f"Grid `{result['grid_file']}` on `{result['data']}`: {len(result['points'])} points, "
        f"{n_ok} completed. Each point is one full `lasp bench` run (its folder is "
        "`runs/<run>`). Detector latency is the worker's processing time per frame "
        "(start to result, achieved); end-to-end is the frame's data time to the detection "
        "reaching the scorer; streaming FPS = frames the worker answered / seconds played; "
        "ratio = online mAP / offline mAP of the same detections.",
        "",
        table(result),
        "",
    ]
    vary = (
        [
            k
            for k in result["points"][0]["axes"]
            if k not in ("cpus", "profile", "net", "net_detail")
        ]
        if result["points"]
        else []
    )
    if vary:
        lines += [
            "Other axes: "
            + "; ".join(
                f"{p['id']}: " + ", ".join(f"{k}={p['axes'][k]}" for k in vary)
                for p in result["points"]
            ),
            "",
        ]
    nets = {p["axes"]["net"]: p["axes"]["net_detail"] for p in result["points"]}
    lines += ["Net: " + "; ".join(f"{k} = {v}" for k, v in nets.items()), ""]
    lines += [
        "Plots: `experiment.png` (online mAP, NDS and online/offline ratio against "
        f"{LATENCY_AXES[result.get('plot_latency', 'processing')][1][:-5]}), "
        "`score_vs_fps.png` (against streaming frame rate), `ratio.png`.",
        "",
    ]
    return "\n".join(lines)


def _series(result: dict, x_key: str) -> dict[str, list[tuple[float, dict]]]:
    """method -> [(x, method entry)] sorted by x, completed points only."""
    out: dict[str, list[tuple[float, dict]]] = {}
    for p in result["points"]:
        s = p.get("summary")
        if p["status"] != "ok" or not s or s.get(x_key) is None:
            continue
        for m in result["methods"]:
            e = s["methods"].get(m)
            if e:
                out.setdefault(m, []).append(
                    (
                        float(s[x_key]),
                        {**e, "offline_mAP": s["offline_mAP"], "offline_NDS": s["offline_NDS"]},
                    )
                )
    return {k: sorted(v, key=lambda t: t[0]) for k, v in out.items()}


def plot(result: dict, out: Path) -> list[Path]:
    """experiment.png, score_vs_fps.png and ratio.png in `out`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = result["methods"]
    colours = {m: f"C{i}" for i, m in enumerate(methods)}
    markers = {m: "osD^vP*X"[i % 8] for i, m in enumerate(methods)}  # coinciding lines show
    written = []

    def lines(ax, series, key: str, offline_key: str | None) -> None:
        for m, pts in series.items():
            ax.plot(
                [x for x, _ in pts],
                [e[key] for _, e in pts],
                marker=markers[m],
                markersize=7 if markers[m] == "o" else 5,
                color=colours[m],
                label=m,
            )
        if offline_key:
            first = next(iter(series.values()), [])
            if first and all(e.get(offline_key) is not None for _, e in first):
                ax.plot(
                    [x for x, _ in first],
                    [e[offline_key] for _, e in first],
                    color="k",
                    linestyle=":",
                    marker="x",
                    label="offline",
                )
        ax.grid(alpha=0.3)

    x_key, x_label = LATENCY_AXES[result.get("plot_latency", "processing")]
    by_lat = _series(result, x_key)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for ax, key, off, ylabel in (
        (axes[0], "online_mAP", "offline_mAP", "online mAP"),
        (axes[1], "online_NDS", "offline_NDS", "online NDS"),
        (axes[2], "ratio", None, "online / offline mAP"),
    ):
        lines(ax, by_lat, key, off)
        ax.set_xlabel(x_label)
        ax.set_ylabel(ylabel)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{result['name']}: streaming scores against {x_label[:-5]}", fontsize=11)
    fig.tight_layout()
    fig.savefig(out / "experiment.png", dpi=90)
    plt.close(fig)
    written.append(out / "experiment.png")

    by_fps = _series(result, "fps")
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, key, off, ylabel in (
        (axes[0], "online_mAP", "offline_mAP", "online mAP"),
        (axes[1], "online_NDS", "offline_NDS", "online NDS"),
    ):
        lines(ax, by_fps, key, off)
        ax.set_xlabel("streaming frame rate (frames answered / s)")
        ax.set_ylabel(ylabel)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "score_vs_fps.png", dpi=90)
    plt.close(fig)
    written.append(out / "score_vs_fps.png")

    ok = [p for p in result["points"] if p["status"] == "ok" and p.get("summary")]
    fig, ax = plt.subplots(figsize=(max(5.0, 1.2 * len(ok) + 2), 3.6))
    width = 0.8 / max(1, len(methods))
    for i, m in enumerate(methods):
        ys = [(p["summary"]["methods"].get(m) or {}).get("ratio") for p in ok]
        ax.bar(
            [j + (i - (len(methods) - 1) / 2) * width for j in range(len(ok))],
            [y if y is not None else 0.0 for y in ys],
            width,
            label=m,
            color=colours[m],
        )
    ax.axhline(1.0, color="k", linewidth=0.8)
    ax.set_xticks(range(len(ok)), [f"{p['id']}\n{p['axes']['profile']}" for p in ok], fontsize=8)
    ax.set_ylabel("online / offline mAP")
    ax.set_title("Online / offline ratio per method")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "ratio.png", dpi=90)
    plt.close(fig)
    written.append(out / "ratio.png")
    return written


def grid_summary(grid: Grid) -> str:
    """What `--dry-run` prints: the points and how each would run."""
    rows = [f"{grid.name}: {len(points(grid))} points; methods {', '.join(grid.methods)}"]
    for p in points(grid):
        rows.append(f"  {p.id}  {p.label}  ({p.net.describe()})")
    return "\n".join(rows)


__all__ = [
    "Grid",
    "GridError",
    "Net",
    "Point",
    "check_prerequisites",
    "derive_compose",
    "grid_summary",
    "load_grid",
    "markdown",
    "plot",
    "points",
    "run_experiment",
    "run_point",
    "summarise",
    "table",
]
