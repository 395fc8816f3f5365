"""The bus message kinds: typed, versioned, validated on construction and on receipt.

Every message is a msgpack map ``{"v": SCHEMA_VERSION, "kind": <kind>, ...}``
(see :mod:`lasp.shared.messages.wire` for the array extension). One frozen dataclass per
kind; constructing one validates it, so a sender finds its own bugs at once and
a receiver gets the very same checks from :func:`decode`. Anything wrong —
not msgpack, unknown kind or version, missing field, wrong type, dtype or
shape, insane value — raises :class:`MessageError` with a one-line reason,
never another exception type.

Decoded arrays are read-only views into the received payload (no numpy copy);
``.copy()`` one before mutating it. Unknown extra keys are ignored, and a field
added to a kind later is declared in its ``ADDED`` set: it has a default and is
written only when it differs from it (:class:`~lasp.shared.messages.fields.Msg`), so a
newer sender adds an optional field without a version bump, its messages at the
default are the old bytes, and an older receiver reads every one; changing or removing
a field bumps ``SCHEMA_VERSION`` (tests/test_wire_pin.py holds both).

All times are int64 microseconds: ``t``-named fields are *data* time (dataset
clock), ``wall``/``w_``-named fields are the sender's realtime clock
(``time.time_ns() // 1000``).

This module holds every kind but the frame, :data:`Message`, :func:`encode` and
:func:`decode`; the package (:mod:`lasp.shared.messages`) exports them. The field
checks and the field-driven wire conversion are in :mod:`lasp.shared.messages.fields`,
boxes on the wire in :mod:`lasp.shared.messages.boxes`, and :class:`Frame` (with
:class:`Camera`), whose hot path is spelled out, in :mod:`lasp.shared.messages.frame`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeVar, overload

from ..boxes import Boxes
from . import wire
from .boxes import boxes_from_wire_unchecked, boxes_to_wire, checked_boxes
from .fields import (
    SCHEMA_VERSION,
    MessageError,
    Msg,
    check_bool,
    check_float,
    check_int,
    check_name,
    check_scalars,
    check_text,
    fail,
    set_field,
)
from .frame import Camera, Frame
from .sim import Advance, Done

CONTROL_OPS = ("end_of_stream", "shutdown")
NONE = -1  # Stream.t0 / Stream.seq when no detection was available yet
# Detections.info and a worker's end-of-stream counts: the wall time (µs) its process
# started. `seq` counts from 0 in each process, so (worker, started_us, seq) names a result
# also across a restart (shared/scoring/records.py).
STARTED = "started_us"

__all__ = [
    "CONTROL_OPS",
    "NONE",
    "SCHEMA_VERSION",
    "STARTED",
    "Advance",
    "Camera",
    "ClockProbe",
    "ClockReply",
    "Control",
    "Detections",
    "Done",
    "Frame",
    "Message",
    "MessageError",
    "Stream",
    "Tick",
    "decode",
    "encode",
]


@dataclass(frozen=True, slots=True)
class Tick(Msg):
    """A query time (``lasp/<run>/ticks``): "answer for data time t now"."""

    scene: str
    index: int  # sweep index within the scene
    t: int  # query data time, µs
    wall: int  # replayer wall time at publication, µs
    last: bool = False  # the last tick of its scene

    KIND: ClassVar[str] = "tick"

    def __post_init__(self) -> None:
        check_text("tick.scene", self.scene, empty=False)
        set_field(self, "index", check_int("tick.index", self.index))
        set_field(self, "t", check_int("tick.t", self.t))
        set_field(self, "wall", check_int("tick.wall", self.wall, 1))
        set_field(self, "last", check_bool("tick.last", self.last))


def _check_worker_times(k: str, recv: int, start: int, end: int) -> None:
    if not recv <= start <= end:
        raise fail(k, f"wall times out of order: recv {recv}, start {start}, end {end}")


@dataclass(frozen=True, slots=True, eq=False)
class Detections(Msg):
    """A detector worker's answer for one frame (``lasp/<run>/detections/<worker>``).

    ``w_recv``/``w_start``/``w_end`` are the worker's wall times (frame received,
    processing started, ended); ``w_frame`` echoes the frame's publish wall time
    (the replayer's clock) so the scorer can state transport delay. ``info`` is a
    flat str -> scalar map, e.g. ``{"dropped": 3, "cpu_share": 0.5}``.
    """

    worker: str
    seq: int  # per-worker sequence number, from 0, +1 per message
    detector: str
    scene: str
    index: int  # the frame's index
    t0: int  # the frame's data time, µs
    w_frame: int
    w_recv: int
    w_start: int
    w_end: int
    boxes: Boxes
    info: dict[str, Any] = field(default_factory=dict)

    KIND: ClassVar[str] = "detections"
    CODECS: ClassVar[dict[str, tuple[Any, Any]]] = {
        "boxes": (boxes_to_wire, boxes_from_wire_unchecked)}

    def __post_init__(self) -> None:
        k = "detections"
        check_name(f"{k}.worker", self.worker)
        set_field(self, "seq", check_int(f"{k}.seq", self.seq, 0, 2**63 - 1))
        check_name(f"{k}.detector", self.detector)
        check_text(f"{k}.scene", self.scene, empty=False)
        set_field(self, "index", check_int(f"{k}.index", self.index))
        for name in ("t0", "w_frame", "w_recv", "w_start", "w_end"):
            lo = 0 if name == "t0" else 1
            set_field(self, name, check_int(f"{k}.{name}", getattr(self, name), lo))
        _check_worker_times(k, self.w_recv, self.w_start, self.w_end)
        checked_boxes(f"{k}.boxes", self.boxes)
        set_field(self, "info", check_scalars(f"{k}.info", self.info))


@dataclass(frozen=True, slots=True, eq=False)
class Stream(Msg):
    """A compensator's answer at a query time (``lasp/<run>/stream/<method>``).

    ``t0``/``seq``/``worker`` identify the detection it was derived from, or are
    ``NONE``/``NONE``/``""`` when no detection had arrived yet (boxes empty).
    """

    method: str
    scene: str
    index: int  # the tick's index
    t: int  # the query data time, µs
    wall: int  # compensator wall time of the answer, µs
    boxes: Boxes
    t0: int = NONE
    seq: int = NONE
    worker: str = ""

    KIND: ClassVar[str] = "stream"
    CODECS: ClassVar[dict[str, tuple[Any, Any]]] = {
        "boxes": (boxes_to_wire, boxes_from_wire_unchecked)}

    def __post_init__(self) -> None:
        k = "stream"
        check_name(f"{k}.method", self.method)
        check_text(f"{k}.scene", self.scene, empty=False)
        set_field(self, "index", check_int(f"{k}.index", self.index))
        set_field(self, "t", check_int(f"{k}.t", self.t))
        set_field(self, "wall", check_int(f"{k}.wall", self.wall, 1))
        checked_boxes(f"{k}.boxes", self.boxes)
        set_field(self, "t0", check_int(f"{k}.t0", self.t0, NONE))
        set_field(self, "seq", check_int(f"{k}.seq", self.seq, NONE, 2**63 - 1))
        check_name(f"{k}.worker", self.worker, empty=True)
        if (self.seq == NONE) != (self.t0 == NONE):
            raise fail(k, "t0 and seq must both be set or both be NONE")

    @property
    def has_source(self) -> bool:
        return self.seq != NONE


@dataclass(frozen=True, slots=True)
class Control(Msg):
    """Run control (``lasp/<run>/control``): ``end_of_stream`` (with counts) or ``shutdown``."""

    op: str  # one of CONTROL_OPS
    sender: str  # the service name
    wall: int
    counts: dict[str, int] = field(default_factory=dict)  # e.g. {"frames": 240, "ticks": 240}
    reason: str = ""

    KIND: ClassVar[str] = "control"

    def __post_init__(self) -> None:
        if not isinstance(self.op, str) or self.op not in CONTROL_OPS:
            raise fail("control.op", f"{_short(self.op)} not one of {CONTROL_OPS}")
        check_name("control.sender", self.sender)
        set_field(self, "wall", check_int("control.wall", self.wall, 1))
        set_field(self, "counts", check_scalars("control.counts", self.counts, ints_only=True))
        check_text("control.reason", self.reason)


@dataclass(frozen=True, slots=True)
class ClockProbe(Msg):
    """Query payload on ``lasp/<run>/clock``: the client's send wall time t1."""

    t1: int

    KIND: ClassVar[str] = "clock_probe"

    def __post_init__(self) -> None:
        set_field(self, "t1", check_int("clock_probe.t1", self.t1, 1))


@dataclass(frozen=True, slots=True)
class ClockReply(Msg):
    """The clock's answer: probe times (t1 echoed, t2 receive, t3 send) and the epoch.

    ``w0``/``t0``/``rate`` are None until the replayer has fixed the run epoch.
    """

    t1: int
    t2: int
    t3: int
    w0: int | None = None
    t0: int | None = None
    rate: float | None = None

    KIND: ClassVar[str] = "clock"

    def __post_init__(self) -> None:
        for name in ("t1", "t2", "t3"):
            set_field(self, name, check_int(f"clock.{name}", getattr(self, name), 1))
        if self.t3 < self.t2:
            raise fail("clock", "reply sent (t3) before the probe was received (t2)")
        epoch = (self.w0, self.t0, self.rate)
        if any(x is None for x in epoch):
            if any(x is not None for x in epoch):
                raise fail("clock", "w0, t0 and rate must be all set or all None")
            return
        set_field(self, "w0", check_int("clock.w0", self.w0, 1))
        set_field(self, "t0", check_int("clock.t0", self.t0))
        set_field(self, "rate", check_float("clock.rate", self.rate, 1e-3, 1e3))


Message = (Frame | Tick | Detections | Stream | Control | ClockProbe | ClockReply | Advance
           | Done)
KINDS: dict[str, type[Msg]] = {
    c.KIND: c for c in (Frame, Tick, Detections, Stream, Control, ClockProbe, ClockReply,
                        Advance, Done)
}
M = TypeVar("M", bound=Msg)


def _short(x: Any) -> str:
    """A received value in an error: one line, at most 80 characters (an array's repr
    spans lines; the reason is one)."""
    text = " ".join(repr(x).split())
    return text if len(text) <= 80 else text[:77] + "..."


def encode(msg: Message) -> bytes:
    """The msgpack payload of ``msg``."""
    if not isinstance(msg, Msg):
        raise MessageError(f"cannot encode {type(msg).__name__}: not a message")
    try:
        return wire.pack(msg.to_wire())
    except (TypeError, ValueError, OverflowError) as exc:
        raise MessageError(f"{msg.KIND}: cannot encode: {exc}") from None


@overload
def decode(payload: bytes | bytearray | memoryview, expect: None = None) -> Message: ...
@overload
def decode(payload: bytes | bytearray | memoryview, expect: type[M]) -> M: ...
@overload
def decode(payload: bytes | bytearray | memoryview, expect: tuple[type[M], ...]) -> M: ...


def decode(payload, expect=None):
    """Parse and validate a payload; ``expect`` restricts the accepted kind(s).

    Raises :class:`MessageError` (and nothing else) for any malformed input.
    """
    try:
        d = wire.unpack(payload)
    except wire.WireError as exc:
        raise MessageError(str(exc)) from None
    if not isinstance(d, dict):
        raise MessageError(f"message is a {type(d).__name__}, not a map")
    v = d.get("v")
    # type first: `!=` on an array (the fuzzer's) is an array, whose truth value raises
    if type(v) is not int or v != SCHEMA_VERSION:
        raise MessageError(f"unsupported schema version {_short(v)} "
                           f"(this build speaks {SCHEMA_VERSION})")
    kind = d.get("kind")
    cls = KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise MessageError(f"unknown message kind {_short(kind)}")
    if expect is not None:
        allowed = expect if isinstance(expect, tuple) else (expect,)
        if cls not in allowed:
            want = "/".join(c.KIND for c in allowed)
            raise MessageError(f"got a {kind!r} message where {want!r} was expected")
    try:
        return cls.from_wire(d)
    except MessageError:
        raise
    except (TypeError, ValueError, KeyError, IndexError, OverflowError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise MessageError(f"{kind}: {reason}") from None
