"""The replayer's end-of-stream figures: jitter and the frame period it achieved."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from lasp.shared.data.playback import publish_stats, raise_priority, realtime_scheduling


def test_the_period_is_measured_against_the_data_period_over_the_rate() -> None:
    t = np.r_[np.arange(10) * 83_333, 5_000_000 + np.arange(10) * 83_333]  # two scenes
    for rate in (0.5, 2.0):
        late = np.tile([0, 300], 10)
        wall = np.r_[np.arange(10) * 83_333 / rate, 9e6 + np.arange(10) * 83_333 / rate]
        wall = (wall + late).astype(np.int64)
        s = publish_stats(late.tolist(), wall.tolist(), t.tolist(), rate, [0] * 10 + [1] * 10)
        assert abs(s["period_asked_p50_us"] - 83_333 / rate) <= 1
        assert abs(s["period_ratio_ppm"] - 1_000_000) < 10_000  # the scene gap is no period
        assert s["jitter_p99_us"] == 300 and s["period_error_p99_us"] <= 301


def test_the_figures_fit_a_control_message() -> None:
    from lasp.shared.messages import Control

    t = np.arange(5) * 83_333
    counts = publish_stats([5, 0, 7, 1, 2], t.tolist(), t.tolist(), 1.0)
    Control(op="end_of_stream", sender="replayer", wall=1, counts=counts)  # validates


def test_a_player_that_runs_at_the_wrong_rate_shows_it() -> None:
    t = np.arange(20) * 83_333
    s = publish_stats([0] * 20, (t * 1.0).astype(np.int64).tolist(), t.tolist(), 2.0)
    assert s["period_ratio_ppm"] == 2_000_000  # played at rate 1 when asked for 2
    assert publish_stats([], [], [], 1.0) == {"jitter_p50_us": 0, "jitter_p99_us": 0,
                                              "jitter_max_us": 0}


def test_niceness_is_raised_where_allowed_and_reported_either_way() -> None:
    # Linux niceness is per thread: try it on a thread of its own, not on the test runner
    seen: dict[str, int] = {}

    def probe() -> None:
        before = os.getpriority(os.PRIO_PROCESS, 0)
        seen["lowered"] = raise_priority(before + 1)  # lowering priority is always allowed
        seen["before"] = before
        seen["raised"] = raise_priority(-20)

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    assert seen["lowered"] == seen["before"] + 1
    assert seen["raised"] in (-20, seen["lowered"])  # root gets it; others keep what they had


def test_the_timer_thread_gets_real_time_priority_where_allowed() -> None:
    """On its own thread (the setting is per thread), so the test process keeps its own."""

    got: dict = {}

    def on_thread() -> None:
        got["off"] = realtime_scheduling(0)
        got["policy_off"] = os.sched_getscheduler(0)
        got["bad"] = realtime_scheduling(100)  # out of 1..99: refused, normal kept
        got["policy_bad"] = os.sched_getscheduler(0)
        got["on"] = realtime_scheduling(5)
        got["policy_on"] = os.sched_getscheduler(0)

    t = threading.Thread(target=on_thread)
    t.start()
    t.join()
    assert got["off"] == 0 and got["policy_off"] == os.SCHED_OTHER
    assert got["bad"] == 0 and got["policy_bad"] == os.SCHED_OTHER
    if got["on"] == 0:
        pytest.skip("no permission for SCHED_FIFO here (needs root or CAP_SYS_NICE)")
    assert got["on"] == 5 and got["policy_on"] == os.SCHED_FIFO
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # this thread untouched
