"""The whole topology as real processes over real Zenoh: the streaming benchmark end to end."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from helpers.bench_run import failures, run_pids, start_bench
from helpers.reports import assert_every_tick_answered
from helpers.world import fixed_profile, make_world
from helpers.zenoh import wait_for

from lasp.launch.launcher import BenchResult

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two 6-second scenes; the val one (6 s, 72 sweeps) is played."""
    return make_world(
        tmp_path_factory.mktemp("bench-world"),
        scenes=2,
        duration=6.0,
        width=160,
        height=90,
        split_val=0.5,
    )


_GARBAGE = textwrap.dedent("""
    import os, sys, time
    sys.path.insert(0, {tests!r})
    from helpers.zenoh import connect_config
    from lasp.shared.bus import Bus
    bus = Bus(connect_config({port}), {run!r})
    keys = [bus.topics.frames, bus.topics.ticks, bus.topics.detections("detector-0"),
            bus.topics.stream("zero-hold"), bus.topics.control]
    end = time.monotonic() + 3.0
    n = 0
    while time.monotonic() < end:
        for k in keys:
            bus.publisher(k).put_bytes(os.urandom(40 + n % 200))
        n += 1
        time.sleep(0.05)
    bus.close()
    print(n)
""")


def test_fixed_latency_run_garbage_and_rescore(world: Path, tmp_path: Path) -> None:
    profile = fixed_profile(tmp_path / "fixed.json", 250.0)
    th, box, port = start_bench(world, tmp_path, "fixed", LASP_PROFILE=str(profile))
    assert wait_for(lambda: "replayer" in run_pids(tmp_path, "fixed"), 60)
    # the garbage must reach the slowest starter too (on a loaded CI host the detector was
    # ready only after a fixed 1.5 s + 3 s window had passed)
    log = tmp_path / "runs" / "fixed" / "logs" / "detector.log"
    assert wait_for(lambda: log.is_file() and " ready: " in log.read_text(), 60)
    script = _GARBAGE.format(tests=str(Path(__file__).parent), port=port, run="fixed")
    garbage = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60
    )
    assert garbage.returncode == 0, garbage.stderr
    th.join(180)
    result: BenchResult = box["result"]
    report = result.report
    assert report is not None, "no report"
    assert all(code == 0 for code in result.exit_codes.values()), failures(result)
    m = report["methods"]
    zh, cv = m["zero-hold"], m["constant-velocity"]
    # a fixed 250 ms latency on moving traffic: extrapolating beats holding, online < offline
    assert zh["online"]["mAP"] < cv["online"]["mAP"]
    assert zh["online"]["mATE"] > cv["online"]["mATE"]
    assert zh["online"]["mAP"] < zh["offline"]["mAP"]
    w = report["workers"]["detector-0"]
    assert w["processing_ms"]["p50"] == pytest.approx(250.0, abs=15.0)
    assert 0.3 < w["drop_rate"] < 0.9  # a 250 ms worker takes about every third 83 ms frame
    assert zh["detection_age_ms"]["p50"] > 250.0
    # the Kalman tracker held at its tracks' data time is a row of its own, beside the tracker
    held = m["kalman-held"]
    assert held["answered"] > 0 and not held.get("marked"), held
    for key in ("mAP", "NDS", "mATE"):
        assert math.isfinite(held["online"][key]), (key, held["online"])
    assert held["detection_age_ms"]["p50"] > 250.0
    assert "| kalman (held) |" in (result.run_dir / "report.md").read_text()
    # garbage on every topic was counted and survived
    assert sum(report["malformed"].values()) > 0
    logs = result.run_dir / "logs"
    assert "malformed" in (logs / "compensator-zero-hold.log").read_text()
    assert "malformed" in (logs / "detector.log").read_text()
    # the durable log re-scores to the very same numbers
    out = tmp_path / "rescored"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "lasp.cli",
            "score",
            "--log",
            str(result.run_dir / "run.log"),
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    again = json.loads((out / "report.json").read_text())
    for method, entry in m.items():
        assert again["methods"][method]["online"] == entry["online"]
        assert again["methods"][method]["offline"] == entry["offline"]
    # the platform profile recorded from this run is the latency it was padded to
    prof = tmp_path / "recorded.json"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "lasp.cli",
            "profile",
            "record",
            "--log",
            str(result.run_dir / "run.log"),
            "--name",
            "here",
            "--measure",
            "processing",
            "--out",
            str(prof),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    assert json.loads(prof.read_text())["median_ms"] == pytest.approx(250.0, abs=15.0)
    for name in ("report.md", "latency.png", "score_vs_age.png", "methods.png"):
        assert (result.run_dir / name).stat().st_size > 0


def test_under_time_dilation_the_data_time_latency_follows_the_profile(
    world: Path, tmp_path: Path
) -> None:
    """A platform faster than the host, emulated: played at rate 0.5, a 150 ms profile is
    padded to 300 ms of wall time, so in data time (what is scored) the latency is 150 ms,
    and the report says it was dilated."""
    profile = fixed_profile(tmp_path / "fixed150.json", 150.0)
    th, box, _ = start_bench(world, tmp_path, "dilated", LASP_PROFILE=str(profile), LASP_RATE="0.5")
    th.join(240)
    result: BenchResult = box["result"]
    report = result.report
    assert report is not None and not result.problems(), failures(result)
    assert report["rate"] == pytest.approx(0.5, rel=0.01)
    w = report["workers"]["detector-0"]
    assert w["processing_ms"]["p50"] == pytest.approx(300.0, abs=20.0)  # wall
    assert w["processing_data_ms"]["p50"] == pytest.approx(150.0, abs=10.0)  # data time
    assert w["fps_data"] == pytest.approx(2 * w["fps"], rel=0.01)
    # an answer serves [t + 150, t + 300) ms (+ a sweep) in data time; undilated it would
    # serve [t + 300, t + 600)
    age = report["methods"]["zero-hold"]["detection_age_ms"]["p50"]
    assert 150.0 <= age < 400.0, age
    md = (result.run_dir / "report.md").read_text()
    assert "time dilation" in md and "rate 0.5" in md


def test_killing_the_detector_mid_run_still_gives_a_complete_report(
    world: Path, tmp_path: Path
) -> None:
    th, box, _ = start_bench(world, tmp_path, "kill", LASP_PROFILE="rtx3090")
    assert wait_for(lambda: "replayer" in run_pids(tmp_path, "kill"), 60)
    log = tmp_path / "runs" / "kill" / "logs" / "detector.log"
    assert wait_for(lambda: log.is_file() and "clock offset" in log.read_text(), 60)
    time.sleep(2.0)
    os.kill(run_pids(tmp_path, "kill")["detector"], signal.SIGKILL)
    th.join(180)
    result: BenchResult = box["result"]
    report = result.report
    assert report is not None
    assert result.exit_codes["detector"] == -signal.SIGKILL
    w = report["workers"]["detector-0"]
    assert w["frames_processed"] < 0.7 * w["frames_published"]
    assert "detector-0" not in (report["finished"] or [])
    for method, entry in report["methods"].items():
        # after the kill every answer is built from the last detection: the gap shows as age
        assert entry["detection_age_ms"]["max"] > 1500.0, method
    assert_every_tick_answered(report)
    zh = report["methods"]["zero-hold"]
    assert zh["online"]["mAP"] < zh["offline"]["mAP"]


def test_the_default_detector_is_the_shipped_lasp_model_end_to_end(
    world: Path, tmp_path: Path
) -> None:
    """The compose default: the `lasp` plugin on deploy/models/lasp_small.pt, 1 CPU, Orin."""
    th, box, _ = start_bench(world, tmp_path, "lasp", LASP_DETECTOR="lasp")
    th.join(240)
    result: BenchResult = box["result"]
    report = result.report
    assert report is not None, "no report"
    assert all(code == 0 for code in result.exit_codes.values()), failures(result)
    assert report["detector"].startswith("LASP (ode, ")
    assert report["detector"].endswith("lasp_small.pt)")
    w = report["workers"]["detector-0"]
    assert w["detector"] == "lasp" and w["frames_processed"] >= 3  # a 6 s scene, real compute
    assert w["processing_ms"]["p50"] >= 120.0  # the Orin profile's floor, or the model's own time
    assert report["outcome"]["status"] == "complete", report["outcome"]
    # The model detects, it does not merely answer: floors at about half of what this test's
    # own run measured (3 runs, 2026-12-20, the 2-core dev machine otherwise idle, stage-9
    # checkpoint; 12 of 72 frames processed): online mAP zero-hold 0.120-0.126,
    # constant-velocity 0.132-0.140, kalman 0.137-0.149, trajectory 0.124-0.128; online NDS
    # 0.190-0.195, 0.243-0.248, 0.245-0.251, 0.203-0.206; offline mAP 0.188-0.193. (Lower than
    # docs/benchmark.md's bench-world figures, mAP ~0.19-0.22 / NDS ~0.33-0.39: this world
    # is two 6 s scenes at 160x90.) A model that loads wrong or boxes in the wrong frame
    # scores near 0.
    floors = {"zero-hold": (0.06, 0.09), "constant-velocity": (0.06, 0.12),
              "kalman": (0.06, 0.12), "trajectory": (0.06, 0.10)}
    for method, (min_map, min_nds) in floors.items():
        online = report["methods"][method]["online"]
        assert online["mAP"] >= min_map and online["NDS"] >= min_nds, (method, online)
    assert report["methods"]["zero-hold"]["offline"]["mAP"] >= 0.09, report["methods"]
    assert_every_tick_answered(report)
    # the model's multimodal trajectories reached the scorer and were scored against GT futures
    assert report["trajectory"] is not None and report["trajectory"]["count"] > 0
    assert "detector failed" not in (result.run_dir / "logs" / "detector.log").read_text()
