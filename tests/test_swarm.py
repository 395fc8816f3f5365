"""The topology on Docker Swarm for real: `lasp swarm up` (`docker stack deploy` of the stack
file generated from docker-compose.yml) on a single-node swarm.

The images are deploy/container/build.sh's (built once, by .ci/run, before the tests; shared
with tests/test_container.py, neither test builds). When the engine is not in a swarm, the
test makes one (`docker swarm init --advertise-addr 127.0.0.1`) and leaves it at the end; a
swarm it found is left as it was. A small generated world is played first by `lasp bench`
(local processes) and then by the stack (the replay detector under the engine's CPU limit,
the five compensators, Zenoh over TCP with its password from a Docker secret, Prometheus
scraping every service by name); the stack's report must be complete and score as the
bench run did. Skipped, with the reason, only when
no Docker engine answers (`docker info` fails), as tests/test_container.py is.
"""

from __future__ import annotations

import json
import time
import uuid
from pathlib import Path

import pytest
from helpers.bench_run import failures, start_bench
from helpers.docker_engine import require_engine
from helpers.prometheus import wait_until_scraped
from helpers.reports import compensator_rows
from helpers.swarm import edge_nodes, lasp_cli, service_logs, single_node_swarm, stack_env
from helpers.world import make_world

from lasp.engines import stack as st

METHODS = {"zero-hold", "constant-velocity", "kalman-held", "kalman", "trajectory"}
SERVICES = ["router", "inputs", "scorer", "detector", "compensator-zero-hold",
            "compensator-constant-velocity", "compensator-kalman-held", "compensator-kalman",
            "compensator-trajectory",
            "replayer", "prometheus"]
SCRAPED = [s for s in SERVICES if s not in ("inputs", "prometheus")]  # a /metrics each
DEADLINE_S = 600.0  # for the stack's run to be scored; it takes about a minute here
# The run-to-run spread: the detector processes 12 of the 72 frames, and which 12 depends on
# timing (TCP through the router under swarm, shared memory under bench). Measured here:
# three bench runs agreed to 0.001; two swarm runs against bench differed by up to 0.021 in
# online mAP/NDS and by 0.000 and 0.050 in offline mAP (another 12 frames: 0.499 vs 0.450).
ONLINE_TOL = 0.05
OFFLINE_TOL = 0.08

pytestmark = [pytest.mark.slow, pytest.mark.timeout(int(DEADLINE_S) + 600)]


def test_docker_stack_deploy_runs_the_topology_on_a_single_node_swarm(tmp_path: Path) -> None:
    require_engine()
    world = make_world(tmp_path / "world", scenes=2, duration=6.0, width=160, height=90,
                       split_val=0.5)

    # The reference: the same world through `lasp bench` (local processes).
    th, box, _ = start_bench(world, tmp_path / "bench", "bench")
    th.join(300)
    bench = box.get("result")
    assert bench is not None and bench.outcome == "complete", failures(bench) if bench else "hung"

    stack = f"lasp-test-{uuid.uuid4().hex[:8]}"
    run = "swarm"
    env = stack_env(tmp_path, world, run)
    runs, prom_port = Path(env["LASP_RUNS_HOST"]), int(env["LASP_PROMETHEUS_PORT"])
    where = ["--stack", stack, "--dir", str(tmp_path / "swarm")]
    with single_node_swarm():
        try:
            t0 = time.monotonic()
            up = lasp_cli("swarm", "up", *where, "--services", ",".join(SERVICES), env=env,
                          timeout=300)
            assert up.returncode == 0, up.stderr + up.stdout
            assert edge_nodes(), "lasp swarm up did not label the single node lasp.role=edge"
            _check_secrets(stack)
            _check_run(stack, where, env, runs / run, prom_port, bench.report, t0)
        finally:
            down = lasp_cli("swarm", "down", "--stack", stack, env=env, timeout=300)
            print(down.stdout.strip())
            assert down.returncode == 0, down.stderr


def _check_secrets(stack: str) -> None:
    """No Zenoh password in any service's environment; the sessions mount the secret."""
    for name in SERVICES:
        if name == "prometheus":  # no Zenoh session
            continue
        spec = json.loads(st.docker("service", "inspect", "--format",
                                    "{{json .Spec.TaskTemplate.ContainerSpec}}",
                                    f"{stack}_{name}"))
        assert not any(e.startswith("LASP_ZENOH_PASSWORD=") for e in spec.get("Env", []))
        assert st.PASSWORD_SECRET in {s["SecretName"].split("_", 1)[-1]
                                      for s in spec.get("Secrets") or []}, name
        assert spec.get("Init") is True, name


def _check_run(stack: str, where: list[str], env: dict, run_dir: Path, prom_port: int,
               ref_report: dict, t0: float) -> None:
    """The stack's report is complete, ran the detector under the engine's limit, was
    scraped by Prometheus and scores as the bench run did."""
    rep = lasp_cli("swarm", "report", *where, "--timeout", str(DEADLINE_S), env=env,
                   timeout=DEADLINE_S + 60)
    took = time.monotonic() - t0
    assert rep.returncode == 0, f"{rep.stderr}{rep.stdout}\n{service_logs(stack, SERVICES)}"
    assert "complete" in rep.stdout, rep.stdout
    report = json.loads((run_dir / "report.json").read_text())
    assert (report.get("outcome") or {}).get("status") == "complete", report.get("outcome")
    assert set(compensator_rows(report["methods"])) == METHODS
    assert report["methods"]["oracle"]["analysis_only"]
    for method, entry in compensator_rows(report["methods"]).items():
        assert entry["answered"] > 0, method
    worker = report["workers"]["detector-0"]
    assert worker["frames_processed"] > 0 and worker["detector"] == "replay", worker
    # stack deploy has no cpu_period: the engine's limit, at the kernel's 100 ms period,
    # is the one the detector runs under, and the report says so
    assert worker["throttle"].startswith("cgroup-inherited:1 period 100 ms"), worker

    # Prometheus scraped every service by its name (dnsrr) while it ran.
    assert wait_until_scraped(prom_port, SCRAPED) == {s: 1.0 for s in SCRAPED}

    # It scores as `lasp bench` does.
    ref = ref_report["methods"]
    for method in METHODS:
        got, want = report["methods"][method], ref[method]
        for key in ("mAP", "NDS"):
            assert abs(got["online"][key] - want["online"][key]) <= ONLINE_TOL, \
                (method, key, got["online"][key], want["online"][key])
        assert abs(got["offline"]["mAP"] - want["offline"]["mAP"]) <= OFFLINE_TOL, method
    online = {m: report["methods"][m]["online"]["mAP"] for m in METHODS}
    assert online["zero-hold"] < online["kalman"], online  # as under bench
    print(f"swarm run scored in {took:.0f} s; online mAP swarm/bench: " + ", ".join(
        f"{m} {report['methods'][m]['online']['mAP']:.3f}/{ref[m]['online']['mAP']:.3f}"
        for m in sorted(METHODS)))
