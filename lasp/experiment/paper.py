"""The paper's tables beside ours: the `paper:` block of an experiment file.

    paper:
      title: "Table IV: motion compensation, online on Orin"
      columns: [mAP, mATE]             # metrics of each row (METRICS below)
      rows:                             # one row: a point's run and one of its methods
        - {label: zero-hold, point: lasp-orin, method: zero-hold,
           paper: {mAP: 0.304, mATE: 0.680}}
      figure: bars                      # bars (rows, ours beside the paper's) or rate
      reading: free text on what the paper shows, printed under the table

`figure: rate` is the paper's Fig. 2: online mAP of every method against the streaming
rate (the data-time FPS each point's profile asks for), one line per method, with the
offline line. Rows may then be left out: every point is a row of every method.
"""

from __future__ import annotations

from pathlib import Path

from lasp.shared.compensation.oracle import NAME as ORACLE  # the scorer's headroom row
from lasp.shared.compensation.registry import method_label

METRICS = {  # column key -> (header, where in a point's summary, digits)
    "fps": ("FPS (data time)", "fps", 2),
    "latency_ms": ("latency p50 (ms, data time)", "processing_ms_p50", 0),
    "mAP": ("online mAP", "online_mAP", 3),
    "NDS": ("online NDS", "online_NDS", 3),
    "mATE": ("mATE", "online_mATE", 3),
    "mASE": ("mASE", "online_mASE", 3),
    "mAOE": ("mAOE", "online_mAOE", 3),
    "mAVE": ("mAVE", "online_mAVE", 3),
    "mAAE": ("mAAE", "online_mAAE", 3),
    "offline_mAP": ("offline mAP", "offline_mAP", 3),
    "ratio": ("online / offline", "ratio", 3),
    "age_ms": ("detection age p50 (ms)", "detection_age_ms_p50", 0),
}
WORKER_KEYS = {"fps", "processing_ms_p50", "offline_mAP"}  # read from the point, not the method
FIGURES = ("bars", "rate")


class PaperSpecError(ValueError):
    """The paper block cannot be used as written."""


def check_paper_spec(spec: object, point_names: list[str], methods: list[str]) -> dict:
    """The block, checked: known columns, rows naming existing points and methods."""
    if not isinstance(spec, dict):
        raise PaperSpecError("a mapping with title, columns, rows, figure")
    unknown = set(spec) - {"title", "columns", "rows", "figure", "reading"}
    if unknown:
        raise PaperSpecError(f"unknown keys {sorted(unknown)}")
    columns = spec.get("columns") or ["mAP"]
    bad = [c for c in columns if c not in METRICS]
    if bad:
        raise PaperSpecError(f"unknown columns {bad} (known: {sorted(METRICS)})")
    figure = str(spec.get("figure", "bars"))
    if figure not in FIGURES:
        raise PaperSpecError(f"figure is one of {list(FIGURES)}, got {figure!r}")
    rows = spec.get("rows") or []
    if not isinstance(rows, list) or (not rows and figure != "rate"):
        raise PaperSpecError("rows: a list of {label, point, method, paper}")
    checked = []
    for i, row in enumerate(rows):
        if not isinstance(row, dict) or not {"label", "method"} <= set(row):
            raise PaperSpecError(f"rows[{i}] needs a label and a method")
        if row["method"] not in [*methods, ORACLE]:
            raise PaperSpecError(f"rows[{i}]: method {row['method']!r} is not in methods")
        if point_names and row.get("point") not in point_names:
            raise PaperSpecError(f"rows[{i}]: point {row.get('point')!r} is not one of "
                                 f"{point_names}")
        paper = row.get("paper") or {}
        if not isinstance(paper, dict) or set(paper) - set(METRICS):
            raise PaperSpecError(f"rows[{i}]: paper maps column keys to the paper's figures")
        checked.append({"label": str(row["label"]), "point": row.get("point"),
                        "method": str(row["method"]), "paper": dict(paper),
                        "note": str(row.get("note", ""))})
    return {"title": str(spec.get("title", "")), "columns": list(columns), "rows": checked,
            "figure": figure, "reading": str(spec.get("reading", "")).strip()}


def _fmt(x: object, digits: int) -> str:
    if x is None or (isinstance(x, float) and x != x):
        return "—"
    return f"{float(x):.{digits}f}"


def _beside(ours: str, theirs: float | None, digits: int) -> str:
    """A cell: ours, with the paper's figure in brackets where it has one."""
    return ours if theirs is None else f"{ours} ({_fmt(theirs, digits)})"


def _point_of(result: dict, name: str | None) -> dict | None:
    for p in result["points"]:
        if p.get("name") == name or (name is None and len(result["points"]) == 1):
            return p
    return None


def _value(point: dict, method: str, column: str) -> float | None:
    s = point.get("summary") or {}
    key = METRICS[column][1]
    if key in WORKER_KEYS:
        return s.get(key)
    return (s.get("methods", {}).get(method) or {}).get(key)


def paper_rows(result: dict) -> list[dict]:
    """Each row of the paper table: ours and the paper's figures, or why ours is missing."""
    spec = result["paper"]
    rows = spec["rows"]
    if spec["figure"] == "rate" and not rows:  # every point, every method
        rows = [{"label": f"{p.get('name') or p['id']}: {method_label(m)}", "point": p.get("name"),
                 "method": m, "paper": {}, "note": ""}
                for p in result["points"] for m in [*result["methods"], ORACLE]]
    out = []
    for row in rows:
        point = _point_of(result, row["point"])
        entry = {**row, "ours": {}, "missing": None}
        if point is None:
            entry["missing"] = "not reached"
        elif point["status"] not in ("ok", "partial") or not point.get("summary"):
            entry["missing"] = f"{point['status']}: {point.get('error')}"
        else:
            entry["ours"] = {c: _value(point, row["method"], c) for c in spec["columns"]}
            entry["rate"] = (point.get("axes") or {}).get("rate")
        out.append(entry)
    return out


def rate_table(result: dict) -> str:
    """Fig. 2 as a table: one row per streaming rate, every method's online mAP."""
    methods = [*result["methods"], ORACLE]
    lines = ["| streaming rate (Hz) | latency p50 (ms, data time) | playback rate | offline mAP | "
             + " | ".join(f"{method_label(m)}{' (analysis only)' if m == ORACLE else ''}"
                          for m in methods)
             + " |", "|" + "---|" * (4 + len(methods))]
    for p in result["points"]:
        a = p.get("axes") or {}
        target = a.get("target_fps")
        head = f"{target:g}" if target else p.get("name") or p["id"]
        if p["status"] not in ("ok", "partial") or not p.get("summary"):
            lines.append(f"| {head} | {p['status']}: {p.get('error')} |"
                         + " |" * (2 + len(methods)))
            continue
        cells = [head, _fmt(_value(p, methods[0], "latency_ms"), 0),
                 f"{a.get('rate', 1.0):g}", _fmt(_value(p, methods[0], "offline_mAP"), 3)]
        cells += [_fmt(_value(p, m, "mAP"), 3) for m in methods]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paper_table(result: dict) -> str:
    """Markdown: one row per paper row, each column as `ours (paper)`."""
    spec = result["paper"]
    if spec["figure"] == "rate" and not spec["rows"]:
        title = [f"### {spec['title']}", ""] if spec["title"] else []
        reading = ["", spec["reading"]] if spec["reading"] else []
        return "\n".join([*title, rate_table(result), *reading])
    cols = spec["columns"]
    lines = []
    if spec["title"]:
        lines += [f"### {spec['title']}", ""]
    lines += ["| row | " + " | ".join(f"{METRICS[c][0]}: ours (paper)" for c in cols)
              + " | playback rate |",
              "|" + "---|" * (len(cols) + 2)]
    for row in paper_rows(result):
        label = row["label"] + (f" ({row['note']})" if row["note"] else "")
        if row["missing"]:
            cells = [_beside("—", row["paper"].get(c), METRICS[c][2]) for c in cols]
            cells[0] = _beside(f"not run ({row['missing']})", row["paper"].get(cols[0]),
                               METRICS[cols[0]][2])
            lines.append(f"| {label} | " + " | ".join(cells) + " | — |")
            continue
        cells = [_beside(_fmt(row["ours"].get(c), METRICS[c][2]), row["paper"].get(c),
                         METRICS[c][2]) for c in cols]
        rate = row.get("rate")
        lines.append(f"| {label} | " + " | ".join(cells)
                     + f" | {'—' if rate is None else f'{float(rate):g}'} |")
    if spec["reading"]:
        lines += ["", spec["reading"]]
    return "\n".join(lines)


def plot_paper(result: dict, out: Path) -> Path | None:
    """paper.png: bars (ours beside the paper's, first column) or the rate curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = result["paper"]
    rows = [r for r in paper_rows(result) if not r["missing"]]
    if not rows:
        return None
    path = out / "paper.png"
    if spec["figure"] == "rate":
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        series: dict[str, list[tuple[float, float]]] = {}
        offline: dict[float, float] = {}
        for r in rows:
            point = _point_of(result, r["point"])
            fps = _value(point, r["method"], "fps") if point else None
            target = (point or {}).get("axes", {}).get("target_fps") or fps
            mAP = _value(point, r["method"], "mAP") if point else None
            if target is None or mAP is None:
                continue
            series.setdefault(r["method"], []).append((float(target), float(mAP)))
            off = _value(point, r["method"], "offline_mAP")
            if off is not None:
                offline[float(target)] = float(off)
        for i, (m, pts) in enumerate(series.items()):
            pts.sort()
            ax.plot([x for x, _ in pts], [y for _, y in pts], marker="osD^vP*X"[i % 8],
                    label=method_label(m) + (" (analysis only)" if m.startswith(ORACLE) else ""))
        if offline:
            xs = sorted(offline)
            ax.plot(xs, [offline[x] for x in xs], "k:", marker="x", label="offline")
        ax.set_xscale("log")
        rates = sorted({x for pts in series.values() for x, _ in pts})
        ax.set_xticks(rates, [f"{x:g}" for x in rates])
        ax.minorticks_off()
        ax.set_xlabel("streaming rate (Hz, data time) = 1000 / latency ms")
        ax.set_ylabel("online mAP")
        ax.invert_xaxis()  # latency grows to the right, as in the paper's Fig. 2
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        ax.set_title(spec["title"] or result["name"], fontsize=10)
    else:
        col = "mAP" if "mAP" in spec["columns"] else spec["columns"][0]
        fig, (ax, dax) = plt.subplots(1, 2, figsize=(max(10.0, 1.8 * len(rows)), 4.6))
        xs = list(range(len(rows)))
        ours = [r["ours"].get(col) for r in rows]
        theirs = [r["paper"].get(col) for r in rows]
        ax.bar([x - 0.2 for x in xs], [o or 0.0 for o in ours], 0.4,
               label="ours (synthetic world, this host)")
        ax.bar([x + 0.2 for x in xs], [t or 0.0 for t in theirs], 0.4,
               label="paper (nuScenes)", alpha=0.6)
        ax.set_ylabel(METRICS[col][0])
        ax.set_title(spec["title"] or result["name"], fontsize=9)
        # the shape the paper shows: each row's change over the first row, in percent
        base_o, base_t = ours[0], theirs[0]
        d_o = [100 * (o / base_o - 1) if o is not None and base_o else 0.0 for o in ours]
        d_t = [100 * (t / base_t - 1) if t is not None and base_t else 0.0 for t in theirs]
        dax.bar([x - 0.2 for x in xs], d_o, 0.4, label="ours")
        dax.bar([x + 0.2 for x in xs], d_t, 0.4, label="paper", alpha=0.6)
        dax.axhline(0.0, color="k", lw=0.8)
        dax.set_ylabel(f"{METRICS[col][0]}: change over '{rows[0]['label']}' (%)", fontsize=8)
        dax.set_title("the same, relative to the first row (the paper's shape)", fontsize=9)
        for a in (ax, dax):
            a.set_xticks(xs, [r["label"] for r in rows], rotation=30, ha="right", fontsize=7)
            a.grid(alpha=0.3, axis="y")
            a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
