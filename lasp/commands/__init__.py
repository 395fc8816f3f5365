"""Subcommands of `lasp`: each module defines `register(subparsers)` and sets `func`.

Modules must import heavy dependencies (torch, cv2, zenoh) inside their handlers so
`lasp --help` stays fast.
"""

import sys


def error(msg: str) -> int:
    """Print a one-line `error: ...` to stderr; 2, the exit code of bad input."""
    print(f"error: {msg}", file=sys.stderr)
    return 2
