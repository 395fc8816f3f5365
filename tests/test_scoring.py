"""Streaming scoring from a run log: what had arrived decides; the log survives a torn write."""

from __future__ import annotations

from pathlib import Path

import pytest

from lasp.shared.boxes import Boxes
from lasp.shared.data.reader import Dataset
from lasp.shared.messages import Detections, Stream, Tick, encode
from lasp.shared.scoring.deadlines import select_outputs
from lasp.shared.scoring.records import parse_records
from lasp.shared.scoring.runlog import RunLogError, RunLogWriter, read_log
from lasp.shared.scoring.score import score_run

W0 = 1_800_000_000_000_000


def _tick(scene: str, index: int, t: int, t_first: int = 0) -> Tick:
    return Tick(scene=scene, index=index, t=t, wall=W0 + t - t_first)


def _stream(method: str, tick: Tick, boxes: Boxes, t0: int, wall: int) -> Stream:
    return Stream(
        method=method,
        scene=tick.scene,
        index=tick.index,
        t=tick.t,
        wall=wall,
        boxes=boxes,
        t0=t0,
        seq=tick.index,
        worker="w",
    )


def test_selection_uses_what_had_arrived_by_the_deadline() -> None:
    ticks = [_tick("s", i, i * 100_000) for i in range(4)]
    b = Boxes.empty()
    # answer for t=0 on time, t=1 late by 200 ms, t=2 on time, none for t=3
    streams = [
        (ticks[0].wall + 1_000, _stream("m", ticks[0], b, 0, 1)),
        (ticks[1].wall + 200_000, _stream("m", ticks[1], b, 0, 1)),
        (ticks[2].wall + 5_000, _stream("m", ticks[2], b, 0, 1)),
    ]
    chosen = select_outputs(ticks, streams, 0, grace_us=50_000)
    assert [(s.t if s else None, stale) for s, stale in chosen] == [
        (0, False),
        (0, True),
        (200_000, False),
        (200_000, True),
    ]
    # with the late answer now inside a wide grace it is used fresh
    chosen = select_outputs(ticks, streams, 0, grace_us=300_000)
    assert chosen[1][0].t == 100_000 and not chosen[1][1]


def test_score_run_rewards_fresh_answers(synth_root: Path, tmp_path: Path) -> None:
    ds = Dataset(synth_root)
    scene = ds.scenes[0]
    t_first = scene.frames[0].timestamp
    log = tmp_path / "run.log"
    with RunLogWriter(log) as w:
        w.append_meta(
            {"run": "t", "epoch": {"w0": W0, "t0": t_first, "rate": 1.0}, "clock_offset_us": 0}
        )
        for f in scene.frames:
            tick = _tick(scene.token, f.index, f.timestamp, t_first)
            w.append("lasp/t/ticks", encode(tick), recv_wall=tick.wall)
            truth = ds.ground_truth(f)
            gt = truth.boxes.select(truth.num_pts != 0)  # what a perfect camera detector sees
            on_time = tick.wall + 2_000
            # "fresh": perfect boxes on time; "late": the same boxes 400 ms late.
            w.append(
                "lasp/t/stream/fresh",
                encode(_stream("fresh", tick, gt, f.timestamp, on_time)),
                recv_wall=on_time,
            )
            w.append(
                "lasp/t/stream/late",
                encode(_stream("late", tick, gt, f.timestamp, on_time)),
                recv_wall=tick.wall + 400_000,
            )
            det = Detections(
                worker="w",
                seq=f.index,
                detector="oracle",
                scene=scene.token,
                index=f.index,
                t0=f.timestamp,
                w_frame=tick.wall,
                w_recv=tick.wall + 1,
                w_start=tick.wall + 2,
                w_end=on_time,
                boxes=gt,
            )
            w.append("lasp/t/detections/w", encode(det), recv_wall=on_time + 100)
        w.append("lasp/t/stream/fresh", b"\x00garbage", recv_wall=W0)
        w.append("lasp/t/detections/w", encode(det), recv_wall=on_time + 100)  # a duplicate
    records, health = read_log(log)
    assert health.torn_tail_bytes == 0 and health.skipped == 0
    report = score_run(parse_records(records), ds, grace_ms=50)
    fresh, late = report.methods["fresh"], report.methods["late"]
    assert fresh["online"]["mAP"] > 0.95 and fresh["stale"] == 0
    assert late["online"]["mAP"] < fresh["online"]["mAP"]
    assert late["stale"] > 0
    assert report.offline["w"]["mAP"] > 0.95
    assert report.malformed == {"stream": 1} and report.duplicates == 1
    assert fresh["online_offline_ratio"] == pytest.approx(
        fresh["online"]["mAP"] / report.offline["w"]["mAP"]
    )
    # the detections' analysis-only oracle row: fresh detections need no moving
    oracle = report.methods["oracle"]
    assert oracle["analysis_only"] and oracle["online"]["mAP"] > 0.95 and "marked" not in oracle
    assert sum(b["pairs"] for b in fresh["by_speed"]["bins"].values()) > 0
    assert report.to_dict()["rate"] == 1.0


def test_torn_tail_is_skipped_and_garbage_refused(tmp_path: Path) -> None:
    log = tmp_path / "run.log"
    with RunLogWriter(log) as w:
        for i in range(5):
            w.append("x", bytes([i]) * 10)
    data = log.read_bytes()
    log.write_bytes(data[:-4])  # the writer died mid-record
    records, health = read_log(log)
    assert len(records) == 4 and health.torn_tail_bytes > 0
    (tmp_path / "bad.log").write_bytes(b"\xff\xff\xff\xff" + b"x" * 8)
    with pytest.raises(RunLogError, match="not a run log"):
        read_log(tmp_path / "bad.log")
    with pytest.raises(RunLogError, match="cannot read"):
        read_log(tmp_path / "missing.log")
    # the records before the torn one survive intact, in order
    assert [(r.topic, r.payload) for r in records] == [("x", bytes([i]) * 10) for i in range(4)]


def test_score_by_age_bins_the_ages_that_occur(synth_root: Path, tmp_path: Path) -> None:
    """At Orin-like ages (0.6-1.2 s) the score-by-age rows split the queries into quarters of
    the ages that occur, every answered query in one bin, and older answers score lower
    (fixed 0/100/200/300/500 ms edges put every query in one bin: a flat, useless plot)."""
    ds = Dataset(synth_root)
    scene = ds.scenes[0]
    frames = scene.frames
    t_first = frames[0].timestamp
    log = tmp_path / "run.log"
    lags = [7 + (i * 5) % 8 for i in range(len(frames))]  # 7..14 sweeps, mixed
    answered = 0
    with RunLogWriter(log) as w:
        w.append_meta(
            {"run": "t", "epoch": {"w0": W0, "t0": t_first, "rate": 1.0}, "clock_offset_us": 0}
        )
        for f, lag in zip(frames, lags, strict=True):
            tick = _tick(scene.token, f.index, f.timestamp, t_first)
            w.append("lasp/t/ticks", encode(tick), recv_wall=tick.wall)
            if f.index < lag:
                continue
            src = frames[f.index - lag]
            truth = ds.ground_truth(src)
            stale = truth.boxes.select(truth.num_pts != 0)  # right then, not now
            at = tick.wall + 1_000
            w.append("lasp/t/stream/held", encode(_stream("held", tick, stale, src.timestamp, at)),
                     recv_wall=at)
            answered += 1
    records, _ = read_log(log)
    rows = score_run(parse_records(records), ds, grace_ms=50).methods["held"]["mAP_by_age_ms"]
    assert len(rows) >= 3
    assert sum(r["queries"] for r in rows) == answered
    lows = [r["age_ms"][0] for r in rows]
    assert lows == sorted(lows) and 500 <= lows[0] < 700 and rows[-1]["age_ms"][0] >= 850
    assert rows[-1]["mAP"] < rows[0]["mAP"]
