"""The whole topology on the simulated clock (docs/architecture.md#6-time): real processes
over real Zenoh in lockstep virtual time, reproducible to the byte; a node that dies
does not hang the barrier."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from helpers.bench_run import failures, run_pids, start_bench
from helpers.world import make_world
from helpers.zenoh import wait_for

from lasp.launch.launcher import BenchResult
from lasp.shared.profiles import load_profile
from lasp.shared.scoring.report import format_table

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two 6-second scenes; the val one (6 s, 72 sweeps) is played."""
    return make_world(tmp_path_factory.mktemp("sim-world"), scenes=2, duration=6.0, width=160,
                      height=90, split_val=0.5)


def _sim_run(world: Path, tmp: Path, run: str, **env: str) -> BenchResult:
    th, box, _ = start_bench(world, tmp, run, LASP_CLOCK="sim", **env)
    th.join(240)
    assert not th.is_alive(), "the simulated run did not end"
    return box["result"]


def test_two_simulated_runs_give_byte_identical_method_tables(world: Path, tmp_path: Path
                                                              ) -> None:
    """The stand-in detector at the Orin profile, twice: the same method table to the byte.
    Its latencies are the profile's seeded draws exactly (what the wall clock pads to), and
    every answer reaches the scorer at its tick's virtual time."""
    a, b = (_sim_run(world, tmp_path, run) for run in ("sim-a", "sim-b"))
    for result in (a, b):
        assert result.report is not None and not result.problems(), failures(result)
        assert all(code == 0 for code in result.exit_codes.values()), failures(result)
    ra, rb = a.report, b.report
    assert json.dumps(ra["methods"], sort_keys=True) == json.dumps(rb["methods"], sort_keys=True)
    assert format_table(ra) == format_table(rb)
    assert ra["clock"] == rb["clock"]
    clock = ra["clock"]
    assert {k: clock[k] for k in ("mode", "latency", "seed", "members", "dropped")} == {
        "mode": "sim", "latency": "profile", "seed": 0, "members": 7, "dropped": 0}
    assert "**Clock:** simulated" in (a.run_dir / "report.md").read_text()
    # the detector's latency per frame: the seeded draws of the profile, in order
    w = ra["workers"]["detector-0"]
    n = w["frames_processed"]
    assert 5 <= n < w["frames_published"]  # busy ~0.55 s per frame: most frames dropped
    rng = np.random.default_rng(0)
    orin = load_profile("orin")
    draws_ms = np.array([int(orin.sample_ms(rng) * 1e3) for _ in range(n)]) / 1e3
    assert w["processing_ms"]["max"] == pytest.approx(draws_ms.max(), abs=1e-6)
    assert w["processing_ms"]["mean"] == pytest.approx(draws_ms.mean(), abs=1e-6)
    for method, e in ra["methods"].items():
        assert e["answered"] == ra["queries"] and e["late"] == 0, (method, e)
    zh = ra["methods"]["zero-hold"]
    assert zh["online"]["mAP"] < zh["offline"]["mAP"]  # latency costs accuracy


def test_a_node_killed_in_a_simulated_run_leaves_a_partial_outcome_and_no_hang(
        world: Path, tmp_path: Path) -> None:
    """SIGKILL the detector after its first results: its token vanishes, the replayer drops
    it at once (the per-round timeout is ten minutes here, so only that can end the
    round), the rest plays on, and the run ends partial with the scorer's exit code 3."""
    th, box, _ = start_bench(world, tmp_path, "sim-kill", LASP_CLOCK="sim",
                             LASP_SIM_TIMEOUT="600")
    runlog = tmp_path / "runs" / "sim-kill" / "run.log"

    def detections_logged() -> int:  # the scorer's run log holds each record's key
        return runlog.read_bytes().count(b"/detections/detector-0") if runlog.is_file() else 0

    assert wait_for(lambda: detections_logged() >= 2, 120, 0.01)  # mid-run: results came
    t_kill = time.monotonic()
    os.kill(run_pids(tmp_path, "sim-kill")["detector"], signal.SIGKILL)
    th.join(120)
    assert not th.is_alive(), "the simulated run hung after a member died"
    assert time.monotonic() - t_kill < 90
    result: BenchResult = box["result"]
    report = result.report
    assert report is not None, failures(result)
    assert result.exit_codes["detector"] == -signal.SIGKILL
    assert result.exit_codes["scorer"] == 3 and report["outcome"]["status"] == "partial"
    assert result.problems()
    reasons = " | ".join(report["outcome"]["reasons"])
    assert "detector-0 gone" in reasons, reasons
    assert "the simulated clock's barrier dropped detector-0" in reasons, reasons
    assert report["clock"]["dropped"] == 1
    for method, e in report["methods"].items():  # the compensators answered every tick
        assert e["answered"] == report["queries"], (method, e)
