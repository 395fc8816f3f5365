"""How records sit in the run log, and how a reader finds them again after damage.

A record is `MAGIC` (4 bytes), the body's length and its CRC-32 (little-endian u32
each), then the body: one msgpack array `[recv_wall, topic, payload]`. The marker
lets a reader that meets a damaged stretch (a garbage write, or a record torn by a
crash and then followed by what a restarted scorer appended) search for the next
record; the checksum tells a real record from payload bytes that merely contain the
marker, so resynchronising never latches onto the middle of a record.

Logs written before the marker existed ("legacy": a 4-byte length, then the body)
still read. The two never collide: MAGIC's last byte is 0xF7, so read as a legacy
length it is far above `MAX_RECORD`. A legacy record has no checksum, so it is
accepted only if its body is exactly one `[int, str, bytes]` array and no framed
record starts inside it: a legacy record torn by a crash would otherwise swallow the
framed records a restarted scorer appended after it.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol

import msgpack

MAGIC = b"\xc1LR\xf7"  # 0xC1 is the one byte msgpack never emits as a type
MAX_RECORD = 256 * 1024 * 1024
MAX_OFFSETS = 20  # skipped offsets kept for the report (the count is always exact)
_FRAMED = struct.Struct("<4sII")  # magic, body length, crc32(body)
_LEGACY = struct.Struct("<I")  # body length
_ARRAY3 = 0x93  # msgpack fixarray of 3: every body starts with it
_BAD_BODY = (ValueError, TypeError, msgpack.UnpackException)


@dataclass(frozen=True)
class LogRecord:
    recv_wall: int  # us, the scorer's clock
    topic: str
    payload: bytes


@dataclass
class LogHealth:
    """What a read of a log found: its valid records, the damaged stretches it skipped
    (each up to the next valid record) and the torn tail a crash mid-write leaves."""

    records: int = 0
    torn_tail_bytes: int = 0
    skipped: int = 0
    skipped_bytes: int = 0
    offsets: list[int] = field(default_factory=list)  # byte offsets, the first MAX_OFFSETS

    def skip(self, start: int, end: int) -> None:
        self.skipped += 1
        self.skipped_bytes += end - start
        if len(self.offsets) < MAX_OFFSETS:
            self.offsets.append(start)


class Buffer(Protocol):
    """bytes or an mmap: what the reader scans."""

    def __len__(self) -> int: ...
    def __getitem__(self, s: slice, /) -> bytes: ...
    def find(self, sub: bytes, start: int = ..., end: int = ..., /) -> int: ...


def frame(recv_wall: int, topic: str, payload: bytes) -> bytes:
    """One record as it is written: marker, length, checksum, body."""
    body = msgpack.packb([recv_wall, topic, payload], use_bin_type=True)
    return _FRAMED.pack(MAGIC, len(body), zlib.crc32(body)) + body


def scan(buf: Buffer, health: LogHealth) -> Iterator[LogRecord]:
    """Every valid record of `buf` in order; what lies between them goes into `health`."""
    pos, n = 0, len(buf)
    framed_seen = False  # legacy records are looked for on resync only before any framed one
    while pos < n:
        rec, end, torn = _record_at(buf, pos)
        if rec is not None:
            framed_seen = framed_seen or buf[pos : pos + 4] == MAGIC
            health.records += 1
            yield rec
            pos = end
            continue
        nxt = _next_record(buf, pos + 1, legacy=not framed_seen)
        if nxt is None:
            if torn:
                health.torn_tail_bytes = n - pos
            else:
                health.skip(pos, n)
            return
        health.skip(pos, nxt)
        pos = nxt


def _record_at(buf: Buffer, pos: int) -> tuple[LogRecord | None, int, bool]:
    """The record starting at `pos` and where it ends; else (None, 0, torn) where torn
    says the bytes look like a record cut short by the end of the file."""
    head = buf[pos : pos + _FRAMED.size]
    if head[:4] == MAGIC:
        return _framed(buf, pos, head)
    if len(head) < _LEGACY.size:  # not even a length left
        return None, 0, True
    (size,) = _LEGACY.unpack_from(head)
    end = pos + _LEGACY.size + size
    if size > MAX_RECORD:
        return None, 0, False
    if end > len(buf):
        return None, 0, True
    rec = _legacy(buf, pos, end)
    return (rec, end, False) if rec is not None else (None, 0, False)


def _framed(buf: Buffer, pos: int, head: bytes) -> tuple[LogRecord | None, int, bool]:
    if len(head) < _FRAMED.size:
        return None, 0, True
    _, size, crc = _FRAMED.unpack(head)
    start = pos + _FRAMED.size
    end = start + size
    if size > MAX_RECORD:
        return None, 0, False
    if end > len(buf):
        return None, 0, True
    body = buf[start:end]
    if zlib.crc32(body) != crc:
        return None, 0, False
    rec = _decode(body)
    return (rec, end, False) if rec is not None else (None, 0, False)


def _legacy(buf: Buffer, pos: int, end: int) -> LogRecord | None:
    """A legacy record between pos and end, unless a framed record starts inside it."""
    body = buf[pos + _LEGACY.size : end]
    if not body or body[0] != _ARRAY3:
        return None
    rec = _decode(body)
    if rec is None:
        return None
    q = buf.find(MAGIC, pos + _LEGACY.size, end)
    while q != -1:
        if _framed(buf, q, buf[q : q + _FRAMED.size])[0] is not None:
            return None
        q = buf.find(MAGIC, q + 1, end)
    return rec


def _decode(body: bytes) -> LogRecord | None:
    try:
        item = msgpack.unpackb(body, raw=False)
    except _BAD_BODY:
        return None
    if not isinstance(item, list) or len(item) != 3:
        return None
    wall, topic, payload = item
    if type(wall) is not int or not isinstance(topic, str) or not isinstance(payload, bytes):
        return None
    return LogRecord(wall, topic, payload)


def _next_record(buf: Buffer, start: int, legacy: bool) -> int | None:
    """Where the next valid record starts at or after `start` (None if none does)."""
    q = buf.find(MAGIC, start)
    while q != -1 and _framed(buf, q, buf[q : q + _FRAMED.size])[0] is None:
        q = buf.find(MAGIC, q + 1)
    limit = q if q != -1 else len(buf)
    if legacy:  # a legacy record's body starts with 0x93, 4 bytes after its start
        i = buf.find(bytes([_ARRAY3]), start + _LEGACY.size, limit + _LEGACY.size)
        while i != -1:
            p = i - _LEGACY.size
            rec, _, _ = _record_at(buf, p)
            if rec is not None:
                return p
            i = buf.find(bytes([_ARRAY3]), i + 1, limit + _LEGACY.size)
    return q if q != -1 else None
