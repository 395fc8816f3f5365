"""The live gauges score a bounded window: the scorer's memory does not grow with the run."""

from __future__ import annotations

from pathlib import Path

from lasp.shared.boxes import Boxes
from lasp.shared.data.reader import Dataset
from lasp.shared.messages import Stream, Tick, encode
from lasp.shared.scoring.framing import LogRecord
from lasp.shared.scoring.live import LiveGauges, LiveWindow
from lasp.shared.scoring.recorder import Recorder
from lasp.shared.scoring.runlog import LogTail, RunLogWriter, read_log
from lasp.shared.telemetry import Telemetry

W0 = 1_800_000_000_000_000
STEP_US = 50_000  # 20 Hz


def _feed(rec: Recorder, ds: Dataset, n: int, window: LiveWindow | None = None
          ) -> list[tuple[int, int]]:
    """n ticks (and an answer each) cycling through the world's frames, recorded into the
    run log; with `window`, what the live scorer's tail of the log puts into it, and the
    window's (length, bytes) after each."""
    tail = LogTail(rec.writer.path)
    frames = [(s, f) for s in ds.scenes for f in s.frames]
    sizes = []
    for i in range(n):
        scene, f = frames[i % len(frames)]
        wall = W0 + i * STEP_US
        tick = Tick(scene=scene.token, index=f.index, t=f.timestamp + i // len(frames), wall=wall)
        answer = Stream(method="m", scene=tick.scene, index=tick.index, t=tick.t, wall=wall,
                        boxes=Boxes.empty(), t0=tick.t, seq=i, worker="w")
        rec.on_sample("lasp/r/ticks", encode(tick), wall)
        rec.on_sample("lasp/r/stream/m", encode(answer), wall + 1_000)
        if window is not None:
            for r in tail.read_new():
                window.add(r)
            sizes.append((len(window), window.nbytes))
    return sizes


def test_the_live_window_stays_the_same_size_past_its_span(
    synth_root: Path, tmp_path: Path
) -> None:
    ds = Dataset(synth_root)
    span_s = 1.0
    with RunLogWriter(tmp_path / "run.log") as writer:
        window = LiveWindow(span_s=span_s)
        sizes = _feed(Recorder(writer, Telemetry("scorer")), ds, 400, window)  # 20 s, 1 s window
    per_span = int(span_s * 1e6 / STEP_US)
    steady = sizes[2 * per_span :]
    held = {n for n, _ in steady}  # a tick and an answer per step of the span, constant
    assert len(held) == 1 and held.pop() <= 2 * (per_span + 1)
    largest = max(len(r.payload) for r in window.snapshot())
    assert max(b for _, b in steady) <= 2 * (per_span + 1) * largest
    assert window.nbytes == sum(len(r.payload) for r in window.snapshot())
    assert len(read_log(tmp_path / "run.log")[0]) == 800  # the log keeps everything
    # the gauges score the window: its queries, not the run's
    tm = Telemetry("scorer")
    LiveGauges(tm).update(window.snapshot(), ds, grace_ms=50.0)
    assert tm.value("lasp_scorer_queries") in (per_span, per_span + 1)


def test_the_byte_cap_bounds_a_burst() -> None:
    window = LiveWindow(span_s=1000.0, max_bytes=1_000)
    for i in range(100):
        window.add(LogRecord(W0 + i, "x", bytes(100)))
    assert len(window) == 10 and window.nbytes == 1_000
    assert [r.recv_wall for r in window.snapshot()] == [W0 + i for i in range(90, 100)]


def test_the_log_tail_reads_each_record_once_and_a_torn_one_when_whole(tmp_path: Path) -> None:
    from lasp.shared.scoring.framing import frame

    path = tmp_path / "run.log"
    tail = LogTail(path)
    assert tail.read_new() == []  # nothing written yet
    with RunLogWriter(path) as writer:
        for i in range(3):
            writer.append("lasp/r/ticks", bytes([i]) * 10, recv_wall=W0 + i)
    assert [r.recv_wall for r in tail.read_new()] == [W0, W0 + 1, W0 + 2]
    assert tail.read_new() == []
    record = frame(W0 + 3, "lasp/r/ticks", b"x" * 50)
    with path.open("ab") as f:  # a record half written when the tail reads
        f.write(record[:20])
    assert tail.read_new() == []
    with path.open("ab") as f:
        f.write(record[20:])
    assert [r.payload for r in tail.read_new()] == [b"x" * 50]
    assert tail.health.records == 4 and tail.health.skipped == 0


def test_the_live_gauges_score_the_log_in_a_low_priority_child(
    synth_root: Path, tmp_path: Path
) -> None:
    """The child tails the log the scorer writes and scores the same window as in-process."""
    import os
    import time

    from lasp.shared.scoring.live import window_summary

    ds = Dataset(synth_root)
    with RunLogWriter(tmp_path / "run.log") as writer:
        _feed(Recorder(writer, Telemetry("scorer")), ds, 400)
    records = read_log(tmp_path / "run.log")[0]
    newest = max(r.recv_wall for r in records)
    window = [r for r in records if r.recv_wall >= newest - 5_000_000]
    expected = window_summary(window, ds, grace_ms=50.0)
    assert expected["queries"] > 0
    tm = Telemetry("scorer")
    gauges = LiveGauges(tm)
    gauges.start(0.2, tmp_path / "run.log", synth_root, None, grace_ms=50.0, span_s=5.0)
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and not tm.value("lasp_scorer_queries"):
            time.sleep(0.2)
        assert tm.value("lasp_scorer_queries") == expected["queries"]
        assert gauges.child_pid and os.getpriority(os.PRIO_PROCESS, gauges.child_pid) == 19
        child = gauges.child_pid
    finally:
        gauges.stop()
    assert not Path(f"/proc/{child}").exists() or "zombie" in Path(f"/proc/{child}/status") \
        .read_text().lower()


def test_a_worker_is_waited_for_until_its_promised_results_arrive(tmp_path: Path) -> None:
    """An end of stream (control, higher priority) can overtake the worker's last detection:
    the scorer keeps listening until the results the end of stream counts have arrived,
    even once the worker is gone (it stopped right after: ending here lost that result)."""
    from lasp.shared.clock import now_us
    from lasp.shared.messages import Control, Detections

    def det(seq: int) -> bytes:
        w = now_us()
        return encode(Detections(worker="detector-0", seq=seq, detector="replay", scene="s",
                                 index=seq, t0=seq, w_frame=w, w_recv=w, w_start=w, w_end=w,
                                 boxes=Boxes.empty()))

    with RunLogWriter(tmp_path / "run.log") as writer:
        rec = Recorder(writer, Telemetry("scorer"))
        rec.on_sample("lasp/r/detections/detector-0", det(0), now_us())
        eos = Control(op="end_of_stream", sender="detector-0", wall=now_us(),
                      counts={"processed": 2, "dropped": 0})
        rec.on_sample("lasp/r/control", encode(eos), now_us())
        assert rec.pending({"detector-0"}) == {"detector-0"}
        assert rec.pending(set()) == {"detector-0"}  # gone, but its result is on the way
        rec.on_sample("lasp/r/detections/detector-0", det(1), now_us())
        assert rec.pending(set()) == set() and rec.pending({"detector-0"}) == set()
