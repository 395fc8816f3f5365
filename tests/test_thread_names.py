"""Kernel thread names: short enough for the kernel's 15 bytes, and naming the topic."""

from __future__ import annotations

import threading

from lasp.shared.compute.thread_names import name_os_thread, short_name


def test_short_name_keeps_the_topic_and_drops_the_run() -> None:
    assert short_name("lasp-sub lasp/bench-20261216/detections/*") == "sub detections"
    assert short_name("lasp-sub lasp/r/stream/*") == "sub stream"
    assert short_name("lasp-sub lasp/r/ticks") == "sub ticks"
    assert short_name("lasp-runlog-fsync") == "runlog-fsync"
    assert len(short_name("lasp-sub lasp/r/a-very-long-topic-name")) == 15


def test_the_calling_thread_gets_the_name() -> None:
    seen: list[str] = []

    def body() -> None:
        name_os_thread("lasp-sub lasp/r/ticks")
        with open(f"/proc/self/task/{threading.get_native_id()}/comm") as f:
            seen.append(f.read().strip())

    t = threading.Thread(target=body)
    t.start()
    t.join()
    assert seen == ["sub ticks"]
