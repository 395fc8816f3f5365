"""The scorer's durable, append-only run log.

Every message the scorer receives is appended as it arrives — its local receive
wall time, its topic and the raw payload — so a crash of the scorer loses
nothing that had reached it, and `lasp score --log FILE` re-scores a run from
the log alone. Each record is a 4-byte little-endian length and a msgpack
array; a torn last record (a crash mid-write) is detected and skipped.
"""

from __future__ import annotations

import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path

import msgpack

META_TOPIC = "_meta"  # a dict describing the run (dataroot, scenes, grace, epoch, offsets)
_HEADER = struct.Struct("<I")
MAX_RECORD = 256 * 1024 * 1024


@dataclass(frozen=True)
class LogRecord:
    recv_wall: int  # us, the scorer's clock
    topic: str
    payload: bytes


class RunLogWriter:
    """Appends records with one write() each (in the kernel at once) and fsyncs periodically."""

    def __init__(self, path: str | Path, fsync_every_s: float = 0.5) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self._fsync_every = fsync_every_s
        self._last_sync = time.monotonic()
        self.records = 0

    def append(self, topic: str, payload: bytes | memoryview, recv_wall: int | None = None) -> None:
        wall = time.time_ns() // 1000 if recv_wall is None else recv_wall
        body = msgpack.packb([wall, topic, bytes(payload)], use_bin_type=True)
        os.write(self._fd, _HEADER.pack(len(body)) + body)
        self.records += 1
        if time.monotonic() - self._last_sync > self._fsync_every:
            self.sync()

    def append_meta(self, meta: dict) -> None:
        self.append(META_TOPIC, msgpack.packb(meta, use_bin_type=True))

    def sync(self) -> None:
        os.fsync(self._fd)
        self._last_sync = time.monotonic()

    def close(self) -> None:
        if self._fd >= 0:
            self.sync()
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RunLogError(ValueError):
    """A run log that cannot be read at all (missing, or not a run log)."""


def read_log(path: str | Path) -> tuple[list[LogRecord], int]:
    """All complete records, and how many trailing bytes were a torn record."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise RunLogError(f"{p}: cannot read run log: {exc.strerror}") from None
    records: list[LogRecord] = []
    pos, n = 0, len(data)
    while pos + _HEADER.size <= n:
        (size,) = _HEADER.unpack_from(data, pos)
        if size > MAX_RECORD:
            raise RunLogError(f"{p}: record at byte {pos} claims {size} bytes: not a run log")
        end = pos + _HEADER.size + size
        if end > n:
            break  # torn tail: the writer died mid-record
        try:
            wall, topic, payload = msgpack.unpackb(data[pos + _HEADER.size : end], raw=False)
        except (ValueError, msgpack.UnpackException, TypeError) as exc:
            raise RunLogError(f"{p}: corrupt record at byte {pos}: {exc}") from None
        records.append(LogRecord(int(wall), str(topic), bytes(payload)))
        pos = end
    return records, n - pos


def meta_of(records: list[LogRecord]) -> dict:
    """The merged meta records of a log (later ones add to or override earlier ones)."""
    meta: dict = {}
    for r in records:
        if r.topic == META_TOPIC:
            meta.update(msgpack.unpackb(r.payload, raw=False))
    return meta
