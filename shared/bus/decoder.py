"""Decode, validate and count received samples; a malformed one is dropped, not fatal.

A malformed sample is counted in ``lasp_messages_malformed_total{topic}``, logged
in one line (then throttled) and dropped: one bad sender must not stop a receiver.
"""

from __future__ import annotations

import logging
from typing import Any

import zenoh

from .. import topics as _topics
from ..messages import MessageError, decode

log = logging.getLogger(__name__)


class Decoder:
    """``decode(sample)`` returns the message (or None: dropped) without counting it as
    received; ``count()`` does that, so an inbox can hand the message over first and
    count while its consumer wakes up. ``__call__`` does both.

    ``received``/``malformed`` are the bus's counter families (labelled by topic).
    """

    LOG_FIRST = 20
    LOG_EVERY = 1000

    def __init__(self, received: Any, malformed: Any, kind: type | tuple[type, ...] | None,
                 key: str | None = None) -> None:
        self._received_family = received
        self._malformed_family = malformed
        self._kind = kind
        self._labels: dict[str, tuple[Any, Any]] = {}
        # A subscription without wildcards has one key: no per-sample key string needed.
        self._fixed = None if key is None or "*" in key else self._counters(key)
        self._last: tuple[Any, Any] = (None, None)
        self.malformed = 0

    def _counters(self, key: str) -> tuple[Any, Any]:
        c = self._labels.get(key)
        if c is None:
            try:
                lab = _topics.label(key)
            except ValueError:
                lab = "other"
            c = (self._received_family.labels(topic=lab),
                 self._malformed_family.labels(topic=lab))
            self._labels[key] = c
        return c

    def decode(self, sample: zenoh.Sample) -> Any:
        counters = self._fixed
        if counters is None:
            counters = self._counters(str(sample.key_expr))
        self._last = counters
        try:
            return decode(sample.payload.to_bytes(), self._kind)
        except MessageError as err:
            received, malformed = counters
            received.inc()
            malformed.inc()
            self.malformed += 1
            n = self.malformed
            if n <= self.LOG_FIRST or n % self.LOG_EVERY == 0:
                more = f" ({n} so far)" if n >= self.LOG_FIRST else ""
                log.warning("dropped malformed message on %s: %s%s", sample.key_expr, err, more)
            return None

    def count(self) -> None:
        """Count the sample :meth:`decode` just accepted as received."""
        self._last[0].inc()

    def __call__(self, sample: zenoh.Sample) -> Any:
        msg = self.decode(sample)
        if msg is not None:
            self.count()
        return msg
