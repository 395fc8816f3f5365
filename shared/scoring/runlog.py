"""The scorer's durable, append-only run log.

Every message the scorer receives is appended as it arrives — its local receive
wall time, its topic and the raw payload — so a crash of the scorer loses
nothing that had reached it, and `lasp score --log FILE` re-scores a run from
the log alone. Each record carries a marker and a checksum (framing.py), so a
damaged record costs only itself: the reader skips it, counts it with its byte
offset and carries on at the next valid record; a torn last record (a crash
mid-write) is told apart, and a restarted scorer can append after it.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

import msgpack

from .framing import LogHealth, LogRecord, frame, scan

META_TOPIC = "_meta"  # a dict describing the run (dataroot, scenes, grace, epoch, offsets)
__all__ = ["META_TOPIC", "LogHealth", "LogRecord", "LogTail", "RunLogError", "RunLogWriter",
           "iter_log", "meta_of", "meta_record", "read_log"]


class RunLogWriter:
    """Appends records with one write() each (in the kernel at once); a background thread
    fsyncs every `fsync_every_s`.

    The fsync runs on its own thread, never inside an append: a disk flush can take
    tens of milliseconds, and the scorer's receiving threads append and then take
    their next sample's arrival time, so a flush inside an append showed up as
    transport delay of whatever arrived meanwhile.

    Opening an existing log appends to it (a restarted scorer): whatever torn record the
    crash left is skipped by the reader, which finds the new records by their marker.
    """

    def __init__(self, path: str | Path, fsync_every_s: float = 0.5) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self._fsync_every = fsync_every_s
        self.records = 0
        self._closing = threading.Event()
        self._syncer = threading.Thread(target=self._sync_loop, name="lasp-runlog-fsync",
                                        daemon=True)
        self._syncer.start()

    def _sync_loop(self) -> None:
        while not self._closing.wait(self._fsync_every):
            with contextlib.suppress(OSError):  # closed meanwhile
                os.fsync(self._fd)

    def append(self, topic: str, payload: bytes | memoryview, recv_wall: int | None = None) -> None:
        wall = time.time_ns() // 1000 if recv_wall is None else recv_wall
        os.write(self._fd, frame(wall, topic, bytes(payload)))
        self.records += 1

    def append_meta(self, meta: dict) -> None:
        self.append(META_TOPIC, msgpack.packb(meta, use_bin_type=True))

    def sync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            self._closing.set()
            self._syncer.join(5.0)
            self.sync()
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RunLogError(ValueError):
    """A run log that cannot be read at all (missing, or not a run log)."""


def iter_log(path: str | Path, health: LogHealth | None = None) -> Iterator[LogRecord]:
    """Every valid record of the log in order, read from the file as it goes (nothing is
    held); `health` counts them and what was skipped.

    Raises RunLogError if the file cannot be read, or holds no valid record and is not
    just one torn record (then it is not a run log).
    """
    p = Path(path)
    health = LogHealth() if health is None else health
    try:
        f = p.open("rb")
    except OSError as exc:
        raise RunLogError(f"{p}: cannot read run log: {exc.strerror}") from None
    with f:
        if os.fstat(f.fileno()).st_size == 0:
            return
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            before = health.records
            yield from scan(buf, health)
            if health.records == before and health.skipped:
                raise RunLogError(f"{p}: no valid record (damage at byte {health.offsets[0]}): "
                                  "not a run log")


class LogTail:
    """The records appended to a growing run log since the last read (`tail -f`).

    Each read starts where the last complete record ended, so a record still being
    written (a torn tail) is read whole next time; damage in between is skipped and
    counted in `health`, as by :func:`iter_log`.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.offset = 0
        self.health = LogHealth()

    def read_new(self) -> list[LogRecord]:
        try:
            with self.path.open("rb") as f:
                f.seek(self.offset)
                chunk = f.read()
        except OSError:
            return []  # not written yet
        found = LogHealth()
        records = list(scan(chunk, found))
        self.offset += len(chunk) - found.torn_tail_bytes
        self.health.records += found.records
        self.health.skipped += found.skipped
        self.health.skipped_bytes += found.skipped_bytes
        return records


def read_log(path: str | Path) -> tuple[list[LogRecord], LogHealth]:
    """All valid records of the log, and what was skipped to get them (for small logs and
    tests: scoring iterates with :func:`iter_log`)."""
    health = LogHealth()
    return list(iter_log(path, health)), health


def meta_record(rec: LogRecord) -> dict | None:
    """The map a meta record holds; None if its payload is not a msgpack map with str keys
    (a damaged record whose checksum still matched, or a foreign writer): the reader
    counts it as malformed and goes on, as for any other bad payload."""
    try:
        meta = msgpack.unpackb(rec.payload, raw=False)
    except (ValueError, TypeError, msgpack.UnpackException, RecursionError):
        return None  # UnicodeDecodeError and msgpack's errors are ValueErrors
    if not isinstance(meta, dict) or not all(isinstance(k, str) for k in meta):
        return None
    return meta


def meta_of(records: Iterable[LogRecord]) -> dict:
    """The merged meta records of a log (later ones add to or override earlier ones); a
    meta record that is not a map is skipped (:func:`meta_record`)."""
    meta: dict = {}
    for r in records:
        if r.topic == META_TOPIC:
            meta.update(meta_record(r) or {})
    return meta
