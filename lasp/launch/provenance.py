"""Where a result came from: the commit, the machine and the command (for docs/results.md)."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True,
                             timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def cpu_model() -> str:
    """The CPU's model name (Linux), else what platform says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def git_state() -> tuple[str | None, bool | None]:
    """The commit checked out and whether tracked files differ from it (None: no git)."""
    status = _git("status", "--porcelain", "--untracked-files=no")
    return _git("rev-parse", "HEAD"), bool(status) if status is not None else None


def machine() -> str:
    """The machine in one line: CPU count and model, operating system and kernel."""
    return f"{os.cpu_count()} CPUs, {cpu_model()}, {platform.system()} {platform.release()}"


def provenance() -> dict:
    """The commit (and whether the tree had uncommitted changes), machine, date, command."""
    commit, dirty = git_state()
    return {
        "commit": commit,
        "dirty": dirty,
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "machine": machine(),
        "command": "lasp " + " ".join(sys.argv[1:]) if sys.argv else "",
    }
