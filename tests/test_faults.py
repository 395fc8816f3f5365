"""Fault injection on the real topology: every fault ends in an honest report.

Each test runs `lasp bench`'s launcher (all services as processes over Zenoh on
loopback, the noisy-GT replay detector) on one 14-second scene and injects one
fault: the router killed and restarted, a compensator killed, the detector
stopped for 5 s, the replayer killed, the launcher itself killed with SIGKILL.
No detection that reached the scorer goes missing from its report (the ledger of
shared/scoring/ledger.py: the scorer's own count against the log and the report).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers.bench_command import bench_command, left_running, pids_when_playing
from helpers.bench_run import run_pids, start_bench
from helpers.world import make_world
from helpers.zenoh import wait_for

from lasp.launch.launcher import BenchResult
from lasp.shared.scoring.ledger import detection_ledger
from lasp.shared.settings import SETTINGS

pytestmark = pytest.mark.slow

RUN_S = 14.0


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two 14-second scenes; the val one is played."""
    return make_world(tmp_path_factory.mktemp("fault-world"), scenes=2, duration=RUN_S,
                      width=160, height=90, split_val=0.5)


def _playing(tmp: Path, run: str) -> dict:
    """Wait until the replayer plays (its log says so); the run's pids."""
    log = tmp / "runs" / run / "logs" / "replayer.log"
    assert wait_for(lambda: log.is_file() and "playing" in log.read_text(), 90), "never played"
    time.sleep(3.0)  # the first frame comes 1 s after "playing" (--lead)
    return run_pids(tmp, run)


def _finish(th, box: dict) -> BenchResult:
    """The run's result once it ended; every detection that reached its scorer is in its
    report (when it wrote one)."""
    th.join(240)
    assert not th.is_alive(), "the run did not end"
    result = box["result"]
    if result.report is not None:
        ledger = detection_ledger(result.run_dir / "run.log", result.report)
        assert ledger.received is not None and ledger.lost == 0, ledger
    return result


def test_a_router_restart_is_ridden_out_and_recorded(world: Path, tmp_path: Path) -> None:
    th, box, port = start_bench(world, tmp_path, "router")
    pids = _playing(tmp_path, "router")
    os.kill(pids["router"], signal.SIGKILL)
    time.sleep(2.0)
    env = {**os.environ, "LASP_RUN": "router", "LASP_ZENOH_MULTICAST": "false",
           "LASP_ZENOH_LEASE_MS": "1000"}
    router = subprocess.Popen(
        [sys.executable, "-m", "lasp.cli", "serve", "router", "--listen",
         f"tcp/127.0.0.1:{port}"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        result = _finish(th, box)
    finally:
        router.terminate()
        router.wait(10)
    report = result.report
    assert report is not None, result.error
    played = report["replayer"]["ticks"]  # the run went on to its end ...
    assert played == int(RUN_S * 12), report["replayer"]
    link = [o for o in report["outages"] if o["service"] == "router link"]
    assert len(link) == 1 and link[0]["end_s"] is not None, report["outages"]
    # ... and every tick is either scored or counted as missed during the outage
    assert report["queries"] + link[0]["ticks_missed"] >= played - 2, report["outages"]
    assert all(o["end_s"] is not None for o in report["outages"]), "everyone came back"
    assert report["outcome"]["status"] == "partial"
    assert any("gone" in r for r in report["outcome"]["reasons"])


def test_a_killed_compensator_is_marked_and_the_run_is_partial(world: Path,
                                                              tmp_path: Path) -> None:
    th, box, _ = start_bench(world, tmp_path, "comp")
    pids = _playing(tmp_path, "comp")
    os.kill(pids["compensator-kalman"], signal.SIGKILL)
    result = _finish(th, box)
    report = result.report
    assert report is not None, result.error
    entry = report["methods"]["kalman"]
    # after its death its last answer serves every query, stale
    # (docs/architecture.md#7-what-is-scored)
    assert "never back" in entry["marked"] and entry["stale"] > report["methods"]["zero-hold"][
        "stale"]
    assert "marked" not in report["methods"]["zero-hold"]
    # the ticks after its death are counted as never answered, not as answered late
    assert entry["missing"] > 0.5 * report["queries"] and report["methods"]["zero-hold"][
        "missing"] == 0
    assert report["outcome"]["status"] == "partial"
    assert result.exit_codes["scorer"] == 3
    md = (result.run_dir / "report.md").read_text()
    assert "kalman (**gone at" in md and "never back" in md and " late)" in md


def test_a_stopped_detector_is_an_outage(world: Path, tmp_path: Path) -> None:
    th, box, _ = start_bench(world, tmp_path, "stall")
    pids = _playing(tmp_path, "stall")
    os.kill(pids["detector"], signal.SIGSTOP)
    time.sleep(5.0)
    os.kill(pids["detector"], signal.SIGCONT)
    result = _finish(th, box)
    report = result.report
    assert report is not None, result.error
    mine = [o for o in report["outages"] if o["service"] == "detector-0"]
    assert mine, report["outages"]
    assert max(o["duration_s"] or 0 for o in mine) >= 3.0
    assert report["outcome"]["status"] == "partial"


UPSTREAM_S = float(SETTINGS["LASP_UPSTREAM_TIMEOUT"].default)  # 5 s
ENDING = re.compile(r"the replayer has been gone (\d+\.\d) s without its end of stream: ending")


def test_without_the_replayer_every_service_ends_by_itself(world: Path, tmp_path: Path) -> None:
    th, box, _ = start_bench(world, tmp_path, "norep")
    pids = _playing(tmp_path, "norep")
    os.kill(pids["replayer"], signal.SIGKILL)
    others = {k: v for k, v in pids.items() if k not in ("replayer", "router", "inputs")}

    def all_gone() -> bool:
        return all(not _running(p) for p in others.values())

    # a hang guard only: how soon each one ended is read from its own log below
    assert wait_for(all_gone, 120), {k: _running(p) for k, p in others.items()}
    result = _finish(th, box)
    # each ended by itself, for that reason, once the upstream timeout had run out: the
    # node's own clock says how long after the token went (its loop looks every 0.2 s)
    for name in others:
        text = (result.run_dir / "logs" / f"{name}.log").read_text()
        gone = [float(s) for s in ENDING.findall(text)]
        assert gone, (name, text[-1500:])
        assert UPSTREAM_S <= gone[0] < UPSTREAM_S + 5.0, (name, gone)
    report = result.report
    assert report is not None, result.error
    assert report["outcome"]["status"] == "partial"
    assert any("replayer" in r for r in report["outcome"]["reasons"])
    assert result.exit_codes["scorer"] == 3


def _running(pid: int) -> bool:
    """Alive and not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"
    except (OSError, IndexError):
        return False


def test_a_killed_scorers_log_with_garbage_appended_still_scores(world: Path,
                                                                 tmp_path: Path) -> None:
    th, box, _ = start_bench(world, tmp_path, "scorer")
    pids = _playing(tmp_path, "scorer")
    time.sleep(2.0)
    os.kill(pids["scorer"], signal.SIGKILL)
    result = _finish(th, box)
    assert result.report is None  # the scorer never wrote one ...
    log = result.run_dir / "run.log"
    valid = log.stat().st_size
    with open(log, "ab") as f:  # ... and something else wrote garbage after its last record
        f.write(os.urandom(3000))
    res = subprocess.run([sys.executable, "-m", "lasp.cli", "score", "--log", str(log)],
                         capture_output=True, text=True, timeout=300)
    report = json.loads((result.run_dir / "report.json").read_text())
    assert report["queries"] > 24, res.stderr  # ~4 s of 12 Hz ticks were recorded
    assert report["log"]["torn_tail_bytes"] + report["log"]["skipped_bytes"] >= 3000
    assert report["methods"] and report["workers"]
    assert "skipped" in res.stderr or report["log"]["torn_tail_bytes"] >= 3000
    assert report["outcome"]["status"] == "partial"  # no end of stream reached the log
    assert valid > 0


def test_a_launcher_killed_with_sigkill_leaves_no_service_running(world: Path,
                                                                  tmp_path: Path) -> None:
    """SIGKILL cannot be caught, so the launcher cannot stop its services: each dies with
    it by itself (the kernel's parent-death signal, lasp/launch/orphans.py), and so does
    what they started (the detector's compute child, in the detector's process group)."""
    runs = tmp_path / "runs"
    proc = bench_command(world, runs, "orphans")
    pids = pids_when_playing(proc, runs / "orphans")
    assert left_running(pids).keys() >= {"router", "scorer", "detector", "replayer"}
    proc.kill()
    proc.communicate(timeout=30)
    try:
        assert wait_for(lambda: not left_running(pids), 30), left_running(pids)
    finally:
        for group in pids.values():  # what a failure left behind, stopped by its group
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(group, signal.SIGKILL)
    # each ended by the signal (the router would never end by itself), the scorer after
    # writing the report of what it had recorded
    logs = runs / "orphans" / "logs"
    for name in set(pids) - {"inputs"}:  # the one-shot had finished
        assert "signal 15: stopping" in (logs / f"{name}.log").read_text(), name
    assert (runs / "orphans" / "report.json").is_file()
