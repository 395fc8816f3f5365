"""Zenoh key expressions of a run, in one place (docs/architecture.md#4-topics-and-their-delivery).

``Topics("run1").detections("w0") == "lasp/run1/detections/w0"``. Names are
restricted to ``[A-Za-z0-9_.-]`` so they can never form wildcards (``*``,
``**``), verbatim chunks (``$*``) or extra levels (``/``); ``"*"`` is accepted
only where a subscriber means "every worker/method/service".
"""

from __future__ import annotations

import re
from dataclasses import dataclass

PREFIX = "lasp"
# Every topic family's key expression, written once: <run> is the run id, a last <name>
# the worker, method or service of a per-name family. The contract table's rows carry
# these (shared/contract.py `Family.key`; it cannot be the other way round, since the
# messages the contract names take their name rule, NAME, from here), and `Topics` builds
# every key from them.
KEYS: dict[str, str] = {
    "frames": f"{PREFIX}/<run>/frames",
    "ticks": f"{PREFIX}/<run>/ticks",
    "clock": f"{PREFIX}/<run>/clock",
    "detections": f"{PREFIX}/<run>/detections/<worker>",
    "stream": f"{PREFIX}/<run>/stream/<method>",
    "control": f"{PREFIX}/<run>/control",
    "advance": f"{PREFIX}/<run>/advance",  # the simulated clock's barrier
    "done": f"{PREFIX}/<run>/done/<service>",
    "alive": f"{PREFIX}/<run>/alive/<service>",
    "warmup": f"{PREFIX}/<run>/warmup/<service>",
}
FAMILIES = tuple(KEYS)
NAME = re.compile(r"[A-Za-z0-9_.\-]{1,64}")  # a key chunk: no wildcards, no levels

__all__ = ["FAMILIES", "KEYS", "NAME", "Topics", "check_name", "family", "label", "leaf"]


def check_name(name: str, what: str = "name", *, wildcard: bool = False) -> str:
    """``name`` if it is a safe key-expression chunk, else ValueError saying why."""
    if wildcard and name == "*":
        return name
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise ValueError(f"{what} {name!r} must be 1-64 chars of [A-Za-z0-9_.-]")
    return name


@dataclass(frozen=True)
class Topics:
    """The key expressions of one run."""

    run: str

    def __post_init__(self) -> None:
        check_name(self.run, "run")

    @property
    def root(self) -> str:
        return f"{PREFIX}/{self.run}"

    def key(self, family: str, name: str | None = None) -> str:
        """The key of `family` in this run (`name`: the worker, method or service of a
        per-name family, ``"*"`` for all of them), from its template in `KEYS`."""
        head, _, last = KEYS[family].replace("<run>", self.run).rpartition("/")
        if not last.startswith("<"):
            return f"{head}/{last}"
        chunk = check_name("*" if name is None else name, last.strip("<>"), wildcard=True)
        return f"{head}/{chunk}"

    @property
    def frames(self) -> str:
        return self.key("frames")

    @property
    def ticks(self) -> str:
        return self.key("ticks")

    @property
    def clock(self) -> str:
        return self.key("clock")

    @property
    def control(self) -> str:
        return self.key("control")

    def detections(self, worker: str = "*") -> str:
        return self.key("detections", worker)

    def stream(self, method: str = "*") -> str:
        return self.key("stream", method)

    @property
    def advance(self) -> str:
        return self.key("advance")

    def done(self, service: str = "*") -> str:
        return self.key("done", service)

    def alive(self, service: str = "*") -> str:
        return self.key("alive", service)

    def warmup(self, service: str = "*") -> str:
        return self.key("warmup", service)


def _parts(key: str) -> list[str]:
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != PREFIX or parts[2] not in FAMILIES:
        raise ValueError(f"{key!r} is not a lasp/<run>/<topic> key expression")
    return parts


def family(key: str) -> str:
    """``"detections"`` for ``lasp/r/detections/w0``: which QoS and message kind apply."""
    return _parts(key)[2]


def label(key: str) -> str:
    """The key without ``lasp/<run>/`` (``"detections/w0"``): a low-cardinality metric label."""
    return "/".join(_parts(key)[2:])


def leaf(key: str) -> str:
    """The last chunk: the worker, method or service name of a per-name topic."""
    return str(key).rsplit("/", 1)[-1]
