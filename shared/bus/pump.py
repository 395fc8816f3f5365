"""The daemon thread that drains a Zenoh channel into Python.

Why not Zenoh's Python callbacks: they run on a non-daemon thread that keeps a
process alive if its session is never closed (docs/architecture.md#4-topics-and-their-delivery),
and a direct one would stall the link on the GIL.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import zenoh

from ..compute.thread_names import name_os_thread


def pump_thread(handler: Any, on_item: Callable[[Any], None], on_end: Callable[[], None],
                name: str) -> threading.Thread:
    """A daemon thread feeding ``on_item`` from a Zenoh channel until it closes."""

    def run() -> None:
        name_os_thread(name)
        try:
            while True:
                try:
                    item = handler.recv()  # releases the GIL; ZError once the channel closes
                except zenoh.ZError:
                    return
                on_item(item)
        finally:
            on_end()

    th = threading.Thread(target=run, name=name, daemon=True)
    th.start()
    return th
