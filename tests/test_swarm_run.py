"""`lasp swarm`'s engine side (lasp/engines/swarm_run.py) without a Docker engine: which
services a stack gets, and the fault run's refusals before it deploys anything (the runs
themselves: tests/test_swarm*.py, with an engine)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import yaml

from lasp.engines import stack as st
from lasp.engines import swarm_run as sr
from lasp.launch.compose import DEFAULT_COMPOSE, load_compose

ENV = {"LASP_DATA_HOST": "/tmp/lasp-data", "LASP_RUNS_HOST": "/tmp/lasp-runs"}


def test_the_stack_gets_the_files_services_less_those_left_out(
        monkeypatch: pytest.MonkeyPatch) -> None:
    for k, v in ENV.items():
        monkeypatch.setenv(k, v)
    every = list(load_compose(DEFAULT_COMPOSE, dict(os.environ))["services"])
    assert sr.chosen_services(DEFAULT_COMPOSE, None, "grafana,prometheus") == [
        n for n in every if n not in ("grafana", "prometheus")]
    assert sr.chosen_services(DEFAULT_COMPOSE, "router,,scorer", "scorer") == ["router"]


def test_a_fault_run_refuses_a_deployed_stack_and_a_folder_holding_a_run(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    runs = tmp_path / "runs"
    monkeypatch.setenv("LASP_RUNS_HOST", str(runs))
    monkeypatch.setenv("LASP_DATA_HOST", str(tmp_path / "data"))
    deployed = ["other"]
    monkeypatch.setattr(st, "docker", lambda *a, **k: "\n".join(deployed))
    out, run_dir = sr.prepare_faults(DEFAULT_COMPOSE, tmp_path / "state", "lasp-faults")
    assert out == tmp_path / "state" / "lasp-faults.yml" and out.is_file()
    assert run_dir.parent.is_dir() and run_dir.is_relative_to(runs)
    services = set(yaml.safe_load(out.read_text())["services"])
    assert "scorer" in services and "grafana" not in services  # monitoring plays no part
    deployed.append("lasp-faults")
    with pytest.raises(st.SwarmError, match="deployed already"):
        sr.prepare_faults(DEFAULT_COMPOSE, tmp_path / "state", "lasp-faults")
    deployed.pop()
    run_dir.mkdir()
    (run_dir / "run.log").write_bytes(b"")
    with pytest.raises(st.SwarmError, match="holds a run already"):
        sr.prepare_faults(DEFAULT_COMPOSE, tmp_path / "state", "lasp-faults")
