"""A run that went wrong says so (issue 12): `lasp bench` and `lasp experiment` as real
commands over real processes and Zenoh on loopback.

A stop signal to the launcher stops every service of the run and exits non-zero; a
service that fails at start-up fails the run within seconds, quoting its error line;
a run that is not complete exits non-zero and prints its reasons, not a table.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
from datetime import datetime
from pathlib import Path

import pytest
import yaml
from helpers.bench_command import bench_command, lasp_command, left_running, pids_when_playing
from helpers.reports import compensator_rows
from helpers.world import fixed_profile, make_world
from helpers.zenoh import wait_for

from lasp.commands.bench import _verdict
from lasp.experiment.report import summarise, table
from lasp.launch.launcher import BenchResult
from lasp.shared.scoring.report import format_table


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two 6-second scenes; the val one (72 sweeps) is played."""
    return make_world(tmp_path_factory.mktemp("honest-world"), scenes=2, duration=6.0,
                      width=160, height=90, split_val=0.5)


REPLAYER_WAIT_S = 120.0  # how long the replayer waits for the services (its --wait-timeout)


def _stamp(line: str) -> float:
    """The time (epoch seconds) of a service's log line, `2026-12-22 11:28:18,796 name ...`."""
    return datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f").timestamp()


def _sigterm_when_playing(proc: subprocess.Popen, run_dir: Path) -> dict[str, int]:
    """SIGTERM the launcher a second into playback; the run's pids."""
    pids = pids_when_playing(proc, run_dir)
    proc.send_signal(signal.SIGTERM)
    return pids


@pytest.mark.slow
def test_sigterm_to_lasp_bench_stops_every_service(world: Path, tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    proc = bench_command(world, runs, "term")
    pids = _sigterm_when_playing(proc, runs / "term")
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, out
    assert left_running(pids) == {}, out
    assert "stopped by SIGTERM" in out
    assert "online mAP" not in out  # no results table for a broken run
    # the scorer was stopped last and wrote what it had
    assert (runs / "term" / "report.json").is_file(), out


@pytest.mark.slow
def test_sigterm_to_lasp_experiment_stops_the_point_and_keeps_the_record(
    world: Path, tmp_path: Path
) -> None:
    fixed_profile(tmp_path / "fast.json", 100.0)
    grid = tmp_path / "one.yaml"
    grid.write_text(yaml.safe_dump({
        "name": "one", "profiles": ["fast.json"], "methods": ["zero-hold"],
        "env": {"LASP_DETECTOR": "replay"}, "timeout_s": 150,
    }))
    out_dir = tmp_path / "out"
    proc = lasp_command("experiment", "--grid", str(grid), "--data", str(world),
                        "--out", str(out_dir))
    run_dir = out_dir / "runs" / "one-p01"
    assert wait_for(lambda: (run_dir / "pids.json").is_file() or proc.poll() is not None, 120)
    pids = _sigterm_when_playing(proc, run_dir)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, out
    assert left_running(pids) == {}, out
    exp = json.loads((out_dir / "experiment.json").read_text())
    assert exp["interrupted"] == "SIGTERM"
    (point,) = exp["points"]
    assert point["status"] != "ok" and "stopped by SIGTERM" in point["error"]


@pytest.mark.slow
def test_a_detector_failing_at_start_fails_the_run_within_seconds(
    world: Path, tmp_path: Path
) -> None:
    """The detector refuses its command line (a value only it checks) and exits at once.

    Deadline (the issue's): the run is stopped within 10 s of the detector's exit, not
    after the replayer's 120 s wait for it. Both ends are read from the run's own logs
    (the detector's last write, the launcher's line as it stops the run), so a slow
    start-up or a slow report on a loaded host does not count against it."""
    runs = tmp_path / "runs"
    proc = bench_command(world, runs, "baddet", "--env", "LASP_PRECISION=fp64")
    out, _ = proc.communicate(timeout=150 + REPLAYER_WAIT_S)
    assert proc.returncode == 1, out
    died = (runs / "baddet" / "logs" / "detector.log").stat().st_mtime  # written as it exits
    [stop] = [_stamp(line) for line in out.splitlines() if "the run cannot start" in line]
    assert -1.0 < stop - died < 10.0, (stop - died, out)
    assert "detector exited with code 2" in out
    assert "invalid choice: 'fp64'" in out  # its error line, quoted
    assert "online mAP" not in out
    pids = json.loads((runs / "baddet" / "pids.json").read_text())
    assert left_running(pids) == {}
    assert "replayer" in pids  # everyone had been started, and was stopped


@pytest.mark.slow
def test_a_complete_run_exits_0_with_its_table(world: Path, tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    proc = bench_command(world, runs, "ok")
    out, _ = proc.communicate(timeout=200)
    report = json.loads((runs / "ok" / "report.json").read_text())
    # the replay detector with no latency profile on a fresh world: nothing in this run may
    # go wrong, so a partial or failed outcome is a failure of the test, not a way out of it
    # (what a run that is not complete prints is the next test's)
    assert report["outcome"]["status"] == "complete", (report["outcome"], out)
    assert proc.returncode == 0, out
    assert "is not complete" not in out, out
    # the table printed is the run's own (every method's row, from its report.json)
    assert format_table(report) in out, out
    assert set(compensator_rows(report["methods"])) >= {"zero-hold", "constant-velocity",
                                                        "kalman", "trajectory"}, out
    assert os.path.isfile(runs / "ok" / "report.md")


def test_a_run_that_is_not_complete_prints_its_reasons_not_a_table(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """What `lasp bench` prints for a scored but partial run: exit 1, every reason, no table."""
    partial = {"outcome": {"status": "partial", "reasons": ["compensator-kalman gone at 3.1 s"]},
               "methods": {}}
    code = _verdict(BenchResult(tmp_path / "part", partial, {"router": 0, "scorer": 3}))
    out, err = capsys.readouterr()
    assert code == 1
    assert "error: run part is not complete:" in err
    assert "  - the run is partial: compensator-kalman gone at 3.1 s" in err
    assert "online mAP" not in out + err


def test_what_makes_a_run_not_complete(tmp_path: Path) -> None:
    partial = {"outcome": {"status": "partial", "reasons": ["compensator-kalman gone at 3.1 s"]}}
    r = BenchResult(tmp_path, partial, {"router": 0, "scorer": 3, "detector": -9})
    assert r.problems() == ["detector exited with code -9",
                            "the run is partial: compensator-kalman gone at 3.1 s"]
    # stopped early: the services the launcher stopped are its doing, not more reasons
    r = BenchResult(tmp_path, None, {"detector": 2, "replayer": -15}, error="detector exited "
                    "with code 2: bad option", stopped={"replayer"})
    assert r.problems() == ["detector exited with code 2: bad option", "no report was written"]
    # at the end of a run, a service that had to be killed did not stop cleanly
    r = BenchResult(tmp_path, {}, {"router": -9, "scorer": 0}, stopped={"router"})
    assert r.problems() == ["router did not stop cleanly (code -9)"]
    assert BenchResult(tmp_path, {"outcome": {"status": "complete"}}, {"a": 0}).problems() == []
    assert BenchResult(tmp_path, {}, {"a": 0}).problems() == []  # no outcome: unknown, not bad


def test_a_partial_point_keeps_its_numbers_and_is_marked(tmp_path: Path) -> None:
    point = {"id": "p01", "status": "partial", "error": "the run is partial: kalman gone",
             "logs": "x", "summary": summarise({}, ["zero-hold"]),
             "axes": {"cpus": 1.0, "profile": "orin", "net": "local", "net_detail": ""}}
    out = table({"methods": ["zero-hold"], "points": [point]})
    row = out.splitlines()[-1]
    assert row.startswith("| p01 (partial: the run is partial: kalman gone) | 1 | orin |")
