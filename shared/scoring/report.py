"""The final report of a run: JSON (everything), Markdown (the table people read) and PNG plots."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..compensation import registry
from ..compensation.kalman import KalmanCompensator
from .run_report import RunReport

METHOD_ORDER = tuple(registry.available_methods())  # the registry's order
Report = RunReport | dict  # a fresh report, or one read back from report.json


def as_dict(report: Report) -> dict:
    """The report.json form of a report (what the tables and plots read)."""
    return report.to_dict() if isinstance(report, RunReport) else report


def _f(x: float | None, digits: int = 3) -> str:
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def rate_of(report: Report) -> float:
    """The run's playback rate (data time per wall time); 1 for reports from before it was
    recorded."""
    return float(as_dict(report).get("rate") or 1.0)


def method_names(report: Report) -> list[str]:
    """The report's methods in table order: the registered ones first, then others by name,
    then the analysis-only entries (the oracle) last."""
    methods = as_dict(report).get("methods", {})
    return sorted(
        methods,
        key=lambda m: (bool(methods[m].get("analysis_only")),
                       METHOD_ORDER.index(m) if m in METHOD_ORDER else 99, m),
    )


def method_label(report: Report, method: str) -> str:
    """How tables name a method: its own label where it has one (the oracle says it is
    ground truth, for analysis only), else the registry's (`kalman (held)`), else its
    name."""
    return str(as_dict(report)["methods"][method].get("label") or registry.method_label(method))


def method_rows(report: Report) -> list[dict]:
    """One row per method, in a stable order: the bench table. Latencies are data time
    (wall x rate) when the run was played at a rate other than 1."""
    report = as_dict(report)
    workers = report.get("workers", {})
    w = next(iter(workers.values()), {})
    dilated = rate_of(report) != 1.0
    lat = w.get("worker_latency_data_ms" if dilated else "worker_latency_ms") or (
        w.get("worker_latency_ms", {}))
    rows = []
    for m in method_names(report):
        e = report["methods"][m]
        rows.append(
            {
                "method": m,
                "label": method_label(report, m),
                "analysis_only": bool(e.get("analysis_only")),
                "online_mAP": e["online"].get("mAP"),
                "online_NDS": e["online"].get("NDS"),
                "online_mATE": e["online"].get("mATE"),
                "offline_mAP": e["offline"].get("mAP"),
                "ratio": e.get("online_offline_ratio"),
                "latency_p50_ms": lat.get("p50"),
                "latency_p95_ms": lat.get("p95"),
                "drop_rate": w.get("drop_rate"),
                "age_p50_ms": e["detection_age_ms"].get("p50"),
                "unanswered": e.get("unanswered"),
                "stale": e.get("stale"),
                "late": e.get("late"),
                "marked": e.get("marked"),
            }
        )
    return rows


def outcome_lines(report: Report) -> list[str]:
    """The run's status and, unless it is complete, every reason (report.md and console)."""
    out = as_dict(report).get("outcome") or {}
    status = out.get("status", "unknown")
    lines = [f"**Outcome: {status}**"]
    lines += [f"- {r}" for r in out.get("reasons", [])]
    lines += [f"- note: {n}" for n in out.get("notes", [])]
    return lines


def outage_table(report: Report) -> list[str]:
    """Every outage of the run as a Markdown table (none: no lines)."""
    rows = as_dict(report).get("outages") or []
    if not rows:
        return []
    lines = ["| service | kind | from (s) | to (s) | duration (s) | ticks missed | "
             "detections missed |", "|" + "---|" * 7]
    for o in rows:
        lines.append(f"| {o['service']} | {o['kind']} | {_f(o['start_s'], 1)} | "
                     f"{_f(o['end_s'], 1) if o['end_s'] is not None else 'never back'} | "
                     f"{_f(o['duration_s'], 1)} | {o['ticks_missed']} | "
                     f"{o['detections_missed']} |")
    return lines


def dilation_line(report: Report) -> str:
    """What time the latencies are in: the playback rate and the time dilation it gives."""
    r = rate_of(report)
    if r == 1.0:
        return "time dilation: none (played at rate 1: data time = wall time)"
    how = f"{1 / r:.3g}x slower" if r < 1 else f"{r:.3g}x faster"
    return (f"time dilation: played at rate {r:g} (data time runs {how} than wall time); "
            "latencies below are in data time = wall x rate")


def format_table(report: Report) -> str:
    """The per-method table as Markdown (also printed by `lasp bench`); the analysis-only
    oracle row is labelled so, and last."""
    unit = "ms" if rate_of(report) == 1.0 else "ms, data time"
    head = (
        "| method | online mAP | online NDS | online mATE | offline mAP | online/offline "
        f"| latency p50 ({unit}) | latency p95 ({unit}) | drop rate | detection age p50 (ms) |"
    )
    lines = [head, "|" + "---|" * 10]
    for r in method_rows(report):
        name = r["label"] if not r["marked"] else (
            f"{r['label']} (**{r['marked']}**; {r['unanswered']} unanswered, "
            f"{r['stale']} stale, {r['late']} late)")
        lines.append(
            f"| {name} | {_f(r['online_mAP'])} | {_f(r['online_NDS'])} | "
            f"{_f(r['online_mATE'])} | {_f(r['offline_mAP'])} | {_f(r['ratio'])} | "
            f"{_f(r['latency_p50_ms'], 1)} | {_f(r['latency_p95_ms'], 1)} | "
            f"{_f(r['drop_rate'])} | {_f(r['age_p50_ms'], 1)} |"
        )
    return "\n".join(lines)


def speed_table(report: Report) -> list[str]:
    """Matched centre error of each method's online answers per GT-speed bin (Markdown
    lines; none if no method has a breakdown)."""
    report = as_dict(report)
    names = [m for m in method_names(report) if report["methods"][m].get("by_speed")]
    if not names:
        return []
    first = report["methods"][names[0]]["by_speed"]
    bins = list(first["bins"])
    lines = [
        "| method | " + " | ".join(f"GT {b}" for b in bins) + " |",
        "|" + "---|" * (len(bins) + 1),
    ]
    for m in names:
        cells = report["methods"][m]["by_speed"]["bins"]
        lines.append(f"| {method_label(report, m)} | " + " | ".join(
            f"{_f(c['median_m'], 2)} m (n={c['pairs']}, recall {_f(c['recall'], 2)})"
            if c["pairs"] else f"— (n=0 of {c['gt']})" for c in (cells[b] for b in bins))
            + " |")
    return ["## Online error by ground-truth speed", "",
            f"Median BEV centre error of matched pairs (same class, within "
            f"{first['match_m']:g} m, greedy by score, score >= {first['score_floor']:g}) at "
            "each query time; n = pairs, recall = pairs / GT boxes of that speed. The "
            "oracle moves each detection by the true motion of its object: what is left "
            "in its row is the detector's own error.", "", *lines, ""]


def clock_line(clock: dict) -> str:
    """The simulated clock in words (report.md): mode, latency source, seed."""
    latency = {"profile": "a seeded draw from the latency profile per frame",
               "measured": f"measured compute time x {clock.get('factor', 1.0):g}"}.get(
        str(clock.get("latency")), "unknown")
    seed = f", seed {clock['seed']}" if "seed" in clock else ""
    return (f"simulated (lockstep virtual time, {clock.get('rounds', '?')} rounds); latency: "
            f"{latency}{seed}")


def markdown(report: Report) -> str:
    """report.md: the table, each worker's delays, the replayer's timing, trajectories."""
    report = as_dict(report)
    lines = [f"# LASP-Stream run `{report.get('run')}`", ""]
    if "rate" in report:
        lines += [f"**{dilation_line(report)}**", ""]
    if report.get("detector"):
        lines += [f"**Detector:** {report['detector']}", ""]
    if report.get("clock"):
        lines += [f"**Clock:** {clock_line(report['clock'])}", ""]
    if report.get("error"):
        lines += [f"**Error:** {report['error']}", ""]
    if report.get("outcome"):
        lines += [*outcome_lines(report), ""]
    if report.get("outages"):
        lines += ["## Outages", "", "Seconds from the first tick; gone = liveliness token "
                  "lost, stalled = no results while ticks flowed.", "",
                  *outage_table(report), ""]
    lines += [
        f"Queries: {report.get('queries')}, grace {report.get('grace_ms')} ms. "
        "Online = what had arrived by each query time (stale answers count, missing ones "
        "are empty); offline = the same detections scored at their own frame times.",
        "",
        format_table(report),
        "",
    ]
    held = KalmanCompensator.held_name
    if held in report.get("methods", {}):
        lines += [f"{method_label(report, held)} is the Kalman tracker answering with its "
                  "tracks where they stood at their data time (the latest detection's), not "
                  "moved to the query time: its gain over zero-hold is what fusing frames "
                  "wins (association, smoothing, tracks kept through misses, certainty-ranked "
                  "scores), and kalman's gain over it what moving the tracks to the query "
                  "time wins.", ""]
    if any(e.get("analysis_only") for e in report.get("methods", {}).values()):
        lines += ["The oracle row is ground truth, for analysis only: each detection that "
                  "had arrived, moved by the true motion of the object it matches from its "
                  "data time to the query time: the most that moving the latest detections "
                  "can win back. It is no ceiling for a method that fuses frames (a tracker "
                  "can beat it), and no compensator of the run.", ""]
    lines += speed_table(report)
    dilated = rate_of(report) != 1.0
    for name, w in report.get("workers", {}).items():
        lines += [
            f"## Worker `{name}` ({w.get('detector')})",
            "",
            f"- frames processed {w['frames_processed']} of {w['frames_published']} "
            f"(drop rate {_f(w['drop_rate'])}); CPU share {w.get('cpu_share')}, "
            f"{w.get('threads')} compute threads, throttle {w.get('throttle')}",
        ]
        for key in (
            "processing_ms",
            "worker_latency_ms",
            "frame_transport_ms",
            "detection_transport_ms",
            "end_to_end_ms",
        ):
            s = w[key]
            data = w.get(key.replace("_ms", "_data_ms")) if dilated else None
            lines.append(
                f"- {key.replace('_ms', '').replace('_', ' ')}: p50 {_f(s['p50'], 2)} ms, "
                f"p95 {_f(s['p95'], 2)} ms, max {_f(s['max'], 2)} ms"
                + (" wall" if dilated else "")
                + (f"; data time p50 {_f(data['p50'], 2)} ms, p95 {_f(data['p95'], 2)} ms, "
                   f"max {_f(data['max'], 2)} ms" if data else "")
            )
        if w.get("fps") is not None:
            lines.append(f"- streaming rate {_f(w['fps'], 2)} frames per second of play"
                         + (f" ({_f(w.get('fps_data'), 2)} per second of data time)"
                            if dilated else ""))
        lines.append("")
    rp = report.get("replayer")
    if rp:
        lines += ["## Replayer", "",
                  f"- {rp.get('frames')} frames; put late by p50 {rp.get('jitter_p50_us')} µs, "
                  f"p99 {rp.get('jitter_p99_us')} µs, max {rp.get('jitter_max_us')} µs; "
                  + (f"timer thread SCHED_FIFO priority {rp['realtime_priority']}"
                     if rp.get("realtime_priority") else "normal scheduling (no real-time "
                     "priority)")]
        if "period_p50_us" in rp:
            lines.append(f"- frame period p50 {rp['period_p50_us'] / 1e3:.3f} ms for "
                         f"{rp['period_asked_p50_us'] / 1e3:.3f} ms asked (ratio "
                         f"{rp['period_ratio_ppm'] / 1e6:.4f}, error p99 "
                         f"{rp['period_error_p99_us']} µs)")
        lines.append("")
    if report.get("trajectory"):
        t = report["trajectory"]
        lines += [
            "## Predicted trajectories",
            "",
            f"minADE {_f(t['minADE'])} m, minFDE {_f(t['minFDE'])} m, miss rate "
            f"{_f(t['miss_rate'])} over {t['count']} matched boxes",
            "",
        ]
    if report.get("malformed"):
        lines += [f"Malformed messages dropped: {report['malformed']}", ""]
    if skipped := skipped_line(report):
        lines += [f"**Run log:** {skipped}", ""]
    lines += ["Plots: `latency.png`, `score_vs_age.png`, `methods.png`.", ""]
    return "\n".join(lines)


def skipped_line(report: Report) -> str | None:
    """One line on the damaged records the log reader skipped, None if it skipped none."""
    log = as_dict(report).get("log") or {}
    if not log.get("skipped"):
        return None
    offsets = ", ".join(str(o) for o in log.get("skipped_offsets", []))
    more = ", ..." if log["skipped"] > len(log.get("skipped_offsets", [])) else ""
    return (f"{log['skipped']} damaged record(s) skipped ({log.get('skipped_bytes')} bytes at "
            f"byte offsets {offsets}{more}); every valid record was scored")


def write_report(
    report: Report, out_dir: str | Path, latencies_ms: dict[str, np.ndarray]
) -> Path:
    """report.json, report.md and the plots into out_dir; returns the Markdown path."""
    report = as_dict(report)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(json.dumps(report, indent=1, default=_json_default))
    md = out / "report.md"
    md.write_text(markdown(report))
    _plots(report, out, latencies_ms)
    return md


def _json_default(x: object) -> object:
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(type(x).__name__)


def _plots(report: dict, out: Path, latencies_ms: dict[str, np.ndarray]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name, lat in latencies_ms.items():
        if len(lat):
            ax.hist(lat, bins=30, alpha=0.6, label=name)
    ax.set_xlabel("detector latency, frame receipt to answer (ms)")
    ax.set_ylabel("frames")
    ax.set_title("Detector latency")
    if latencies_ms:
        ax.legend()
    fig.tight_layout()
    fig.savefig(out / "latency.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for method, e in report.get("methods", {}).items():
        rows = e.get("mAP_by_age_ms") or []
        if rows:
            x = [(r["age_ms"][0] + (r["age_ms"][1] or r["age_ms"][0] + 200)) / 2 for r in rows]
            ax.plot(x, [r["mAP"] for r in rows], marker="o", label=method_label(report, method))
    ax.set_xlabel("age of the detection behind the answer (ms; quarters of the queries)")
    ax.set_ylabel("online mAP of those queries")
    ax.set_title("Score by detection age")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "score_vs_age.png", dpi=110)
    plt.close(fig)

    rows = method_rows(report)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    x = np.arange(len(rows))
    ax.bar(x - 0.2, [r["online_mAP"] or 0 for r in rows], 0.4, label="online mAP")
    ax.bar(x + 0.2, [r["offline_mAP"] or 0 for r in rows], 0.4, label="offline mAP")
    ax.set_xticks(x, [r["label"] for r in rows], rotation=15, fontsize=7)
    ax.set_ylabel("mAP")
    ax.set_title("Online vs offline per method")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "methods.png", dpi=110)
    plt.close(fig)
