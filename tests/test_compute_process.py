"""The compute child: calls in, results and exceptions out, a dead child never a hang."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from lasp.shared.compute.process import (
    ComputeProcess,
    ComputeProcessDied,
    ComputeProcessError,
    compute_cpus,
)


class Counter:
    def __init__(self, start: int) -> None:
        self.n = start


def make_counter(start: int) -> Counter:
    return Counter(start)


def add(state: Counter, k: int) -> tuple[int, int]:
    state.n += k
    return state.n, os.getpid()


def fail(state: Counter, text: str) -> None:
    raise ValueError(text)


def fail_unpicklable(state: Counter) -> None:
    class Local(Exception):  # a class pickle cannot find by name
        pass

    raise Local("local class")


def burn(state: Counter, seconds: float) -> float:
    t0 = time.process_time()
    while time.process_time() - t0 < seconds:
        pass
    return time.process_time() - t0


def hang(state: Counter) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # ignores the polite stop too
    time.sleep(60)


def exit_hard(state: Counter) -> None:
    os._exit(7)


def broken_factory() -> Counter:
    raise RuntimeError("no model here")


def affinity(state: Counter) -> list[int]:
    return sorted(os.sched_getaffinity(0))


def describe(state: Counter) -> str:
    return f"counter at {state.n}"


def test_calls_run_in_the_child_and_keep_its_state() -> None:
    with ComputeProcess(make_counter, (10,), share=None, name="t", period_us=10_000,
                        describe=describe) as child:
        assert child.info.info == "counter at 10" and child.info.throttle == "none"
        n, pid = child.call(add, 5)
        assert (n, pid) == (15, child.pid) and pid != os.getpid()
        assert child.call(add, 1)[0] == 16
        spent = child.call(burn, 0.05)
        assert spent >= 0.05 and child.cpu_time() >= spent  # the child's CPU clock


def test_an_exception_in_the_child_is_raised_here_and_the_child_goes_on() -> None:
    with ComputeProcess(make_counter, (0,), share=None, name="t", period_us=10_000) as child:
        with pytest.raises(ValueError, match="bad frame"):
            child.call(fail, "bad frame")
        with pytest.raises(ComputeProcessError, match="Local: local class"):
            child.call(fail_unpicklable)
        assert child.call(add, 2)[0] == 2


def test_a_failing_factory_is_a_clear_error_at_start() -> None:
    with pytest.raises(RuntimeError, match="no model here"):
        ComputeProcess(broken_factory, share=None, name="t", period_us=10_000)


def test_a_child_that_dies_raises_instead_of_hanging() -> None:
    child = ComputeProcess(make_counter, (0,), share=None, name="t", period_us=10_000)
    try:
        with pytest.raises(ComputeProcessDied, match="exit code 7"):
            child.call(exit_hard)
        with pytest.raises(ComputeProcessDied):
            child.call(add, 1)
    finally:
        child.close()
    killed = ComputeProcess(make_counter, (0,), share=None, name="t", period_us=10_000)
    try:
        os.kill(killed.pid, signal.SIGKILL)
        with pytest.raises(ComputeProcessDied, match="exit code -9"):
            killed.call(add, 1)
    finally:
        killed.close()


def test_a_call_may_time_out_and_close_stops_a_child_that_ignores_the_stop() -> None:
    child = ComputeProcess(make_counter, (0,), share=None, name="t", period_us=10_000)
    with pytest.raises(TimeoutError, match="hang"):
        child.call(hang, timeout_s=1.0)
    pid = child.pid
    child.close()  # asks, terminates (ignored), kills
    status = Path(f"/proc/{pid}/status")
    assert not status.exists() or "zombie" in status.read_text()
    with pytest.raises(ComputeProcessDied, match="closed"):
        child.call(add, 1)


def test_a_share_is_kept_on_the_last_cpus_it_can_use() -> None:
    assert compute_cpus(0.5, {0, 1}) == {1}
    assert compute_cpus(1.0, {0, 1}) == {1}
    assert compute_cpus(2.0, {0, 1, 2, 3}) == {2, 3}
    assert compute_cpus(1.5, {0, 1}) is None  # it needs every CPU there is
    assert compute_cpus(None, {0, 1}) is None and compute_cpus(0.0, {0, 1}) is None


def test_the_child_runs_on_the_cpus_it_was_given() -> None:
    mine = sorted(os.sched_getaffinity(0))
    if len(mine) < 2:
        pytest.skip("one CPU: nothing to keep apart")
    with ComputeProcess(make_counter, (0,), share=None, name="t", period_us=10_000,
                        cpus={mine[-1]}) as child:
        assert child.info.cpus == (mine[-1],)
        assert child.call(affinity) == [mine[-1]]
    assert sorted(os.sched_getaffinity(0)) == mine  # ours untouched
