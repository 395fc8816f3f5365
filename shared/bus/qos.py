"""QoS and message class per topic family, taken from the one contract table.

Frames are ``CongestionControl.DROP`` and latest-wins; ticks, detections, stream
outputs and control are reliable with ``BLOCK``: never dropped by Zenoh.
"""

from __future__ import annotations

from dataclasses import dataclass

import zenoh

from ..contract import CONTRACT, MESSAGE_OF, Family


@dataclass(frozen=True)
class Qos:
    congestion: zenoh.CongestionControl
    express: bool
    priority: zenoh.Priority
    latest: bool  # receive side: ring of one (latest wins) instead of a FIFO


def _qos(fam: Family) -> Qos:
    cc = zenoh.CongestionControl.BLOCK if fam.reliable else zenoh.CongestionControl.DROP
    return Qos(cc, fam.express, getattr(zenoh.Priority, fam.priority), latest=fam.latest)


QOS: dict[str, Qos] = {n: _qos(f) for n, f in CONTRACT.items() if f.message is not None}
KIND_OF: dict[str, type] = dict(MESSAGE_OF)


def channel(latest: bool, capacity: int) -> zenoh.handlers.RingChannel | zenoh.handlers.FifoChannel:
    """The Zenoh channel a subscription's pump drains: a ring of one keeps a slow
    consumer on the newest sample; a FIFO keeps every one."""
    return zenoh.handlers.RingChannel(1) if latest else zenoh.handlers.FifoChannel(capacity)
