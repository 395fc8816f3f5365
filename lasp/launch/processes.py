"""The processes of one run: started in sessions of their own, always stopped, in order.

Each service runs in its own session (a terminal's Ctrl-C reaches only the
launcher, which stops the services itself, see signals.py), and dies with the
launcher should it be killed outright (SIGKILL: orphans.py). Stopping goes in
three stages so the run writes what it can: first every producer (newest first:
replayer, compensators, detector), then the scorer, which scores what it
recorded (it gets longer), then the router everyone talked through. Each stage
gets SIGTERM to the whole process group, then SIGKILL after its grace.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

from .compose import REPO, LocalService
from .orphans import launcher_env
from .signals import deferred

LAST = ("scorer", "router")  # stopped after the rest, in this order
GRACE_S = 5.0
SCORER_GRACE_S = 60.0  # scoring what was recorded takes a while on a long run
# after a run that ended by itself, the time the producers get to exit on their own before
# SIGTERM: they sent their end of stream and are closing (a detector's plugin child and its
# session take seconds to wind down on a loaded host; signalled meanwhile, one died of it)
SETTLE_S = 10.0


class ProcessGroup:
    """The started services; stopping is always complete (nothing is left running)."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self.stopped: set[str] = set()  # still running when the launcher stopped the run
        self.logs = run_dir / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)

    def start(self, svc: LocalService) -> subprocess.Popen:
        # launcher_env: the service dies with this process, even a SIGKILLed one (orphans.py)
        env = {**os.environ, **svc.env, "PYTHONUNBUFFERED": "1", **launcher_env()}
        with open(self.logs / f"{svc.name}.log", "wb") as out, deferred():
            # deferred: a stop signal cannot land between the fork and the record of the pid
            proc = subprocess.Popen(
                svc.argv,
                env=env,
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                start_new_session=True,
                cwd=REPO,
            )
            self.procs[svc.name] = proc
            self._write_pids()
        return proc

    def _write_pids(self) -> None:
        (self.run_dir / "pids.json").write_text(
            json.dumps({n: p.pid for n, p in self.procs.items()}, indent=1)
        )

    def stages(self) -> list[list[str]]:
        """Who is stopped together, stage by stage (see the module doc)."""
        first = [n for n in reversed(self.procs) if n not in LAST]
        return [first, *([n] for n in LAST if n in self.procs)]

    def stop(self, before_last: Callable[[], None] | None = None, settle_s: float = 0.0) -> None:
        """Stop every service, stage by stage; `before_last` runs before the last stage.

        `settle_s` > 0 (a run that ended by itself): the first stage, the producers, gets
        that long to exit on its own before it is signalled; a producer that does exit
        meanwhile was not stopped.
        """
        stages = self.stages()
        if settle_s > 0 and stages:
            self._settle([self.procs[n] for n in stages[0]], settle_s)
        self.stopped |= {n for n, p in self.procs.items() if p.poll() is None}
        for i, names in enumerate(stages):
            if i == len(stages) - 1 and before_last is not None:
                before_last()
            grace = SCORER_GRACE_S if names == ["scorer"] else GRACE_S
            self._stop([self.procs[n] for n in names], grace)

    @staticmethod
    def _settle(procs: list[subprocess.Popen], settle_s: float) -> None:
        deadline = time.monotonic() + settle_s
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(max(0.0, deadline - time.monotonic()))

    @staticmethod
    def _stop(procs: list[subprocess.Popen], grace_s: float) -> None:
        for p in procs:
            if p.poll() is None:
                _signal_group(p, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for p in procs:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(p, signal.SIGKILL)
                p.wait(5)

    def exit_codes(self) -> dict[str, int | None]:
        return {n: p.poll() for n, p in self.procs.items()}

    def last_line(self, name: str) -> str:
        """The last line of a service's log (its error, when it failed)."""
        return last_line(self.logs / f"{name}.log")


def last_line(log: Path) -> str:
    """The last line of a log, cut to 300 characters ("" if there is none)."""
    try:
        lines = log.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return lines[-1][:300] if lines else ""


def _signal_group(p: subprocess.Popen, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(p.pid, sig)
