"""Values checked up front (issue 12): a bad value is one line and exit 2 before anything
starts; a results file is read and its coverage of the played samples reported; a
corrupt image is named by file and frame time."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpers.world import make_world
from helpers.zenoh import free_port

from lasp.launch.compose import REPO, load_compose, local_plan
from lasp.launch.preflight import PreflightError, preflight
from lasp.shared import settings
from lasp.shared.data.errors import DatasetError
from lasp.shared.data.playback import encode_sweep, result_key
from lasp.shared.data.reader import Dataset


def _lasp(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lasp.cli", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def test_range_checks() -> None:
    assert settings.cpu_share("unlimited") == 0.0 == settings.cpu_share("0")
    assert settings.cpu_share("0.5") == 0.5
    assert settings.playback_rate("2") == 2.0
    assert settings.grace_ms("0") == 0.0
    assert settings.latency_profile("none") == "none"
    assert settings.latency_profile("orin") == "orin"
    for check, bad in [(settings.cpu_share, "-1"), (settings.cpu_share, "lots"),
                       (settings.cpu_share, "nan"), (settings.playback_rate, "0"),
                       (settings.playback_rate, "11"), (settings.playback_rate, "-2"),
                       (settings.grace_ms, "-5"), (settings.grace_ms, "inf"),
                       (settings.seconds, "0"), (settings.latency_profile, "nosuch")]:
        with pytest.raises(ValueError):
            check(bad)


@pytest.mark.parametrize(("args", "message"), [
    (["--cpus", "-1"], "argument --cpus: the CPU share must be > 0"),
    (["--grace-ms", "-5"], "argument --grace-ms: the grace must be >= 0 ms"),
    (["--rate", "0"], "argument --rate: the playback rate must be > 0 and <= 10"),
    (["--rate", "100"], "argument --rate: the playback rate must be > 0 and <= 10"),
    (["--profile", "nosuch"], "argument --profile: "),
    (["--timeout", "-3"], "argument --timeout: the duration must be > 0 s"),
])
def test_lasp_bench_refuses_bad_values_in_one_line(synth_root: Path, tmp_path: Path,
                                                    args: list[str], message: str) -> None:
    res = _lasp("bench", "--data", str(synth_root), "--runs", str(tmp_path), "--run", "x", *args)
    assert res.returncode == 2, res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert message in last, res.stderr
    assert not (tmp_path / "x").exists()  # nothing started


@pytest.mark.parametrize(("env", "message"), [
    ("LASP_RATE=0", "--rate 0: the playback rate must be > 0"),  # detector or replayer
    ("LASP_GRACE_MS=-1", "scorer: --grace-ms -1: the grace must be >= 0 ms"),
    ("LASP_PROFILE=nosuch", "detector: --profile nosuch: "),
    ("LASP_CPUS=-2", "detector: LASP_CPUS=-2: the CPU share must be > 0"),
])
def test_values_from_the_topology_are_checked_before_anything_starts(
    synth_root: Path, tmp_path: Path, env: str, message: str
) -> None:
    res = _lasp("bench", "--data", str(synth_root), "--runs", str(tmp_path), "--run", "x",
                "--detector", "replay", "--env", env)
    assert res.returncode == 2, res.stdout + res.stderr
    assert res.stderr.strip().splitlines()[-1] == f"error: {message}" or message in res.stderr
    assert not (tmp_path / "x" / "pids.json").exists()  # no service was started


def test_services_refuse_bad_values_at_parse() -> None:
    res = _lasp("serve", "replayer", "--rate", "-1")
    assert res.returncode == 2 and "the playback rate must be > 0" in res.stderr


def _plan(world: Path, runs: Path, **env: str) -> list:
    variables = {"LASP_DATA_HOST": str(world), "LASP_RUNS_HOST": str(runs),
                 "LASP_ROUTER_PORT": str(free_port()), "LASP_DETECTOR": "replay", **env}
    return local_plan(load_compose(REPO / "docker-compose.yml", variables), REPO)


def _half_results(world: Path, out: Path) -> tuple[Path, int, int]:
    """A results file for the world with every other played sample left out."""
    full = out.parent / "full.json"
    res = _lasp("results", "noisy-gt", "--data", str(world), "--out", str(full))
    assert res.returncode == 0, res.stderr
    doc = json.loads(full.read_text())
    ds = Dataset(world, split="val")
    played = [result_key(f) for s in ds.scenes for f in s.frames]
    dropped = set(played[::2])
    doc["results"] = {k: v for k, v in doc["results"].items() if k not in dropped}
    out.write_text(json.dumps(doc))
    return out, len(played), len(dropped)


def test_results_coverage_is_counted_and_recorded(synth_root: Path, tmp_path: Path) -> None:
    half, played, dropped = _half_results(synth_root, tmp_path / "half.json")
    notes = preflight(_plan(synth_root, tmp_path, LASP_RESULTS=str(half)), tmp_path)
    assert notes == [f"{half} has no results for {dropped} of the {played} played samples "
                     "(they are scored as empty detections)"]
    rec = json.loads((tmp_path / "preflight.json").read_text())
    assert rec["played_samples"] == played and rec["missing_samples"] == dropped
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(PreflightError, match=r"detector: --results: .*bad\.json: not valid JSON"):
        preflight(_plan(synth_root, tmp_path, LASP_RESULTS=str(bad)), tmp_path)
    # the stand-in's own file (written by the one-shot `inputs`) is not read before it exists
    assert preflight(_plan(synth_root, tmp_path), tmp_path) == []


def _corrupt(world: Path, out: Path, how: bytes) -> tuple[Path, Path]:
    """A copy of the world with one camera image of a val-scene sweep halfway replaced."""
    shutil.copytree(world, out)
    ds = Dataset(out, split="val")
    frames = ds.scenes[0].frames
    view = frames[len(frames) // 2].cameras[2]
    view.path.write_bytes(how)
    return out, view.path


def test_a_corrupt_image_is_named_with_its_frame_time(synth_root: Path, tmp_path: Path) -> None:
    for how in (b"", b"GIF89a not a jpeg"):
        world, path = _corrupt(synth_root, tmp_path / f"w{len(how)}", how)
        scene = Dataset(world, split="val").scenes[0]
        frame = next(f for f in scene.frames if any(c.path == path for c in f.cameras))
        with pytest.raises(DatasetError) as err:
            encode_sweep("r", scene, frame, 1, last=False)
        msg = str(err.value)
        assert msg.startswith(f"{path}: bad image ({len(how)} bytes")
        assert f"frame {frame.index} of {scene.name} at t={frame.timestamp} us" in msg
        assert "\n" not in msg


@pytest.mark.slow
def test_a_run_with_a_corrupt_image_and_a_half_results_file_says_so(tmp_path: Path) -> None:
    world = make_world(tmp_path / "world", scenes=2, duration=4.0, width=160, height=90,
                       split_val=0.5)
    half, played, dropped = _half_results(world, tmp_path / "half.json")
    world, path = _corrupt(world, tmp_path / "bad-world", b"")
    res = _lasp("bench", "--data", str(world), "--runs", str(tmp_path / "runs"), "--run", "c",
                "--detector", "replay", "--profile", "none", "--timeout", "150",
                "--env", f"LASP_RESULTS={half}", "--env", f"LASP_ROUTER_PORT={free_port()}",
                timeout=200)
    out = res.stdout + res.stderr
    assert res.returncode == 1, out
    assert f"has no results for {dropped} of the {played} played samples" in out
    assert "replayer exited with code 2: " in out and f"{path}: bad image (0 bytes" in out
    assert "Traceback" not in (tmp_path / "runs" / "c" / "logs" / "replayer.log").read_text()
    assert "online mAP" not in res.stdout  # no table for a run that went wrong
    report = json.loads((tmp_path / "runs" / "c" / "report.json").read_text())
    assert report.get("outcome", {}).get("status", "partial") != "complete"
