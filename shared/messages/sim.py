"""The simulated clock's barrier messages: the replayer's `advance` and each member's `done`.

Only a run with the simulated clock (`LASP_CLOCK=sim`, docs/architecture.md#6-time)
sends them. A round is (v, k): virtual time v (µs on the wall axis, the field `at`) and the round
number k at that time. Counts are per *stream*, a stream being one publisher's key
written as its label without ``lasp/<run>/`` (``ticks``, ``frames``,
``detections/detector-0``, ``stream/kalman``; shared/topics.py `label`): the number
of messages sent on it since the run started.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, ClassVar

from .fields import Msg, check_bool, check_int, check_name, fail, set_field

NO_WAKE = -1  # Done.wake when the member has nothing due at a later virtual time
# a stream label: a family, or a per-name family and its name (a key chunk, shared/topics.py)
_LABEL = re.compile(r"[a-z]{1,16}(/[A-Za-z0-9_.\-]{1,64})?")


def check_counts(where: str, v: Any) -> dict[str, int]:
    """A map of stream label -> messages sent so far (at most 256 streams)."""
    if not isinstance(v, dict):
        raise fail(where, f"expected map, got {type(v).__name__}")
    if len(v) > 256:
        raise fail(where, f"{len(v)} streams, at most 256")
    out = {}
    for k, n in v.items():
        if not isinstance(k, str) or not _LABEL.fullmatch(k):
            raise fail(f"{where} key", f"{str(k)[:80]!r} is not a stream label")
        out[k] = check_int(f"{where}[{k}]", n, 0, 2**63 - 1)
    return out


@dataclass(frozen=True, slots=True)
class Advance(Msg):
    """The replayer's call for round (v, k) (``lasp/<run>/advance``): every member takes
    the messages of `counts` (and no more), handles them at virtual time v, answers
    `done`. `end`: the last round; after it the members end their runs."""

    at: int  # virtual time v, µs (the wire's "v" is the schema version)
    k: int  # round at v, from 0
    counts: dict[str, int] = field(default_factory=dict)  # stream label -> sent so far
    end: bool = False

    KIND: ClassVar[str] = "advance"

    def __post_init__(self) -> None:
        set_field(self, "at", check_int("advance.at", self.at, 1))
        set_field(self, "k", check_int("advance.k", self.k, 0, 2**31))
        set_field(self, "counts", check_counts("advance.counts", self.counts))
        set_field(self, "end", check_bool("advance.end", self.end))


@dataclass(frozen=True, slots=True)
class Done(Msg):
    """A member's answer to round (v, k) (``lasp/<run>/done/<service>``): what it has sent
    so far per stream and when it next has something due (`wake`, or NO_WAKE). Round
    k = -1 (at = 0) is its hello: subscribed to everything, ready for round 0."""

    sender: str  # the member's service name
    at: int  # the round's virtual time
    k: int
    sent: dict[str, int] = field(default_factory=dict)
    wake: int = NO_WAKE

    KIND: ClassVar[str] = "done"

    def __post_init__(self) -> None:
        check_name("done.sender", self.sender)
        set_field(self, "at", check_int("done.at", self.at, 0))
        set_field(self, "k", check_int("done.k", self.k, -1, 2**31))
        set_field(self, "sent", check_counts("done.sent", self.sent))
        set_field(self, "wake", check_int("done.wake", self.wake, NO_WAKE))
