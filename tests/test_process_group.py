"""The launcher's process group: a run that ended by itself lets its producers exit on their
own before anyone is signalled (real child processes)."""

from __future__ import annotations

import sys
from pathlib import Path

from lasp.launch.compose import LocalService
from lasp.launch.processes import ProcessGroup

# ends by itself 1 s after its start; a SIGTERM meanwhile kills it (the default handler)
ENDING = "import time; time.sleep(1.0)"
STUCK = "import time; time.sleep(60)"


def _group(tmp_path: Path, code: str) -> ProcessGroup:
    group = ProcessGroup(tmp_path)
    group.start(LocalService("detector", [sys.executable, "-c", code], {}))
    group.start(LocalService("scorer", [sys.executable, "-c", "pass"], {}))
    group.procs["scorer"].wait(10)
    return group


def test_an_ending_producer_exits_on_its_own_when_given_time(tmp_path: Path) -> None:
    group = _group(tmp_path, ENDING)
    group.stop(settle_s=10.0)
    assert group.exit_codes()["detector"] == 0 and "detector" not in group.stopped


def test_without_settling_the_same_producer_is_killed(tmp_path: Path) -> None:
    group = _group(tmp_path, ENDING)
    group.stop()
    assert group.exit_codes()["detector"] == -15 and "detector" in group.stopped


def test_a_stuck_producer_is_still_stopped_after_the_settle(tmp_path: Path) -> None:
    group = _group(tmp_path, STUCK)
    group.stop(settle_s=0.5)
    assert group.exit_codes()["detector"] == -15 and "detector" in group.stopped
