"""Publishing: a declared publisher per key with its family's QoS."""

from __future__ import annotations

import contextlib
import time
from dataclasses import replace
from typing import Any

import zenoh

from .. import topics as _topics
from ..messages import Message, encode
from .errors import BusClosed, BusError
from .qos import QOS


class Sender:
    """A declared publisher on one key; ``put`` encodes and sends.

    ``sent`` is the bus's ``lasp_messages_sent_total`` family (labelled by topic).
    """

    def __init__(self, session: zenoh.Session, key: str, sent: Any, *,
                 reliable: bool = False) -> None:
        fam = _topics.family(key)
        if fam not in QOS:
            raise BusError(f"{key}: the {fam!r} topic is not published with a Sender")
        if "*" in key:
            raise BusError(f"{key}: cannot publish on a wildcard key")
        self.key = key
        self.qos = QOS[fam]
        if reliable:  # the family's QoS but never dropped (the simulated clock's frames)
            self.qos = replace(self.qos, congestion=zenoh.CongestionControl.BLOCK)
        self._sent = sent.labels(topic=_topics.label(key))
        try:
            self._pub = session.declare_publisher(
                key, congestion_control=self.qos.congestion, express=self.qos.express,
                priority=self.qos.priority, reliability=zenoh.Reliability.RELIABLE,
            )
        except zenoh.ZError as exc:
            raise BusError(f"cannot publish on {key}: {exc}") from None

    def put(self, msg: Message) -> int:
        """Encode and send ``msg``; returns the payload size in bytes."""
        payload = encode(msg)
        self.put_bytes(payload)
        return len(payload)

    def put_bytes(self, payload: bytes) -> None:
        """Send bytes already encoded (the replayer encodes ahead of the due time)."""
        try:
            self._pub.put(payload)
        except zenoh.ZError as exc:
            raise BusClosed(f"cannot publish on {self.key}: {exc}") from None
        self._sent.inc()

    @property
    def matched(self) -> bool:
        """Whether any subscriber currently matches this publisher."""
        try:
            return bool(self._pub.matching_status.matching)
        except zenoh.ZError:
            return False

    def wait_matched(self, timeout: float) -> bool:
        """Poll until a subscriber matches (start-up synchronisation); False on timeout."""
        deadline = time.monotonic() + timeout
        while not self.matched:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)
        return True

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._pub.undeclare()
