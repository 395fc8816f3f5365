"""Running `lasp experiment`: every point of a grid as one full `lasp bench` run.

A point that fails (no report, a service exited with an error, the run timed out) is
recorded with its reason and its log folder, and the experiment goes on; a point whose
run is partial (its report's outcome) keeps its numbers and is marked as such; the results
are rewritten after every point, so a stopped experiment keeps what it did.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from pathlib import Path

import yaml

from lasp.launch.compose import DEFAULT_COMPOSE, ComposeError, derive_compose
from lasp.launch.launcher import BenchConfig, run_bench
from lasp.launch.netns import NetnsError, Placement, TwoHosts
from lasp.launch.provenance import provenance
from lasp.launch.signals import Interrupted

from .dilation_plan import Dilations, target_fps
from .grid import (
    Grid,
    GridError,
    Point,
    check_prerequisites,
    checkpoint_path,
    missing_checkpoint,
    points,
)
from .report import fmt, summarise, write


def _record(grid: Grid, point: Point, out: Path) -> dict:
    """A point's record before it runs: failed until its run proves otherwise."""
    run = f"{grid.name}-{point.id}"
    run_dir = out / "runs" / run
    return {
        "id": point.id,
        "name": point.name,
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


def point_env(grid: Grid, point: Point) -> dict[str, str]:
    """The compose variables of one point (the playback rate is added by `run_point`); a
    checkpoint path is made absolute, since the services do not run in this folder."""
    env = {
        **grid.env,
        "LASP_CPUS": f"{point.cpus:g}",
        "LASP_PROFILE": point.profile_arg,
        **point.vary,
    }
    if env.get("LASP_CHECKPOINT"):
        env["LASP_CHECKPOINT"] = str(checkpoint_path(env["LASP_CHECKPOINT"]))
    return env


def run_point(
    grid: Grid, point: Point, data: Path, out: Path, compose: Path, detectors: list[str],
    dilation: Dilations | None = None,
) -> dict:
    """One full bench run; never raises for a failed run (the record says what failed)."""
    rec = _record(grid, point, out)
    runs = out / "runs"
    run_dir = Path(rec["run_dir"])
    if run_dir.exists():
        shutil.rmtree(run_dir)  # a previous experiment's point of the same name
    env = point_env(grid, point)
    missing = missing_checkpoint(env)
    if missing:
        rec["status"], rec["duration_s"] = "skipped", 0.0
        rec["error"] = f"checkpoint {missing} does not exist (yet): train it first"
        return rec
    chosen = (dilation or Dilations(grid)).for_point(point, env)
    env["LASP_RATE"] = f"{chosen.rate:g}"
    rec["axes"]["rate"] = chosen.rate
    rec["axes"]["target_fps"] = target_fps(point.profile_arg)
    rec["dilation"] = chosen.describe()
    start = time.monotonic()
    cfg = BenchConfig(
        data=data,
        runs=runs,
        run=rec["run"],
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
    rec["notes"] = result.notes
    if result.interrupted:
        rec["interrupted"] = result.interrupted
    report = result.report
    problems = result.problems()
    if report is not None and report.get("error"):
        problems.insert(0, f"the scorer reported: {report['error']}")
    scored = report is not None and bool(report.get("workers"))
    if report is not None and not scored:
        problems.append("no detections reached the scorer")
    rec["error"] = "; ".join(problems) or None
    if not problems:
        rec["status"] = "ok"
    elif scored and result.outcome == "partial" and not result.error:
        rec["status"] = "partial"  # scored, with its reasons: marked in the table
    if scored:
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
    try:
        doc, detectors = derive_compose(grid.methods, compose)
    except ComposeError as exc:  # the grid asks for what the topology lacks
        raise GridError(str(exc)) from None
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
        "provenance": provenance(),
        "points": [],
    }
    if grid.paper:
        result["paper"] = grid.paper
    progress(f"experiment {grid.name}: {len(pts)} points, methods {', '.join(grid.methods)}")
    dilations = Dilations(grid, progress)
    try:
        for point in pts:
            progress(f"[{point.index}/{len(pts)}] {point.id} {point.label}: running")
            try:
                rec = run_point(grid, point, data, out, derived, detectors, dilations)
            except Exception as exc:  # a bug must not lose the other points: record it, go on
                rec = _record(grid, point, out)
                rec["error"] = f"internal error: {type(exc).__name__}: {exc}"
                rec["duration_s"] = 0.0
            result["points"].append(rec)
            progress(f"[{point.index}/{len(pts)}] {point.id} " + progress_line(rec, grid.methods))
            write(result, out)  # after every point, so a stopped experiment keeps what it did
            if rec.get("interrupted"):
                raise Interrupted(rec["interrupted"])
    except Interrupted as exc:  # stopped by a signal: what was done is written, then exit
        result["interrupted"] = exc.name
        write(result, out)
        raise
    result["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    write(result, out)
    return result


def progress_line(rec: dict, methods: list[str]) -> str:
    """How one point went, in one line: its reason and logs if it failed."""
    s = rec.get("summary") or {}
    if rec["status"] == "skipped":
        return f"SKIPPED: {rec['error']}"
    if rec["status"] == "partial":
        return f"PARTIAL after {rec['duration_s']:.0f} s: {rec['error']} (logs: {rec['logs']})"
    if rec["status"] != "ok":
        return f"FAILED after {rec['duration_s']:.0f} s: {rec['error']} (logs: {rec['logs']})"
    first = methods[0]
    m = s["methods"].get(first, {})
    return (
        f"done in {rec['duration_s']:.0f} s ({rec.get('dilation', 'real time')}): detector "
        f"latency p50 {fmt(s['processing_ms_p50'], 1)} ms, {fmt(s['fps'], 2)} FPS (data time), "
        f"{first} online mAP {fmt(m.get('online_mAP'))}"
    )
