"""`lasp bench` (and other `lasp` commands) as the real command in a process of its own, for
the tests that signal the launcher itself (SIGTERM, SIGKILL), and what the run left running."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from helpers.zenoh import free_port, wait_for
from lasp.launch.compose import REPO


def lasp_command(*args: str) -> subprocess.Popen:
    """`lasp ARGS` started in the repository, stdout and stderr together as text."""
    return subprocess.Popen([sys.executable, "-m", "lasp.cli", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def bench_command(world: Path, runs: Path, run: str, *extra: str) -> subprocess.Popen:
    """`lasp bench` of the replay detector on `world`, on a router port of its own."""
    return lasp_command("bench", "--data", str(world), "--runs", str(runs), "--run", run,
                        "--detector", "replay", "--profile", "none", "--timeout", "150",
                        "--env", f"LASP_ROUTER_PORT={free_port()}", *extra)


def read_text(path: Path) -> str:
    """The file's text ("" while it does not exist)."""
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def pids_when_playing(proc: subprocess.Popen, run_dir: Path) -> dict[str, int]:
    """Wait until the run's replayer plays (and a second more); the run's service pids."""
    replayer = run_dir / "logs" / "replayer.log"
    assert wait_for(lambda: "INFO playing " in read_text(replayer) or proc.poll() is not None,
                    120)
    assert proc.poll() is None, proc.communicate()[0]
    time.sleep(1.0)
    pids = json.loads((run_dir / "pids.json").read_text())
    assert {"router", "scorer", "detector", "replayer"} <= set(pids)
    return pids


def left_running(pids: dict[str, int]) -> dict[str, list[int]]:
    """Live processes (not zombies) in the process group of any service of the run: the
    services and what they started (the detector's compute child)."""
    groups = set(pids.values())
    out: dict[str, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            state, _ppid, pgrp = read_text(entry / "stat").rsplit(") ", 1)[1].split()[:3]
        except (IndexError, ValueError):
            continue
        if int(pgrp) in groups and state != "Z":
            name = next(n for n, p in pids.items() if p == int(pgrp))
            out.setdefault(name, []).append(int(entry.name))
    return out
