"""The bus contract in one table: every topic family, its key, message, QoS and who uses it.

docs/architecture.md#3-processes, #4-topics-and-their-delivery and #5-messages in code.
A family's row says what travels (`message`), how
(`reliable`: congestion control BLOCK, never dropped; else DROP; `latest`: a
subscriber keeps only the newest; `priority`: Zenoh's queue priority; `express`:
sent at once, not batched), and which service roles publish and subscribe. The
bus takes its QoS from here (shared/bus/qos.py), every service declares its own families in a
:class:`NodeSpec` that must agree with this table, and a test (tests/test_contract.py)
holds both against the page's tables (docs/architecture.md#3-processes).
"""

from __future__ import annotations

from dataclasses import dataclass

from .messages import Advance, Control, Detections, Done, Frame, Stream, Tick
from .topics import KEYS

ROLES = ("router", "replayer", "detector", "compensator", "scorer")
# Service names of the one-per-run roles (liveliness tokens, end-of-stream senders).
ROUTER, REPLAYER, SCORER = "router", "replayer", "scorer"


def compensator_name(method: str) -> str:
    """The one spelling of a compensator's service name."""
    return f"compensator-{method}"


@dataclass(frozen=True, kw_only=True)
class Family:
    """One row of the contract."""

    name: str
    message: type | None  # None: not a message topic (queryable, liveliness tokens)
    reliable: bool
    latest: bool
    priority: str  # zenoh.Priority member name
    express: bool
    publishers: tuple[str, ...]
    subscribers: tuple[str, ...]

    def __post_init__(self) -> None:
        if self.name not in KEYS:
            raise ValueError(f"topic family {self.name!r} has no key in shared/topics.py KEYS")

    @property
    def key(self) -> str:
        """The key expression, <run> and <name> as placeholders: the one in
        shared/topics.py `KEYS`, the same the bus builds its keys from."""
        return KEYS[self.name]


_ALL = ("replayer", "detector", "compensator", "scorer")
MEMBERS = ("detector", "compensator", "scorer")  # the simulated clock's barrier members
CONTRACT: dict[str, Family] = {
    f.name: f
    for f in (
        # Frames are bulky and droppable: a slow detector must see the newest one.
        Family(name="frames", message=Frame, reliable=False,
               latest=True, priority="DATA", express=True,
               publishers=("replayer",), subscribers=("detector",)),
        # Ticks and control ahead of bulky frames in Zenoh's priority queues.
        Family(name="ticks", message=Tick, reliable=True,
               latest=False, priority="INTERACTIVE_HIGH", express=True,
               publishers=("replayer",), subscribers=("compensator", "scorer")),
        Family(name="detections", message=Detections,
               reliable=True, latest=False, priority="DATA_HIGH", express=True,
               publishers=("detector",), subscribers=("compensator", "scorer")),
        Family(name="stream", message=Stream, reliable=True,
               latest=False, priority="DATA_HIGH", express=True,
               publishers=("compensator",), subscribers=("scorer",)),
        # end_of_stream from every producer, shutdown from an operator.
        Family(name="control", message=Control, reliable=True,
               latest=False, priority="INTERACTIVE_HIGH", express=True,
               publishers=_ALL, subscribers=_ALL),
        # The replayer's queryable (epoch and NTP-style probes); "subscribers" query it.
        Family(name="clock", message=None, reliable=True,
               latest=False, priority="INTERACTIVE_HIGH", express=True,
               publishers=("replayer",), subscribers=("detector", "scorer")),
        # The simulated clock's barrier (LASP_CLOCK=sim only; docs/architecture.md#6-time):
        # the replayer calls each round, every member answers it.
        Family(name="advance", message=Advance, reliable=True,
               latest=False, priority="INTERACTIVE_HIGH", express=True,
               publishers=("replayer",), subscribers=MEMBERS),
        Family(name="done", message=Done, reliable=True,
               latest=False, priority="INTERACTIVE_HIGH", express=True,
               publishers=MEMBERS, subscribers=("replayer",)),
        # Liveliness tokens: every service holds one (the Bus declares it) and watches them.
        Family(name="alive", message=None, reliable=True,
               latest=False, priority="DATA", express=False,
               publishers=("router", *_ALL), subscribers=("router", *_ALL)),
        # Opaque bytes that set up shared memory between every pair before the run
        # plays (the Bus sends and sinks them; shared/bus/shm_warmup.py); no data.
        Family(name="warmup", message=None, reliable=True,
               latest=True, priority="BACKGROUND", express=True,
               publishers=("router", *_ALL), subscribers=("router", *_ALL)),
    )
}

MESSAGE_OF: dict[str, type] = {n: f.message for n, f in CONTRACT.items() if f.message is not None}


class ContractError(ValueError):
    """A service declared or used a family against the contract."""


@dataclass(frozen=True)
class NodeSpec:
    """What one service subscribes to and publishes (the families, by name)."""

    role: str
    subscribes: tuple[str, ...]
    publishes: tuple[str, ...]

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ContractError(f"unknown role {self.role!r}; roles are {', '.join(ROLES)}")
        for fam in self.subscribes:
            if self.role not in _family(fam).subscribers:
                raise ContractError(f"{self.role} may not subscribe to {fam} (contract)")
        for fam in self.publishes:
            if self.role not in _family(fam).publishers:
                raise ContractError(f"{self.role} may not publish on {fam} (contract)")

    def check_subscribe(self, fam: str) -> None:
        if fam not in self.subscribes:
            raise ContractError(f"{self.role} subscribes to {fam} but did not declare it")

    def check_publish(self, fam: str) -> None:
        if fam not in self.publishes:
            raise ContractError(f"{self.role} publishes on {fam} but did not declare it")


def _family(name: str) -> Family:
    try:
        return CONTRACT[name]
    except KeyError:
        raise ContractError(f"unknown topic family {name!r}") from None


def table_markdown() -> str:
    """The contract as a Markdown table (shown in docs/architecture.md §4; tests/test_contract.py
    checks that it appears there unchanged)."""
    rows = ["| family | key | message | delivery | priority | publishers | subscribers |",
            "|---|---|---|---|---|---|---|"]
    for f in CONTRACT.values():
        delivery = ("latest wins, droppable" if f.latest else
                    "reliable" if f.reliable else "droppable")
        msg = f.message.__name__ if f.message else {"clock": "queryable", "warmup": "bytes"}.get(
            f.name, "token")
        rows.append(f"| {f.name} | `{f.key}` | {msg} | {delivery} | {f.priority} | "
                    f"{', '.join(f.publishers)} | {', '.join(f.subscribers)} |")
    return "\n".join(rows)
