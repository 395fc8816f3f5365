"""docker-compose.yml for real: `docker-compose up` of the topology in containers.

The images come from deploy/container/build.sh (the project image, lasp-stream:latest, and the
compose file's Prometheus image, both made without a registry). A small generated world is
played through router, inputs, scorer, the detector (under its container's CFS quota), the
compensators (one per registered method) and the replayer, with Prometheus scraping them;
Grafana is left out (no package source has it). Skipped, with the reason, only when no
Docker engine answers (`docker info` fails).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import uuid
from pathlib import Path

import pytest
from helpers.docker_engine import require_engine
from helpers.prometheus import prom_query, wait_until_scraped
from helpers.reports import compensator_rows
from helpers.world import make_world
from helpers.zenoh import free_port

from lasp.launch.compose import REPO
from lasp.shared.compensation.registry import METHODS as REGISTERED
from lasp.shared.contract import compensator_name

COMPOSE = REPO / "docker-compose.yml"
METHODS = set(REGISTERED)  # the compose file starts one compensator per registered method
SERVICES = ["router", "inputs", "scorer", "detector",
            *(compensator_name(m) for m in REGISTERED), "replayer", "prometheus"]
SCRAPED = [s for s in SERVICES if s not in ("inputs", "prometheus")]  # a /metrics each
DEADLINE_S = 600.0  # for the whole run to be scored; it takes about a minute here

pytestmark = [pytest.mark.slow, pytest.mark.timeout(int(DEADLINE_S) + 300)]


def _compose_cmd() -> list[str]:
    """Compose v1 (docker-compose) or v2 (docker compose): the file works with both."""
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    return ["docker", "compose"]


def test_docker_compose_up_runs_the_topology_in_containers(tmp_path: Path) -> None:
    require_engine()
    world = make_world(tmp_path / "world", scenes=2, duration=6.0, width=160, height=90,
                       split_val=0.5)
    runs = tmp_path / "runs"
    models = tmp_path / "models"  # the replay detector loads no checkpoint
    runs.mkdir()
    models.mkdir()
    project = f"lasp-test-{uuid.uuid4().hex[:8]}"
    run = "container"
    prom_port = free_port()
    env = os.environ | {
        "LASP_RUN": run,
        "LASP_DETECTOR": "replay",  # the noisy-GT results the one-shot inputs service writes
        "LASP_CPUS": "1.0",
        "LASP_DATA_HOST": str(world),
        "LASP_RUNS_HOST": str(runs),
        "LASP_MODELS_HOST": str(models),
        "LASP_UID": str(os.getuid()),
        "LASP_GID": str(os.getgid()),
        "LASP_ROUTER_PORT": str(free_port()),
        "LASP_PROMETHEUS_PORT": str(prom_port),
        "COMPOSE_PROJECT_NAME": project,
    }
    compose = [*_compose_cmd(), "-p", project, "-f", str(COMPOSE)]

    def run_compose(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
        return subprocess.run([*compose, *args], env=env, cwd=REPO, capture_output=True,
                              text=True, timeout=timeout)

    def logs() -> str:
        res = run_compose("logs", "--no-color", "--tail", "15", timeout=120)
        return res.stdout[-6000:] + res.stderr[-2000:]

    try:
        up = run_compose("up", "-d", "--no-build", *SERVICES, timeout=DEADLINE_S)
        assert up.returncode == 0, f"compose up failed:\n{up.stderr[-3000:]}\n{logs()}"
        scorer = run_compose("ps", "-q", "scorer").stdout.strip()
        assert scorer, f"no scorer container:\n{logs()}"
        # `docker wait` returns the scorer's exit code once it has written the report
        waited = subprocess.run(["docker", "wait", scorer], capture_output=True, text=True,
                                timeout=DEADLINE_S)
        assert waited.returncode == 0, waited.stderr
        assert waited.stdout.strip() == "0", f"scorer exited {waited.stdout.strip()}:\n{logs()}"

        report_path = runs / run / "report.json"
        assert report_path.is_file(), f"no report:\n{logs()}"
        report = json.loads(report_path.read_text())
        assert (report.get("outcome") or {}).get("status") == "complete", report.get("outcome")
        assert set(compensator_rows(report["methods"])) == METHODS
        assert report["methods"]["oracle"]["analysis_only"]  # the headroom row, labelled
        for method, entry in compensator_rows(report["methods"]).items():
            assert entry["answered"] > 0, method
        worker = report["workers"]["detector-0"]
        assert worker["frames_processed"] > 0, worker
        assert worker["detector"] == "replay", worker
        # the container's own quota, 10 ms period, is the worker's throttle (not a duty cycle)
        assert worker["throttle"].startswith("cgroup-inherited:1 period 10 ms"), worker

        # Prometheus scraped every service (target label service=<name>) while it ran.
        assert wait_until_scraped(prom_port, SCRAPED) == {s: 1.0 for s in SCRAPED}
        series = prom_query(prom_port, 'count by (service) '
                                        '(last_over_time({__name__=~"lasp_.+"}[15m]))')
        exporting = {r["metric"].get("service") for r in series}
        assert {"scorer", "detector-0", "replayer"} <= exporting, exporting
    finally:
        down = run_compose("down", "-v", "--remove-orphans", timeout=300)
        assert down.returncode == 0, down.stderr[-2000:]
