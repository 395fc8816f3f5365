"""The deadline rule (docs/architecture.md#7-what-is-scored): on time, else the latest
earlier answer that had arrived (stale), else nothing; arrivals are moved onto the replayer's
clock by the run's offset."""

from __future__ import annotations

import math
from pathlib import Path

import msgpack
import pytest

from lasp.shared.boxes import Boxes
from lasp.shared.data.reader import Dataset
from lasp.shared.messages import Detections, Stream, Tick, encode
from lasp.shared.scoring.deadlines import (
    deadlines_of,
    own_answer_counts,
    queries_of,
    select_outputs,
)
from lasp.shared.scoring.records import parse_records
from lasp.shared.scoring.runlog import META_TOPIC, LogRecord
from lasp.shared.scoring.score import score_run

W0 = 1_800_000_000_000_000
STEP = 100_000  # 10 Hz sweeps, µs
GRACE = 50_000


def _tick(i: int, scene: str = "s") -> Tick:
    return Tick(scene=scene, index=i, t=i * STEP, wall=W0 + i * STEP)


def _answer(tick: Tick, method: str = "m", boxes: Boxes | None = None, t0: int = 0) -> Stream:
    return Stream(
        method=method,
        scene=tick.scene,
        index=tick.index,
        t=tick.t,
        wall=tick.wall,
        boxes=Boxes.empty() if boxes is None else boxes,
        t0=t0,
        seq=tick.index,
        worker="w",
    )


def _picked(chosen: list[tuple[Stream | None, bool]]) -> list[tuple[int | None, bool]]:
    return [(s.t if s is not None else None, stale) for s, stale in chosen]


def _meta(meta: dict) -> LogRecord:
    return LogRecord(0, META_TOPIC, msgpack.packb(meta, use_bin_type=True))


# ------------------------------------------------------------------ select_outputs


def test_an_answer_counts_up_to_its_deadline_inclusive() -> None:
    q = _tick(1)
    on_time = [(q.wall + GRACE, _answer(q))]
    assert _picked(select_outputs([q], on_time, 0, GRACE)) == [(STEP, False)]
    late = [(q.wall + GRACE + 1, _answer(q))]
    assert _picked(select_outputs([q], late, 0, GRACE)) == [(None, False)]


def test_stale_fallback_is_the_latest_earlier_answer_that_had_arrived() -> None:
    ticks = [_tick(i) for i in range(5)]
    streams = [
        (ticks[0].wall, _answer(ticks[0])),
        (ticks[1].wall + 1_000, _answer(ticks[1])),
        (ticks[2].wall + 900_000, _answer(ticks[2])),  # arrives long after queries 2 and 3
        (ticks[4].wall - 1_000, _answer(ticks[4])),  # early: for query 4 only, never earlier
    ]
    chosen = select_outputs(ticks[2:4], streams, 0, GRACE)
    # query 2: its own answer is late, t=1 had arrived; query 3: no answer of its own,
    # t=2 had still not arrived, so t=1 again (not t=4, which is for a later time)
    assert _picked(chosen) == [(STEP, True), (STEP, True)]
    assert chosen[0][0] is streams[1][1]
    assert _picked(select_outputs(ticks[4:], streams, 0, GRACE)) == [(4 * STEP, False)]


def test_nothing_when_no_answer_of_the_scene_had_arrived() -> None:
    a, b = _tick(1, "a"), _tick(1, "b")
    streams = [
        (a.wall + 500_000, _answer(a)),  # scene a's only answer: too late for its query
        (b.wall, _answer(b)),  # scene b's answer never serves scene a
    ]
    assert _picked(select_outputs([a, b], streams, 0, GRACE)) == [(None, False), (STEP, False)]
    assert _picked(select_outputs([_tick(0, "c")], streams, 0, GRACE)) == [(None, False)]
    assert select_outputs([a], [], 0, GRACE) == [(None, False)]
    assert select_outputs([], streams, 0, GRACE) == []


def test_queries_keep_their_order_across_scenes() -> None:
    a = [_tick(i, "a") for i in range(3)]
    b = [_tick(i, "b") for i in range(3)]
    streams = [(q.wall, _answer(q)) for q in (a[0], b[1], a[2])]
    chosen = select_outputs([b[2], a[1], b[0], a[2]], streams, 0, GRACE)
    assert [(s.scene if s else None, s.t if s else None, stale) for s, stale in chosen] == [
        ("b", STEP, True),
        ("a", 0, True),
        (None, None, False),
        ("a", 2 * STEP, False),
    ]


def test_late_and_missing_count_each_query_by_its_own_answer() -> None:
    ticks = [_tick(i) for i in range(5)]
    streams = [
        (ticks[0].wall + GRACE, _answer(ticks[0])),  # on time, at the deadline
        (ticks[1].wall + GRACE + 1, _answer(ticks[1])),  # late by 1 µs
        (ticks[1].wall, _answer(ticks[1])),  # ...but a duplicate came on time: the first counts
        (ticks[2].wall + 400_000, _answer(ticks[2])),  # late
        (ticks[4].wall, _answer(ticks[4])),
    ]  # tick 3: never answered
    assert own_answer_counts(ticks, streams, 0, GRACE) == (1, 1)
    # the offset moves arrivals onto the replayer's clock: 1 ms later makes query 0 late too
    assert own_answer_counts(ticks, streams, 1_000, GRACE) == (2, 1)
    assert own_answer_counts(ticks, [], 0, GRACE) == (0, 5)
    assert own_answer_counts([], streams, 0, GRACE) == (0, 0)


# ------------------------------------------------------------------ the run's clock offset


def _offset_log(offset_us: int | None, late_by_us: int) -> list[LogRecord]:
    """Three sweeps, each answered `late_by_us` after its tick on the replayer's clock, logged
    at the scorer's receive time: replayer time minus the offset (replayer minus scorer)."""
    shift = offset_us or 0
    recs = [_meta({"run": "o"} if offset_us is None else {"run": "o", "clock_offset_us": shift})]
    for i in range(3):
        tick = _tick(i)
        recs.append(LogRecord(tick.wall - shift, "lasp/o/ticks", encode(tick)))
        arrival = tick.wall + late_by_us  # replayer clock
        recs.append(LogRecord(arrival - shift, "lasp/o/stream/m", encode(_answer(tick))))
    return recs


@pytest.mark.parametrize("offset_us", [-400_000, 400_000])
def test_the_runs_clock_offset_moves_arrivals_onto_the_replayers_clock(offset_us: int) -> None:
    # on time on the replayer's clock (10 ms after each tick): fresh answers once moved
    run = parse_records(_offset_log(offset_us, late_by_us=10_000))
    deadlines = deadlines_of(run)
    assert deadlines.offset_us == offset_us
    queries = queries_of(run)
    picked = _picked(select_outputs(queries, run.streams["m"], deadlines.offset_us, GRACE))
    assert picked == [(0, False), (STEP, False), (2 * STEP, False)]
    # late on the replayer's clock (120 ms after the tick, past the grace): the previous
    # answer (arrived 30 ms before this deadline) serves, stale; the first query has none
    run = parse_records(_offset_log(offset_us, late_by_us=120_000))
    picked = _picked(select_outputs(queries, run.streams["m"], deadlines_of(run).offset_us, GRACE))
    assert picked == [(None, False), (0, True), (STEP, True)]
    # read on the scorer's clock instead, the same log scores otherwise
    ignored = _picked(select_outputs(queries, run.streams["m"], 0, GRACE))
    assert ignored != picked


def test_deadlines_hold_each_sweeps_wall_and_no_offset_is_zero() -> None:
    run = parse_records(_offset_log(None, late_by_us=0))
    d = deadlines_of(run)
    assert d.offset_us == 0
    assert d.wall_of("s", STEP) == W0 + STEP
    assert math.isnan(d.wall_of("s", 7 * STEP)) and math.isnan(d.wall_of("x", 0))


def _scene_log(ds: Dataset, offset_us: int, measured: bool = True) -> list[LogRecord]:
    """A perfect detector on every sweep of a scene, answered 2 ms after each tick, logged by
    a scorer whose clock reads the replayer's minus `offset_us` (in the meta if `measured`)."""
    shift = offset_us
    meta = {"run": "o"} | ({"clock_offset_us": offset_us} if measured else {})
    scene = ds.scenes[0]
    t_first = scene.frames[0].timestamp
    recs = [_meta(meta)]
    for f in scene.frames:
        wall = W0 + f.timestamp - t_first
        tick = Tick(scene=scene.token, index=f.index, t=f.timestamp, wall=wall)
        truth = ds.ground_truth(f)
        gt = truth.boxes.select(truth.num_pts != 0)
        on_time = tick.wall + 2_000
        answer = _answer(tick, "m", gt, f.timestamp)
        det = Detections(worker="w", seq=f.index, detector="oracle", scene=scene.token,
                         index=f.index, t0=f.timestamp, w_frame=tick.wall, w_recv=tick.wall + 1,
                         w_start=tick.wall + 2, w_end=on_time, boxes=gt)
        recs += [
            LogRecord(tick.wall - shift, "lasp/o/ticks", encode(tick)),
            LogRecord(on_time - shift, "lasp/o/stream/m", encode(answer)),
            LogRecord(on_time + 100 - shift, "lasp/o/detections/w", encode(det)),
        ]
    return recs


def test_score_run_is_the_same_on_any_scorer_clock_once_its_offset_is_known(
    synth_root: Path,
) -> None:
    ds = Dataset(synth_root)
    base = score_run(parse_records(_scene_log(ds, 0)), ds).to_dict()
    shifted = score_run(parse_records(_scene_log(ds, -400_000)), ds).to_dict()
    assert shifted.pop("scorer_clock_offset_us") == -400_000
    assert base.pop("scorer_clock_offset_us") == 0
    assert shifted == base
    assert base["methods"]["m"]["stale"] == 0 and base["methods"]["m"]["online"]["mAP"] > 0.95
    assert base["workers"]["w"]["end_to_end_ms"]["max"] == pytest.approx(2.1)
    # the offset not measured: every answer looks 400 ms late and the delays say so
    unknown = score_run(parse_records(_scene_log(ds, -400_000, measured=False)), ds).to_dict()
    assert unknown["scorer_clock_offset_us"] == 0
    assert unknown["methods"]["m"]["online"]["mAP"] < base["methods"]["m"]["online"]["mAP"]
    assert unknown["workers"]["w"]["end_to_end_ms"]["max"] == pytest.approx(402.1)
