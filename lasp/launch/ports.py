"""Free TCP ports for local runs, chosen where the kernel never hands out ports itself.

A port found by binding to 0 comes from the ephemeral range, and the kernel may give
it to any outgoing connection (a Zenoh client's, say) before the service that was
promised it binds it: a metrics endpoint then fails at start-up. Ports below the
ephemeral range are only ever taken by someone asking for them by number.
"""

from __future__ import annotations

import random
import socket
from pathlib import Path

_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
_LOWEST = 20000
_given: set[int] = set()


def _ephemeral_low() -> int:
    try:
        return int(_RANGE_FILE.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def _bindable(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


def free_port() -> int:
    """A TCP port free now, below the ephemeral range, not handed out before by this process."""
    high = _ephemeral_low() - 1
    if high - _LOWEST < 1000:  # an unusual range: fall back to the kernel's choice
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            return int(s.getsockname()[1])
    rng = random.SystemRandom()
    for _ in range(200):
        port = rng.randint(_LOWEST, high)
        if port not in _given and _bindable(port):
            _given.add(port)
            return port
    raise OSError(f"no free TCP port found in {_LOWEST}-{high}")
