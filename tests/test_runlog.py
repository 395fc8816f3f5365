"""The run log is salvageable: a damaged record costs only itself, wherever it is, and a
restarted scorer's appended records read; logs of the old format still read."""

from __future__ import annotations

import struct
from pathlib import Path

import msgpack
import pytest

from lasp.cli import main
from lasp.shared.data.reader import Dataset
from lasp.shared.messages import Detections, Stream, Tick, encode
from lasp.shared.scoring.framing import MAGIC, MAX_OFFSETS, frame
from lasp.shared.scoring.run import score_and_report
from lasp.shared.scoring.runlog import RunLogError, RunLogWriter, read_log


def _payload(i: int) -> bytes:
    return bytes([i % 251]) * (50 + 7 * i)


def _write(path: Path, n: int, first: int = 0) -> list[int]:
    """n records on topic "x" (payload i, recv_wall i); the byte offset of each."""
    offsets = []
    with RunLogWriter(path) as w:
        for i in range(first, first + n):
            offsets.append(path.stat().st_size if path.exists() else 0)
            w.append("x", _payload(i), recv_wall=i)
    return offsets


def _legacy_record(i: int) -> bytes:
    """A record as the writer wrote them before the marker: length, msgpack body."""
    body = msgpack.packb([i, "x", _payload(i)], use_bin_type=True)
    return struct.pack("<I", len(body)) + body


def _walls(path: Path) -> list[int]:
    records, _ = read_log(path)
    assert all(r.payload == _payload(r.recv_wall) and r.topic == "x" for r in records)
    return [r.recv_wall for r in records]


def test_a_complete_log_reads_with_nothing_skipped(tmp_path: Path) -> None:
    log = tmp_path / "run.log"
    _write(log, 10)
    records, health = read_log(log)
    assert [r.recv_wall for r in records] == list(range(10))
    assert (health.records, health.skipped, health.torn_tail_bytes) == (10, 0, 0)


def test_garbage_in_the_middle_is_skipped_and_reading_resumes(tmp_path: Path) -> None:
    log = tmp_path / "run.log"
    offsets = _write(log, 10)
    data = log.read_bytes()
    garbage = b"\x00\xff" * 300 + MAGIC + b"\x10\x00\x00\x00junk"  # even a stray marker
    log.write_bytes(data[: offsets[4]] + garbage + data[offsets[4]:])
    assert _walls(log) == list(range(10))
    _, health = read_log(log)
    assert health.skipped == 1 and health.offsets == [offsets[4]]
    assert health.skipped_bytes == len(garbage) and health.torn_tail_bytes == 0


def test_a_corrupted_record_costs_only_itself(tmp_path: Path) -> None:
    log = tmp_path / "run.log"
    offsets = _write(log, 10)
    data = bytearray(log.read_bytes())
    data[offsets[6] + 20] ^= 0x01  # one bit in record 6's body: its checksum fails
    log.write_bytes(bytes(data))
    assert _walls(log) == [i for i in range(10) if i != 6]
    _, health = read_log(log)
    assert health.offsets == [offsets[6]] and health.skipped_bytes == offsets[7] - offsets[6]


def test_valid_records_after_a_torn_one_are_read(tmp_path: Path) -> None:
    log = tmp_path / "run.log"
    offsets = _write(log, 5)
    log.write_bytes(log.read_bytes()[:-10])  # the scorer died writing record 4
    assert _walls(log) == [0, 1, 2, 3]
    assert read_log(log)[1].torn_tail_bytes == log.stat().st_size - offsets[4]
    _write(log, 3, first=5)  # a restarted scorer appends to the same log
    assert _walls(log) == [0, 1, 2, 3, 5, 6, 7]
    _, health = read_log(log)
    assert (health.skipped, health.offsets, health.torn_tail_bytes) == (1, [offsets[4]], 0)


def test_a_torn_header_before_appended_records(tmp_path: Path) -> None:
    log = tmp_path / "run.log"
    offsets = _write(log, 3)
    log.write_bytes(log.read_bytes()[: offsets[2] + 3])  # only part of the marker got out
    _write(log, 2, first=3)
    assert _walls(log) == [0, 1, 3, 4]
    assert read_log(log)[1].offsets == [offsets[2]]


def test_old_logs_still_read_and_take_appended_records(tmp_path: Path) -> None:
    log = tmp_path / "run.log"
    old = b"".join(_legacy_record(i) for i in range(6))
    log.write_bytes(old)
    assert _walls(log) == list(range(6))
    # torn in its last record's payload: read as it was, a torn tail
    log.write_bytes(old[:-20])
    records, health = read_log(log)
    assert len(records) == 5 and health.torn_tail_bytes == len(_legacy_record(5)) - 20
    # a restarted (new) scorer appends more than the torn record still claims: the torn
    # record must not swallow them
    _write(log, 4, first=6)
    assert _walls(log) == [0, 1, 2, 3, 4, 6, 7, 8, 9]
    start = len(old) - len(_legacy_record(5))
    assert read_log(log)[1].offsets == [start]


def test_garbage_in_an_old_log_is_skipped(tmp_path: Path) -> None:
    log = tmp_path / "run.log"
    recs = [_legacy_record(i) for i in range(6)]
    at = sum(len(r) for r in recs[:3])
    log.write_bytes(b"".join(recs[:3]) + b"\x93" * 5 + b"\x07" * 40 + b"".join(recs[3:]))
    assert _walls(log) == list(range(6))
    assert read_log(log)[1].offsets == [at]


def test_payloads_holding_the_marker_do_not_confuse_resync(tmp_path: Path) -> None:
    log = tmp_path / "run.log"
    fake = MAGIC + struct.pack("<II", 4, 0) + b"abcd"  # a record-looking payload, bad crc
    with RunLogWriter(log) as w:
        w.append("x", fake * 3, recv_wall=0)
        w.append("x", _payload(1), recv_wall=1)
    data = log.read_bytes()
    log.write_bytes(b"\x01\x02\x03" + data[5:])  # the first record's head is damaged
    records, health = read_log(log)
    assert [r.recv_wall for r in records] == [1] and health.offsets == [0]


def test_offsets_are_capped_the_count_is_not(tmp_path: Path) -> None:
    log = tmp_path / "run.log"
    offsets = _write(log, 30)
    data = log.read_bytes()
    pieces, expected = [], []
    for k, (a, b) in enumerate(zip(offsets, [*offsets[1:], len(data)], strict=True)):
        pieces.append(data[a:b])
        if k < 25:
            expected.append(sum(map(len, pieces)))
            pieces.append(b"bad")
    log.write_bytes(b"".join(pieces))
    records, health = read_log(log)
    assert len(records) == 30 and health.skipped == 25
    assert health.offsets == expected[:MAX_OFFSETS] and health.skipped_bytes == 75


def test_what_is_not_a_run_log_is_refused(tmp_path: Path) -> None:
    (tmp_path / "bad.log").write_bytes(b"\xff\xff\xff\xff" + b"x" * 8)
    with pytest.raises(RunLogError, match="not a run log"):
        read_log(tmp_path / "bad.log")
    with pytest.raises(RunLogError, match="cannot read"):
        read_log(tmp_path / "missing.log")
    (tmp_path / "empty.log").write_bytes(b"")
    assert read_log(tmp_path / "empty.log")[0] == []
    (tmp_path / "torn.log").write_bytes(MAGIC + b"\x01")  # died in the first write
    records, health = read_log(tmp_path / "torn.log")
    assert records == [] and health.torn_tail_bytes == 5


def _scored_log(ds: Dataset, path: Path) -> list[int]:
    """A small run of the synthetic world (a fresh method, an oracle worker); the byte
    offset of every record."""
    scene = ds.scenes[0]
    t_first = scene.frames[0].timestamp
    w0 = 1_800_000_000_000_000
    offsets = []
    with RunLogWriter(path) as w:
        w.append_meta({"run": "salvage", "clock_offset_us": 0})
        for f in scene.frames:
            wall = w0 + f.timestamp - t_first
            tick = Tick(scene=scene.token, index=f.index, t=f.timestamp, wall=wall)
            truth = ds.ground_truth(f)
            gt = truth.boxes.select(truth.num_pts != 0)
            stream = Stream(method="fresh", scene=scene.token, index=f.index, t=f.timestamp,
                            wall=wall + 2_000, boxes=gt, t0=f.timestamp, seq=f.index, worker="w")
            det = Detections(worker="w", seq=f.index, detector="oracle", scene=scene.token,
                             index=f.index, t0=f.timestamp, w_frame=wall, w_recv=wall + 1,
                             w_start=wall + 2, w_end=wall + 2_000, boxes=gt)
            for topic, msg, recv in (("lasp/salvage/ticks", tick, wall),
                                     ("lasp/salvage/stream/fresh", stream, wall + 2_000),
                                     ("lasp/salvage/detections/w", det, wall + 2_100)):
                offsets.append(path.stat().st_size)
                w.append(topic, encode(msg), recv_wall=recv)
    return offsets


def _numbers(report: dict) -> dict:
    return {k: report[k] for k in ("queries", "methods", "workers", "offline", "malformed")}


def test_every_valid_record_is_scored_and_the_damage_reported(
    synth_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ds = Dataset(synth_root)
    intact = tmp_path / "intact" / "run.log"
    intact.parent.mkdir()
    offsets = _scored_log(ds, intact)
    data = intact.read_bytes()
    k = 3 * (len(offsets) // 6) + 1  # a stream answer in the middle of the run
    assert b"stream/fresh" in data[offsets[k] : offsets[k + 1]]
    # the same run without that answer, and with it damaged plus garbage after it
    without = tmp_path / "without" / "run.log"
    without.parent.mkdir()
    without.write_bytes(data[: offsets[k]] + data[offsets[k + 1] :])
    damaged = tmp_path / "damaged" / "run.log"
    damaged.parent.mkdir()
    bad = bytearray(data[offsets[k] : offsets[k + 1]])
    bad[-5] ^= 0xFF
    torn = frame(1, "lasp/salvage/ticks", b"cut short by a crash")[:-4]
    damaged.write_bytes(data[: offsets[k]] + bytes(bad) + data[offsets[k + 1] :] + torn)
    reports = {p.parent.name: score_and_report(p, ds, 50.0, p.parent).to_dict()
               for p in (intact, without, damaged)}
    assert _numbers(reports["damaged"]) == _numbers(reports["without"])
    assert _numbers(reports["damaged"]) != _numbers(reports["intact"])
    assert reports["intact"]["log"] | {"path": None} == {
        "path": None, "records": len(offsets) + 1, "torn_tail_bytes": 0, "skipped": 0,
        "skipped_bytes": 0, "skipped_offsets": []}
    assert reports["damaged"]["log"] | {"path": None} == {
        "path": None, "records": len(offsets), "torn_tail_bytes": len(torn), "skipped": 1,
        "skipped_bytes": offsets[k + 1] - offsets[k], "skipped_offsets": [offsets[k]]}
    assert f"offsets {offsets[k]})" in (damaged.parent / "report.md").read_text()
    assert main(["score", "--log", str(damaged), "--data", str(synth_root)]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"warning: 1 damaged record(s) skipped ({offsets[k + 1] - offsets[k]} bytes "
                   f"at byte offsets {offsets[k]}); every valid record was scored"]
