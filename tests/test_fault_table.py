"""The fault table from hand-built runs (tests/test_swarm_faults.py measures one for real):
each fault is matched to its outages and reasons by service and time, and every way a run
can break the contract is named."""

from __future__ import annotations

import copy

from lasp.engines.fault_table import (
    MARKERS,
    fault_rows,
    markdown,
    unmatched_outages,
    violations,
)
from lasp.engines.swarm_faults import Injected, standard_faults
from lasp.launch.compose import REPO
from lasp.results.records import between
from lasp.shared.scoring.ledger import DetectionLedger

ORIGIN = 1_700_000_000_000_000  # the first tick's receipt, µs
FAULTS = {f.key: f for f in standard_faults()}


def _outage(service: str, kind: str, start: float, length: float | None, ticks: int = 0,
            dets: int = 0) -> dict:
    return {"service": service, "kind": kind, "start_s": start,
            "end_s": None if length is None else start + length, "duration_s": length,
            "ticks_missed": ticks, "detections_missed": dets}


def _report() -> dict:
    """The outages and outcome of a measured run (lasp swarm faults, 2026-12-20)."""
    outages = [_outage("detector-0", "stalled", 2.827, 4.591),
               _outage("detector-0", "gone", 3.102, 3.654),
               _outage("detector-0", "gone", 10.905, 2.166, dets=1),
               _outage("detector-0", "stalled", 15.844, 6.201, 62, 2),
               _outage("router link", "gone", 16.346, 5.136, 61, 2),
               _outage("compensator-kalman", "gone", 25.685, 4.998)]
    return {"queries": 418, "replayer": {"ticks": 480}, "outages": outages, "outcome": {
        "status": "partial",
        "reasons": ["detector-0 gone (3.7 s; 0 ticks, 0 detections missed)",
                    "detector-0 gone (2.2 s; 0 ticks, 1 detections missed)",
                    "router link gone (5.1 s; 61 ticks, 2 detections missed)",
                    "compensator-kalman gone (5.0 s; 0 ticks, 0 detections missed)",
                    "62 ticks never reached the scorer",
                    "3 detections never reached the scorer"]}}


def _injected() -> list[Injected]:
    def inj(key: str, at: float, restarted: float | None, back: float) -> Injected:
        at_us = ORIGIN + int(at * 1e6)
        return Injected(FAULTS[key], at_us, at_us, restarted, restarted is None,
                        at_us + int(back * 1e6))

    return [inj("detector-kill", 2.8, 1.8, 3.7), inj("detector-pause", 9.9, None, 3.1),
            inj("router-restart", 15.7, 2.3, 5.2), inj("compensator-cut", 24.5, None, 5.9)]


LEDGER = DetectionLedger(received=49, logged=49, repeats=0, counted=49)


def test_each_fault_gets_its_own_outages_and_reasons() -> None:
    report = _report()
    rows = {r["fault"]: r for r in fault_rows(_injected(), report, ORIGIN, LEDGER)}
    kill, pause, router, cut = (rows[k] for k in FAULTS)
    assert [o["kind"] for o in kill["outages"]] == ["stalled", "gone"]
    assert kill["reasons"] == ["detector-0 gone (3.7 s; 0 ticks, 0 detections missed)"]
    assert kill["engine"] == "task restarted in 1.8 s" and pause["engine"] == "task kept running"
    assert pause["reasons"] == ["detector-0 gone (2.2 s; 0 ticks, 1 detections missed)"]
    assert router["outage_s"] == 5.14 and [o["service"] for o in router["also"]] == ["detector-0"]
    assert cut["outages"][0]["duration_s"] == 4.998 and cut["at_s"] == 24.5
    assert unmatched_outages(list(rows.values()), report) == []
    assert violations(list(rows.values()), report, LEDGER) == []
    table = markdown(list(rows.values()), report, LEDGER, {"date": "today"}, "Docker x")
    assert "| router task killed (`docker kill`) | task restarted in 2.3 s | 5.2 s | router " \
           "link gone 5.1 s (meanwhile detector-0 stalled 6.2 s) |" in table
    assert "the scorer received 49, its log holds 49 (0 repeats), the report counts 49: 0 lost" \
        in table


def test_every_broken_promise_is_named() -> None:
    report = _report()
    report["replayer"] = None  # the run was cut short
    report["outages"][5] = _outage("compensator-kalman", "gone", 25.685, None)  # never back
    del report["outages"][4]  # the router's restart went unrecorded
    report["outcome"]["reasons"] = report["outcome"]["reasons"][:2]
    lost = DetectionLedger(received=49, logged=49, repeats=0, counted=40)
    rows = fault_rows(_injected(), report, ORIGIN, lost)
    got = violations(rows, report, lost)
    assert got[0].startswith("the run did not play to its end")
    assert got[1].startswith("9 detections reached the scorer but are not in the report")
    assert "compensator-kalman gone at 25.7 s never came back" in got
    assert "router-restart: no outage of router task killed (`docker kill`) recorded" in got
    assert "compensator-cut: its outage has no end, though the service came back" in got
    assert "compensator-cut: the run is partial without its outage among the reasons" in got
    unknown = copy.deepcopy(report)
    unknown["outcome"]["status"] = "complete"
    assert any("detector-kill: the run is complete" in v for v in violations(
        fault_rows(_injected(), unknown, ORIGIN, LEDGER), unknown, LEDGER))
    assert "does not say what the scorer received" in violations(
        rows, report, DetectionLedger(None, 49, 0, 49))[1]


def test_the_deploy_page_quotes_a_measured_table_of_every_fault() -> None:
    """docs/deploy.md's block is `lasp swarm faults --doc` output: every fault's row, none
    lost, and where it was measured (its numbers are a measurement, not checked here)."""
    block = between((REPO / "docs" / "deploy.md").read_text(), *MARKERS)
    for fault in standard_faults():
        assert f"| {fault.title} | " in block, fault.title
    assert ": 0 lost." in block and "Measured " in block and "`lasp swarm faults" in block
