"""The fault table: each fault injected under the engine (swarm_faults.py) beside what the
run's report says of it, and the design contract's checks on both
(docs/architecture.md#8-how-a-run-ends).

Per fault, the contract asks: the run goes on and ends with a report; the outage is
recorded as an interval with its length (the service came back, so the interval ends);
the run is partial, with that outage among its reasons; and no detection that reached the
scorer is missing from the report (the ledger, shared/scoring/ledger.py). `violations`
names every check that fails; `markdown` is the table docs/deploy.md quotes, between
:data:`MARKERS`, with the command, date and machine it was measured with.
"""

from __future__ import annotations

import contextlib

from lasp.shared.scoring.ledger import DetectionLedger

from .swarm_faults import Injected

MARKERS = ("<!-- swarm faults: begin -->", "<!-- swarm faults: end -->")
SLACK_US = 1_500_000  # an outage this close to its fault's window is the fault's


def _during(inj: Injected, report: dict, origin_us: int) -> list[dict]:
    """The report's outages that began between the fault and its service's return (the
    scorer's clock; report times are seconds from the first tick)."""
    lo, hi = inj.at_us - SLACK_US, inj.back_us + SLACK_US
    return [o for o in report.get("outages") or [] if lo <= origin_us + o["start_s"] * 1e6 <= hi]


def _reason_of(outage: dict, reasons: list[str]) -> str | None:
    """The outcome's reason line for `outage` (run_outcome writes `service kind (N.N s; ...`)."""
    head = f"{outage['service']} {outage['kind']} ("
    for r in reasons:
        if r.startswith(head):
            length = r[len(head):].split(" s;", 1)[0]
            if outage["duration_s"] is None and length.startswith("never"):
                return r
            with contextlib.suppress(ValueError):
                if outage["duration_s"] is not None and abs(
                        float(length) - outage["duration_s"]) <= 0.051:
                    return r
    return None


def _brief(o: dict) -> dict:
    return {k: o[k] for k in ("service", "kind", "start_s", "duration_s", "ticks_missed",
                              "detections_missed")}


def fault_rows(injected: list[Injected], report: dict, origin_us: int,
               ledger: DetectionLedger) -> list[dict]:
    """One row per fault: what was done, what the engine did, what the report recorded (the
    fault's own outages, and the others that began meanwhile)."""
    outcome = report.get("outcome") or {}
    reasons = list(outcome.get("reasons") or [])
    rows = []
    for inj in injected:
        during = _during(inj, report, origin_us)
        mine = [o for o in during if o["service"] == inj.fault.outage]
        ended = bool(mine) and all(o["duration_s"] is not None for o in mine)
        rows.append({
            "fault": inj.fault.key,
            "title": inj.fault.title,
            "at_s": round((inj.at_us - origin_us) / 1e6, 2),  # the report's time axis
            "engine": (f"task restarted in {inj.restarted_s:.1f} s" if inj.restarted_s is not None
                       else "task kept running" if inj.same_task else "task replaced"),
            "back_s": round(inj.back_s, 2),
            "outages": [_brief(o) for o in mine],
            "also": [_brief(o) for o in during if o not in mine],
            "outage_s": round(sum(o["duration_s"] for o in mine), 2) if ended else None,
            "status": outcome.get("status"),
            "reasons": [r for r in (_reason_of(o, reasons) for o in mine) if r],
            "lost": ledger.lost,
        })
    return rows


def unmatched_outages(rows: list[dict], report: dict) -> list[dict]:
    """Outages the report holds that no fault's row shows (listed below the table)."""
    claimed = [o for r in rows for o in (*r["outages"], *r["also"])]
    return [o for o in report.get("outages") or []
            if not any(o["service"] == c["service"] and o["start_s"] == c["start_s"]
                       for c in claimed)]


def violations(rows: list[dict], report: dict, ledger: DetectionLedger) -> list[str]:
    """Every way the run failed the contract (empty: it behaved as
    docs/architecture.md#8-how-a-run-ends says)."""
    out = []
    if not report.get("replayer"):
        out.append("the run did not play to its end (no end of stream from the replayer)")
    if ledger.received is None:
        out.append("the report does not say what the scorer received (log.received)")
    elif ledger.lost:
        out.append(f"{ledger.lost} detections reached the scorer but are not in the report "
                   f"({ledger.to_dict()})")
    for o in report.get("outages") or []:
        if o["duration_s"] is None:
            out.append(f"{o['service']} {o['kind']} at {o['start_s']:.1f} s never came back")
    for r in rows:
        if not r["outages"]:
            out.append(f"{r['fault']}: no outage of {r['title']} recorded")
        elif r["outage_s"] is None:
            out.append(f"{r['fault']}: its outage has no end, though the service came back")
        gone = [o for o in r["outages"] if o["kind"] == "gone"]
        if r["status"] != "partial" or not gone or len(r["reasons"]) < len(gone):
            out.append(f"{r['fault']}: the run is {r['status']} without its outage among the "
                       "reasons")
    return out


def _missed(row: dict) -> str:
    ticks = sum(o["ticks_missed"] for o in row["outages"])
    dets = sum(o["detections_missed"] for o in row["outages"])
    return f"{ticks} ticks, {dets} detections"


def _outage(o: dict) -> str:
    length = "never back" if o["duration_s"] is None else f"{o['duration_s']:.1f} s"
    return f"{o['service']} {o['kind']} {length}"


def markdown(rows: list[dict], report: dict, ledger: DetectionLedger, provenance: dict,
             engine: str) -> str:
    """The table, its one run's ledger and outcome, and where it was measured."""
    lines = [
        "| fault | engine | back on the bus | outage recorded | missed meanwhile | run outcome "
        "| detections lost |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        outage = ", ".join(_outage(o) for o in r["outages"]) or "none"
        if r["also"]:
            outage += f" (meanwhile {', '.join(_outage(o) for o in r['also'])})"
        reason = "; ".join(r["reasons"]) or "none of its own"
        lines.append(f"| {r['title']} | {r['engine']} | {r['back_s']:.1f} s | {outage} | "
                     f"{_missed(r)} | {r['status']}: {reason} | {r['lost']} |")
    d = ledger.to_dict()
    lines += ["", f"One run, the faults in this order ({report.get('queries')} queries scored). "
              f"Detections: the scorer received {d['received']}, its log holds {d['logged']} "
              f"({d['repeats']} repeats), the report counts {d['counted']}: {d['lost']} lost."]
    other = unmatched_outages(rows, report)
    if other:
        lines.append("Other outages in the report: " + "; ".join(
            f"{_outage(o)} at {o['start_s']:.1f} s" for o in other) + ".")
    lines += ["", f"Measured {provenance.get('date')} on {provenance.get('machine')} "
              f"({engine}), commit `{(provenance.get('commit') or '?')[:10]}`, with "
              f"`{provenance.get('command')}`."]
    return "\n".join(lines)
