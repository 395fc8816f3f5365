"""docker-compose.yml read by `lasp bench`: interpolation and the local process plan."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from lasp.launch.compose import REPO, ComposeError, interpolate, load_compose, local_plan


def test_interpolation_follows_compose_rules() -> None:
    env = {"A": "1", "EMPTY": ""}
    assert interpolate("${A}-$A-${B:-x}-${B-y}-${EMPTY:-d}-${EMPTY-e}-$$A", env) == "1-1-x-y-d--$A"
    with pytest.raises(ComposeError, match="B is required: give B"):
        interpolate("${B:?give B}", env)


def test_the_repo_topology_as_local_processes(tmp_path: Path) -> None:
    env = {
        "LASP_DATA_HOST": str(tmp_path / "world"),
        "LASP_RUNS_HOST": str(tmp_path / "runs"),
        "LASP_ROUTER_PORT": "7999",
        "LASP_CPUS": "0.5",
        "LASP_RUN": "r1",
    }
    doc = load_compose(REPO / "docker-compose.yml", env)
    plan = {s.name: s for s in local_plan(doc, REPO)}
    order = list(plan)
    assert "prometheus" not in plan and "grafana" not in plan  # labelled lasp.bench: skip
    assert order[0] == "router" and order[-1] == "replayer"
    assert order.index("inputs") < order.index("detector") and plan["inputs"].one_shot
    det = plan["detector"]
    assert det.env["LASP_CPUS"] == "0.5"  # the container's quota becomes the worker's own
    assert det.env["LASP_ZENOH_CONNECT"] == "tcp/127.0.0.1:7999"
    assert det.env["LASP_DATA"] == str((tmp_path / "world").resolve())
    assert det.argv[:3] == [sys.executable, "-m", "lasp.cli"]
    assert str((tmp_path / "runs").resolve() / "inputs" / "noisy_gt.json") in det.argv
    # the default detector is the LASP model, its checkpoint the shipped one of the repo
    assert det.argv[det.argv.index("--detector") + 1] == "lasp"
    shipped = REPO / "deploy" / "models" / "lasp_small.pt"
    assert det.argv[det.argv.index("--checkpoint") + 1] == str(shipped.resolve())
    scorer = plan["scorer"]
    assert str((tmp_path / "runs").resolve() / "r1") in scorer.argv
    ports = [s.metrics_port for s in plan.values() if s.metrics_port]
    assert len(ports) == len(set(ports)) >= 7  # every service exports metrics, on its own port
    # a local run binds loopback only: the router's endpoint and every metrics port
    assert "tcp/127.0.0.1:7999" in plan["router"].argv
    assert not any("0.0.0.0" in a for s in plan.values() for a in s.argv)
    assert {s.env["LASP_METRICS_ADDR"] for s in plan.values()} == {"127.0.0.1"}


def test_broken_compose_files_are_named(tmp_path: Path) -> None:
    bad = tmp_path / "c.yml"
    bad.write_text("services: [")
    with pytest.raises(ComposeError, match=r"c\.yml: not valid YAML"):
        load_compose(bad, {})
    bad.write_text("version: '3'\n")
    with pytest.raises(ComposeError, match="no services"):
        load_compose(bad, {})
    bad.write_text("services:\n  a:\n    image: x\n")
    with pytest.raises(ComposeError, match="service a has no command"):
        local_plan(load_compose(bad, {}), tmp_path)


def test_a_user_results_file_is_read_never_overwritten(tmp_path: Path) -> None:
    mine = str(tmp_path / "my_detector_results.json")
    env = {
        "LASP_DATA_HOST": str(tmp_path / "w"),
        "LASP_RUNS_HOST": str(tmp_path / "runs"),
        "LASP_RESULTS": mine,
    }
    plan = {s.name: s for s in local_plan(load_compose(REPO / "docker-compose.yml", env), REPO)}
    assert mine in plan["detector"].argv
    assert mine not in plan["inputs"].argv  # the stand-in writes only its own file
    assert str((tmp_path / "runs").resolve() / "inputs" / "noisy_gt.json") in plan["inputs"].argv


@pytest.mark.parametrize(("share", "period", "quota", "local"), [
    ("0.5", 10_000, 5_000, "0.5"),
    ("2", 10_000, 20_000, "2"),
    ("0.05", 20_000, 1_000, "0.05"),  # a 1 ms quota needs a longer period
    ("unlimited", 10_000, -1, "0"),
])
def test_the_cpu_share_becomes_a_short_period_quota(
    tmp_path: Path, share: str, period: int, quota: int, local: str
) -> None:
    env = {"LASP_DATA_HOST": str(tmp_path), "LASP_RUNS_HOST": str(tmp_path), "LASP_CPUS": share}
    doc = load_compose(REPO / "docker-compose.yml", env)
    det = doc["services"]["detector"]
    assert (int(det["cpu_period"]), int(det["cpu_quota"])) == (period, quota)
    plan = {s.name: s for s in local_plan(doc, REPO)}
    assert plan["detector"].env["LASP_CPUS"] == local
    assert "LASP_CFS_PERIOD_US" not in plan["detector"].env  # the worker's own setting


def test_the_override_file_gives_the_container_that_share(tmp_path: Path) -> None:
    """`lasp compose cpus 0.5`: docker compose merges the override file by itself."""
    res = subprocess.run([sys.executable, "-m", "lasp.cli", "compose", "cpus", "0.5",
                          "--out", str(tmp_path / "override.yml")],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    over = yaml.safe_load((tmp_path / "override.yml").read_text())["services"]["detector"]
    assert (over["cpu_period"], over["cpu_quota"]) == (10_000, 5_000)
    assert over["environment"]["LASP_CPUS"] == "0.5"
    bad = subprocess.run([sys.executable, "-m", "lasp.cli", "compose", "cpus", "-2",
                          "--out", str(tmp_path / "bad.yml")],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "the CPU share must be > 0" in bad.stderr
    assert not (tmp_path / "bad.yml").exists()
    with pytest.raises(ComposeError, match="detector: LASP_CPUS=-2"):
        load_compose(REPO / "docker-compose.yml", {"LASP_CPUS": "-2"})
