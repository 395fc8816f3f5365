"""The run's Zenoh shared-memory segments, released once its processes are gone.

Zenoh's shared-memory transport (`transport/shared_memory`, on by default in
BusConfig) gives every sending process a data segment and a 1.3 MB metadata
segment in /dev/shm. Each receiver (the router first of all) maps and locks the
senders' segments for as long as it lives, so a sender that exits, however cleanly,
cannot unlink its own, and the receiver does not either: every run used to leave
one per sending process behind (7 with the repo's topology). The launcher samples
which `*.zenoh` segments its services map while they run, and after the last has
exited unlinks those that no living process maps any more.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterable
from pathlib import Path

log = logging.getLogger("lasp.bench")

SHM_DIR = Path("/dev/shm")
SUFFIX = ".zenoh"  # Zenoh's POSIX segments; nothing else in /dev/shm is touched


def mapped(pid: int) -> set[Path]:
    """The Zenoh segments process `pid` maps (empty if it is gone)."""
    out = set()
    with contextlib.suppress(OSError):
        for line in Path(f"/proc/{pid}/maps").read_text().splitlines():
            i = line.find(str(SHM_DIR) + "/")
            if i >= 0:
                path = line[i:].removesuffix(" (deleted)")
                if path.endswith(SUFFIX):
                    out.add(Path(path))
    return out


def _all_pids() -> list[int]:
    return [int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit()]


class Segments:
    """The segments a run's processes were seen to map."""

    def __init__(self) -> None:
        self.seen: set[Path] = set()

    def sample(self, pids: Iterable[int]) -> None:
        for pid in pids:
            self.seen |= mapped(pid)

    def release(self) -> list[Path]:
        """Unlink the seen segments that still exist and that no living process maps."""
        left = {p for p in self.seen if p.exists()}
        if not left:
            return []
        in_use: set[Path] = set()
        for pid in _all_pids():
            in_use |= mapped(pid) & left
        released = []
        for path in sorted(left - in_use):
            with contextlib.suppress(FileNotFoundError, PermissionError):
                path.unlink()
                released.append(path)
        if released:
            log.info("released %d shared-memory segments the run's processes left in %s",
                     len(released), SHM_DIR)
        return released
