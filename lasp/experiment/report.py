"""The results of `lasp experiment`: one summary per point, the table, experiment.md.

Each point's summary is read from its run's report.json (written by the scorer,
lasp.shared.scoring); a failed point keeps its row, with the reason and its logs.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from lasp.shared.compensation.oracle import NAME as ORACLE
from lasp.shared.compensation.registry import method_label

from .grid import LATENCY_AXES
from .paper import paper_table, plot_paper
from .plots import plot


def fmt(x: float | None, digits: int = 3) -> str:
    """A number for a table cell; a missing one is a dash, never "None" or "nan"."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    return f"{x:.{digits}f}"


def summarise(report: dict, methods: list[str]) -> dict:
    """The numbers of one point: detector latency, streaming rate, per-method scores."""
    workers = report.get("workers") or {}
    wname = sorted(workers)[0] if workers else None
    w = workers.get(wname, {}) if wname else {}

    def stat(key: str, q: str) -> float | None:
        # data time where the scorer gives it (a dilated run), else the wall figure
        data_key = key.replace("_ms", "_data_ms")
        return (w.get(data_key) or w.get(key) or {}).get(q)

    offline = (report.get("offline") or {}).get(wname, {}) if wname else {}
    return {
        "worker": wname,
        "processing_ms_p50": stat("processing_ms", "p50"),
        "processing_ms_p95": stat("processing_ms", "p95"),
        "worker_latency_ms_p50": stat("worker_latency_ms", "p50"),
        "end_to_end_ms_p50": stat("end_to_end_ms", "p50"),
        "frame_transport_ms_p50": stat("frame_transport_ms", "p50"),
        "frame_transport_ms_p95": stat("frame_transport_ms", "p95"),
        "fps": w.get("fps_data", w.get("fps")),  # frames answered per second of data time
        "rate": report.get("rate", 1.0),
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
                "online_mASE": e["online"].get("mASE"),
                "online_mAOE": e["online"].get("mAOE"),
                "online_mAVE": e["online"].get("mAVE"),
                "online_mAAE": e["online"].get("mAAE"),
                "analysis_only": bool(e.get("analysis_only")),
                "by_speed": e.get("by_speed"),
                "ratio": e.get("online_offline_ratio"),
                "detection_age_ms_p50": (e.get("detection_age_ms") or {}).get("p50"),
            }
            for m, e in (report.get("methods") or {}).items()
            if m in methods or e.get("analysis_only")
        },
    }


def table(result: dict) -> str:
    """The experiment table (Markdown): one row per point; the headroom oracle (ground
    truth, analysis only) gets the last column where the runs have it."""
    methods = list(result["methods"])
    if any(ORACLE in (p.get("summary") or {}).get("methods", {}) for p in result["points"]):
        methods.append(ORACLE)
    head = (
        "| point | CPU share | profile | net | playback rate | detector latency p50 / p95 "
        "(ms) | end-to-end p50 (ms) | frame transport p50 (ms) | streaming FPS | drop rate | "
        "offline mAP | "
        + " | ".join(f"{method_label(m)}{' (analysis only)' if m == ORACLE else ''}: online "
                     "mAP / NDS / ratio" for m in methods)
        + " |"
    )
    lines = [head, "|" + "---|" * (11 + len(methods))]
    for p in result["points"]:
        a = p["axes"]
        s = p.get("summary")
        if p["status"] not in ("ok", "partial") or not s:
            lines.append(
                f"| {p['id']} | {a['cpus']:g} | {a['profile']} | {a['net']} | — | "
                f"{p['status']}: {p['error']} (logs `{p['logs']}`) |" + " |" * (5 + len(methods))
            )
            continue
        cells = [
            p["id"] if p["status"] == "ok" else f"{p['id']} (partial: {p['error']})",
            f"{a['cpus']:g}",
            str(a["profile"]),
            str(a["net"]),
            f"{a.get('rate', 1.0):g}",
            f"{fmt(s['processing_ms_p50'], 1)} / {fmt(s['processing_ms_p95'], 1)}",
            fmt(s["end_to_end_ms_p50"], 1),
            fmt(s["frame_transport_ms_p50"], 1),
            fmt(s["fps"], 2),
            fmt(s["drop_rate"], 2),
            fmt(s["offline_mAP"]),
        ]
        for m in methods:
            e = s["methods"].get(m)
            cells.append(
                "—"
                if not e
                else f"{fmt(e['online_mAP'])} / {fmt(e['online_NDS'])} / {fmt(e['ratio'], 2)}"
            )
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown(result: dict) -> str:
    """experiment.md: what was run, the table, and how to read it."""
    n_ok = sum(p["status"] == "ok" for p in result["points"])
    lines = [f"# Experiment `{result['name']}`", ""]
    if result.get("description"):
        lines += [result["description"].strip(), ""]
    prov = result.get("provenance")
    if prov:
        commit = (prov["commit"] or "?")[:10]
        lines += [f"Run {prov['date']} on {prov['machine']}, commit `{commit}`"
                  + (" (with uncommitted changes)" if prov.get("dirty") else "")
                  + f": `{prov['command']}`", ""]
    if result.get("paper"):
        lines += [paper_table(result), "", "Plot: `paper.png`. Every run's own figures follow.",
                  ""]
    lines += [
        f"Grid `{result['grid_file']}` on `{result['data']}`: {len(result['points'])} points, "
        f"{n_ok} completed. Each point is one full `lasp bench` run (its folder is "
        "`runs/<run>`). Detector latency is the worker's processing time per frame "
        "(start to result, achieved); end-to-end is the frame's data time to the detection "
        "reaching the scorer; streaming FPS = frames the worker answered / seconds played; "
        "ratio = online mAP / offline mAP of the same detections. A point played at a "
        "playback rate below 1 emulates a platform faster than this host (time dilation): "
        "its latencies and FPS are in data time.",
        "",
        table(result),
        "",
    ]
    vary = (
        [
            k
            for k in result["points"][0]["axes"]
            if k not in ("cpus", "profile", "net", "net_detail", "rate", "target_fps")
        ]
        if result["points"]
        else []
    )
    if vary:
        lines += [
            "Other axes: "
            + "; ".join(
                f"{p['id']}: " + ", ".join(f"{k}={p['axes'].get(k, '—')}" for k in vary)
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


def write(result: dict, out: Path) -> None:
    """experiment.json, experiment.md and the plots: rewritten after every point."""
    (out / "experiment.json").write_text(json.dumps(result, indent=1))
    (out / "experiment.md").write_text(markdown(result))
    ok = [p for p in result["points"] if p["status"] == "ok"]
    if ok:
        plot(result, out)
        if result.get("paper"):
            plot_paper(result, out)
