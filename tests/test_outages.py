"""Outages and the run outcome, from hand-built run data (the fault tests do it for real)."""

from __future__ import annotations

import numpy as np
from helpers.messages import T

from lasp.shared import messages as m
from lasp.shared.boxes import Boxes
from lasp.shared.messages import STARTED
from lasp.shared.scoring.framing import LogRecord
from lasp.shared.scoring.ledger import detection_ledger
from lasp.shared.scoring.outages import find_outages, missed_detections, missing_times
from lasp.shared.scoring.outcome import run_outcome
from lasp.shared.scoring.records import RunData, parse_records
from lasp.shared.scoring.runlog import RunLogWriter

W0 = 1_700_000_000_000_000
DT = 83_333


def _run(n: int = 60, lost_ticks: tuple[int, ...] = (), lost_dets: tuple[int, ...] = (),
         eos: tuple[str, ...] = ("replayer", "detector-0", "compensator-zero-hold")) -> RunData:
    run = RunData(meta={})
    for i in range(n):
        if i not in lost_ticks:
            tick = m.Tick(scene="s1", index=i, t=T + i * DT, wall=W0 + i * DT)
            run.ticks.append((W0 + i * DT + 500, tick))
    run.tick_records = len(run.ticks)
    for k in range(n // 3):
        if k in lost_dets:
            continue
        i = 3 * k
        det = m.Detections(worker="detector-0", seq=k, detector="x", scene="s1", index=i,
                           t0=T + i * DT, w_frame=W0, w_recv=W0, w_start=W0, w_end=W0,
                           boxes=Boxes.empty())
        run.detections.append((W0 + i * DT + 200_000, det))
    end = W0 + n * DT + 1000
    for sender in eos:
        counts = {"ticks": n} if sender == "replayer" else {}
        run.controls.append((end, m.Control(op="end_of_stream", sender=sender, wall=end,
                                            counts=counts)))
    return run


def test_missing_sequence_numbers_get_interpolated_receive_times() -> None:
    got = missing_times(np.array([0, 1, 4, 5]), np.array([0, 10, 40, 50]))
    assert got.tolist() == [20, 30]
    assert missing_times(np.array([3]), np.array([7])).size == 0


def test_a_clean_run_is_complete() -> None:
    run = _run()
    assert find_outages(run) == []
    assert run_outcome(run, [], None, ["zero-hold"]) == {"status": "complete", "reasons": []}


def test_a_service_gone_mid_run_is_an_outage_with_what_went_missing() -> None:
    run = _run(lost_ticks=(20, 21, 22), lost_dets=(6,))  # det 6: received at 1.7 s
    a, b = W0 + 19 * DT + 600, W0 + 23 * DT
    run.alive += [(W0, "replayer", True), (a, "replayer", False), (b, "replayer", True),
                  (W0 + 40 * DT, "compensator-zero-hold", False)]
    outages = find_outages(run)
    assert [(o.service, o.kind) for o in outages] == [("replayer", "gone"),
                                                        ("compensator-zero-hold", "gone")]
    rep, comp = outages
    assert rep.ticks_missed == 3 and rep.detections_missed == 1 and rep.end_us == b
    assert comp.end_us is None
    out = run_outcome(run, outages, None, ["zero-hold"])
    assert out["status"] == "partial"
    assert any("3 ticks never reached" in r for r in out["reasons"])
    assert any("never came back" in r for r in out["reasons"])


def test_going_away_after_the_end_of_stream_is_no_outage() -> None:
    run = _run()
    run.alive.append((W0 + 61 * DT, "detector-0", False))
    assert find_outages(run) == []


def test_results_that_stop_while_ticks_flow_are_a_stall() -> None:
    run = _run(n=120)
    # the worker's results from 2 s to 6 s never came: a stall, not a liveliness loss
    run.detections = [(r, d) for r, d in run.detections if not (2e6 < r - W0 < 6e6)]
    (o,) = find_outages(run)
    assert o.service == "detector-0" and o.kind == "stalled"
    assert (o.end_us - o.start_us) / 1e6 > 3.5
    # shown, but a long gap alone (one slow frame looks the same) does not make it partial
    out = run_outcome(run, [o], None, ["zero-hold"])
    assert "stalled" in out["notes"][0]
    assert not any("stalled" in r for r in out["reasons"])  # (the removed results are)


def test_no_detections_or_no_queries_is_a_failed_run() -> None:
    run = _run()
    run.detections = []
    assert run_outcome(run, [], None, [])["status"] == "failed"
    assert run_outcome(run, [], "the log holds no ticks", [])["status"] == "failed"


def test_a_missing_end_of_stream_is_named() -> None:
    run = _run(eos=("replayer", "detector-0"))
    out = run_outcome(run, [], None, ["zero-hold"])
    assert out["status"] == "partial"
    assert "no end of stream from compensator-zero-hold" in out["reasons"]


def test_everyone_vanishing_with_the_scorer_is_one_outage_of_the_router_link() -> None:
    run = _run()
    a, b = W0 + 20 * DT, W0 + 30 * DT
    for s in ("scorer", "replayer", "detector-0", "router"):
        run.alive += [(a + 1000, s, False), (b + 2000, s, True)]
    run.alive += [(W0 + 40 * DT, "compensator-zero-hold", False)]  # on its own, later
    services = [o.service for o in find_outages(run)]
    assert services == ["router link", "compensator-zero-hold"]


def test_a_looped_playback_is_not_counted_as_lost_ticks() -> None:
    run = _run()
    run.tick_records = 2 * len(run.ticks)  # the same 60 ticks arrived twice
    end = run.controls[0][0]
    run.controls[0] = (end, m.Control(op="end_of_stream", sender="replayer", wall=end,
                                      counts={"ticks": 120}))
    assert run_outcome(run, [], None, ["zero-hold"])["status"] == "complete"


RESTARTED = W0 + 30 * DT  # when the engine started the detector again


def _restarted_worker() -> list[LogRecord]:
    """Ten results of a detector's first process, eight of the one the engine restarted
    (seq from 0 again), and one of the first re-delivered (a repeat)."""
    records = []
    for started, seqs, at in ((W0 - 60_000_000, range(10), 0), (RESTARTED, range(8), 40)):
        for k in seqs:
            i = at + k
            det = m.Detections(worker="detector-0", seq=k, detector="x", scene="s1", index=i,
                               t0=T + i * DT, w_frame=W0, w_recv=W0, w_start=W0, w_end=W0,
                               boxes=Boxes.empty(), info={STARTED: started})
            records.append(LogRecord(W0 + i * DT + 100, "lasp/r/detections/detector-0",
                                     m.encode(det)))
    return [*records, records[3]]


def test_a_worker_the_engine_restarted_is_a_new_stream_not_repeats() -> None:
    """A killed and restarted detector numbers its results from 0 again; each of its
    processes is a stream of its own (Detections.info `started_us`): its new results are
    neither dropped as repeats of the old ones nor counted as missing."""
    second = RESTARTED
    run = parse_records(_restarted_worker())
    assert len(run.detections) == 18 and run.duplicates == 1
    assert missed_detections(run).size == 0
    # the end of stream speaks for the process that sent it: all of its 8 arrived
    run.controls.append((W0 + 60 * DT, m.Control(
        op="end_of_stream", sender="detector-0", wall=W0 + 60 * DT,
        counts={"processed": 8, "dropped": 0, STARTED: second})))
    out = run_outcome(run, [], None, [])
    assert not any("detections never reached" in r for r in out["reasons"]), out
    # one of the second process' results lost on the way is found as before
    del run.detections[12]
    assert missed_detections(run).size == 1


def test_the_ledger_holds_what_reached_the_scorer_against_the_report(tmp_path) -> None:
    """Received 19 (one a repeat): a report that counts 18 lost none, one that counts only
    the first process' 10 (repeats by the old rule) lost 8."""
    with RunLogWriter(tmp_path / "run.log") as log:
        for rec in _restarted_worker():
            log.append(rec.topic, rec.payload, rec.recv_wall)
    report = {"log": {"received": {"detections": 19, "ticks": 60}},
              "workers": {"detector-0": {"frames_processed": 18}}}
    ledger = detection_ledger(tmp_path / "run.log", report)
    assert ledger.to_dict() == {"received": 19, "logged": 19, "repeats": 1, "counted": 18,
                                "lost": 0}
    report["workers"]["detector-0"]["frames_processed"] = 10
    assert detection_ledger(tmp_path / "run.log", report).lost == 8
