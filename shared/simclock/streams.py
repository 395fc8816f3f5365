"""What the barrier counts: streams (one publisher's key), their order, their producers.

A round's counts say how many messages each stream has carried since the run began
(shared/messages/sim.py). A stream is the key without ``lasp/<run>/``: ``frames`` and
``ticks`` (the replayer's), ``detections/<worker>``, ``stream/<method>``. Every stream
has exactly one publisher, and Zenoh keeps one publisher's reliable messages on one key
in order, so "the first n messages of stream s" names the same messages in every
process: that is what makes a round's input, and so its output, reproducible.
"""

from __future__ import annotations

from typing import Any

from ..contract import REPLAYER, compensator_name
from ..messages import Detections, Stream

# Virtual time before the first round (µs on the wall axis: 2020-09-13 12:26:40 UTC).
# Any fixed value would do; a realistic epoch keeps every wall-time check and plot sane.
SIM_ORIGIN_US = 1_600_000_000_000_000

# The canonical order within one round: by family (the contract's order of data
# families), then stream label, then position in the stream. Messages of one round were
# all sent at the same virtual time, so nothing else can order them.
FAMILY_RANK = {f: i for i, f in enumerate(("frames", "ticks", "detections", "stream"))}
COUNTED = frozenset(FAMILY_RANK)  # the families the barrier counts (control is not)


def label_of(family: str, msg: Any) -> str:
    """The stream a typed message came on: its family, and for a per-name family the name
    the message carries (a worker's detections are published under its own name)."""
    if isinstance(msg, Detections):
        return f"{family}/{msg.worker}"
    if isinstance(msg, Stream):
        return f"{family}/{msg.method}"
    return family


def matches(label: str, family: str, name: str) -> bool:
    """Whether stream `label` is one a subscription to `family` (`name`, or * for any) hears."""
    fam, _, leaf = label.partition("/")
    return fam == family and (name == "*" or leaf == name)


def producer_of(label: str) -> str:
    """The service that publishes stream `label` (so a member stops waiting for a stream
    whose producer is gone)."""
    fam, _, leaf = label.partition("/")
    if fam == "stream":
        return compensator_name(leaf)
    if fam == "detections":
        return leaf
    return REPLAYER


def order_key(family: str, label: str, position: int) -> tuple[int, str, int]:
    """The canonical sort key of a message within its round."""
    return FAMILY_RANK.get(family, len(FAMILY_RANK)), label, position
