"""Faults under the engine: while a deployed stack plays a run, its tasks are killed, frozen
and cut off with docker's own commands, and what the engine did about each is measured.

`lasp swarm faults` (swarm_run.py, for lasp/commands/swarm.py) deploys the stack, calls
:func:`inject_all` once the run plays, waits for the report and tabulates it
(fault_table.py). All faults go into one run, one after another, so one deployment serves
them all: each fault waits until its service is back on the bus (its liveliness token as the
scorer logged it; the run log is on the manager's disk, the scorer's clock is the host's)
and the run has settled before the next, so the report's outages stay apart and each is
matched to its fault by service and time.

- `kill`: `docker kill` of the task's container; the restart policy (on-failure, 1 s delay)
  starts a new one. Measured: the new container's start, from the kill.
- `pause`: `docker pause`, `unpause` after `hold_s`: a hung process, whose token the others
  drop after the link lease.
- `cut`: `docker network disconnect` from the stack's overlay, `connect` after `hold_s`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import TypeVar

from lasp.shared.clock import now_us
from lasp.shared.contract import REPLAYER, SCORER, compensator_name
from lasp.shared.scoring.outages import LINK
from lasp.shared.scoring.records import parse_records
from lasp.shared.scoring.runlog import LogTail
from lasp.shared.settings import WORKER

from .stack import NETWORK, SwarmError, docker

T = TypeVar("T")
ACTIONS = ("kill", "pause", "cut")
POLL_S = 0.1


class FaultError(SwarmError):
    """A fault could not be injected or its service never came back (the message says which)."""


@dataclass(frozen=True)
class Fault:
    """One fault: what is done to which stack service, and what the report should call it."""

    key: str  # short id, e.g. detector-kill
    title: str  # what is done, as the table says it
    service: str  # the stack's service, without the stack's prefix
    action: str  # one of ACTIONS
    outage: str  # the report's name for the outage it causes
    token: str  # the liveliness token whose return means the service is back


def standard_faults(hold_s: float = 3.0, method: str = "kalman") -> tuple[Fault, ...]:
    """The faults of docs/deploy.md's table, in the order they are injected."""
    comp = compensator_name(method)
    return (
        Fault("detector-kill", "detector task killed (`docker kill`)", "detector", "kill",
              WORKER, WORKER),
        Fault("detector-pause", f"detector frozen {hold_s:g} s (`docker pause`, `unpause`)",
              "detector", "pause", WORKER, WORKER),
        # the scorer loses its link with everyone's: its own token's return is the link's
        Fault("router-restart", "router task killed (`docker kill`)", "router", "kill", LINK,
              SCORER),
        Fault("compensator-cut", f"{comp} cut off {hold_s:g} s (`docker network disconnect`, "
              "`connect`)", comp, "cut", comp, comp),
    )


@dataclass(frozen=True)
class Injected:
    """A fault as it went: when (wall µs, the host's clock), what the engine did, when the
    service was back."""

    fault: Fault
    at_us: int  # injected
    lifted_us: int  # unpaused or reconnected (the kill: = at_us)
    restarted_s: float | None  # a kill: the new task container's start, seconds after it
    same_task: bool  # the task's container after the fault is the one before it
    back_us: int  # the service's token back on the bus (the scorer's log)

    @property
    def back_s(self) -> float:
        return (self.back_us - self.at_us) / 1e6


class RunWatch:
    """The run log as the scorer writes it: liveliness changes, the first tick, the end."""

    def __init__(self, log: Path) -> None:
        self._tail = LogTail(log)
        self.alive: list[tuple[int, str, bool]] = []
        self.first_tick_us: int | None = None
        self.ended = False  # the replayer's end of stream is logged

    def poll(self) -> None:
        run = parse_records(self._tail.read_new())
        self.alive += run.alive
        if run.ticks and self.first_tick_us is None:
            self.first_tick_us = min(r for r, _ in run.ticks)
        self.ended = self.ended or any(
            c.op == "end_of_stream" and c.sender == REPLAYER for _, c in run.controls)

    def back_after(self, token: str, at_us: int) -> int | None:
        """When `token` came back after it went at or after `at_us` (None: not yet)."""
        gone = False
        for wall, service, up in self.alive:
            if service != token or wall < at_us:
                continue
            if not up:
                gone = True
            elif gone:
                return wall
        return None


def wait_for(probe: Callable[[], T | None], timeout_s: float, what: str) -> T:
    """Poll until `probe` gives something (FaultError naming `what` after `timeout_s`)."""
    deadline = time.monotonic() + timeout_s
    while True:
        got = probe()
        if got is not None and got is not False:
            return got
        if time.monotonic() > deadline:
            raise FaultError(f"{what}: not within {timeout_s:g} s")
        time.sleep(POLL_S)


def task_container(service: str) -> str | None:
    """The running container of a one-replica stack service (None: none runs now)."""
    ids = docker("ps", "-q", "--no-trunc", "--filter", f"label=com.docker.swarm.service.name="
                 f"{service}", "--filter", "status=running").split()
    return ids[0] if ids else None


def rejected(stack: str) -> str | None:
    """A task the engine refused to start (a missing bind source, a missing image) — the
    run will never play — as its line of `docker stack ps`; None if there is none."""
    out = docker("stack", "ps", "--no-trunc", "--format", "{{.Name}}|{{.CurrentState}}|"
                 "{{.Error}}", stack, check=False)
    for line in out.splitlines():
        name, state, err = [*line.split("|", 2), "", ""][:3]
        if state.startswith("Rejected"):
            return f"{name}: {err}"
    return None


def stack_tasks(stack: str, last: int = 30) -> str:
    """The stack's tasks, newest first, with their state and error (for a failure)."""
    out = docker("stack", "ps", "--no-trunc", "--format",
                 "{{.Name}} {{.CurrentState}} {{.Error}}", stack, check=False)
    return "\n".join(out.splitlines()[:last])


def _started_us(container: str) -> int:
    """The container's start, µs of the host's wall clock (docker gives ns, RFC 3339)."""
    stamp = docker("inspect", "--format", "{{.State.StartedAt}}", container).strip()
    head, _, frac = stamp.rstrip("Z").partition(".")
    return int(datetime.fromisoformat(head + "+00:00").timestamp()) * 1_000_000 + int(
        (frac + "000000")[:6])


def inject_all(stack: str, log: Path, faults: tuple[Fault, ...], hold_s: float = 3.0,
               settle_s: float = 3.0, timeout_s: float = 120.0,
               start_timeout_s: float = 600.0) -> tuple[list[Injected], RunWatch]:
    """Wait until the run plays, then inject each fault and wait until its service is back
    and `settle_s` more; what happened, and the watch on the log."""
    watch = RunWatch(log)
    polls = 0

    def playing() -> bool:
        nonlocal polls
        watch.poll()
        polls += 1
        refused = rejected(stack) if polls % 20 == 0 else None  # about every 2 s
        if refused:
            raise FaultError(f"the engine refused a task of stack {stack}: {refused}")
        return watch.first_tick_us is not None

    wait_for(playing, start_timeout_s, f"stack {stack}: the run's first tick in {log}")
    time.sleep(settle_s)  # the detector's first results, before the first fault
    done = []
    for fault in faults:
        watch.poll()
        if watch.ended:
            raise FaultError(f"the scene ended before '{fault.title}' could be injected: "
                             "play a longer one")
        done.append(inject(stack, fault, watch, hold_s, timeout_s))
        time.sleep(settle_s)
    return done, watch


def inject(stack: str, fault: Fault, watch: RunWatch, hold_s: float,
           timeout_s: float) -> Injected:
    """One fault, then what the engine did and when the service was back on the bus."""
    if fault.action not in ACTIONS:
        raise ValueError(f"{fault.key}: action {fault.action!r} is not one of {ACTIONS}")
    service = f"{stack}_{fault.service}"
    before = task_container(service)
    if before is None:
        raise FaultError(f"{service} has no running task to inject '{fault.title}' into")
    at = now_us()
    if fault.action == "kill":
        docker("kill", before)
    else:
        on, off = (("pause",), ("unpause",)) if fault.action == "pause" else (
            ("network", "disconnect", f"{stack}_{NETWORK}"),
            ("network", "connect", f"{stack}_{NETWORK}"))
        docker(*on, before)
        time.sleep(hold_s)
        docker(*off, before)
    lifted = now_us()

    def another() -> str | None:
        now = task_container(service)
        return now if now not in (None, before) else None

    restarted = None
    if fault.action == "kill":
        new = wait_for(another, timeout_s, f"{service}: a new task after the kill")
        restarted = round((_started_us(new) - at) / 1e6, 2)

    def back() -> int | None:
        watch.poll()
        return watch.back_after(fault.token, at)

    back_us = wait_for(back, timeout_s, f"{fault.token} back on the bus after '{fault.title}'")
    return Injected(fault, at, lifted, restarted, task_container(service) == before, back_us)
