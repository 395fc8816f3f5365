"""Loopback Zenoh for tests: unique ports, no multicast, short lease.

Every test session listens or connects on ``tcp/127.0.0.1:<port>`` with a port
`lasp.launch.ports.free_port` chose (below the kernel's ephemeral range, so no
outgoing connection takes it first), so parallel test runs (and other engineers'
runs on the same host) never meet on the bus.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

from lasp.launch.ports import free_port  # noqa: F401  (the tests' port source)
from lasp.shared.bus import BusConfig


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def listen_config(port: int, **kw) -> BusConfig:
    """The session others connect to."""
    return BusConfig(listen=(endpoint(port),), connect=(), multicast_scouting=False, **kw)


def connect_config(port: int, **kw) -> BusConfig:
    """A session that only dials ``port`` (listens nowhere)."""
    return BusConfig(listen=(), connect=(endpoint(port),), multicast_scouting=False, **kw)


def wait_for(cond: Callable[[], object], timeout: float, interval: float = 0.01) -> bool:
    """Poll ``cond`` until truthy or ``timeout`` s pass (a deadline, not a timing claim)."""
    deadline = time.monotonic() + timeout
    while True:
        if cond():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(interval)


PYTHON = sys.executable
