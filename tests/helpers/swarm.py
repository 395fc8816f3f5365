"""A single-node Docker Swarm for the tests that deploy the stack (tests/test_swarm.py,
tests/test_swarm_faults.py): the swarm made and left, the stack's environment, `lasp` run
as a command, and what the services said when a run went wrong."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from helpers.zenoh import free_port
from lasp.engines import stack as st
from lasp.launch.compose import REPO


def lasp_cli(*args: str, env: dict, timeout: float) -> subprocess.CompletedProcess:
    """`lasp ARGS` run to its end in the repository, its output captured."""
    return subprocess.run([sys.executable, "-m", "lasp.cli", *args], env=env, cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def edge_nodes() -> list[str]:
    """The nodes labelled for the detector (lasp.role=edge)."""
    return [n for n in st.docker("node", "ls", "-q").split()
            if (json.loads(st.docker("node", "inspect", "--format", "{{json .Spec.Labels}}", n)
                           or "null") or {}).get(st.EDGE_LABEL) == st.EDGE]


@contextmanager
def single_node_swarm() -> Iterator[None]:
    """The engine as a swarm manager for the block: a swarm made here (`docker swarm init
    --advertise-addr 127.0.0.1`) is left at the end; one found is left as it was, less
    the edge label if `lasp swarm` added it."""
    state, manager = st.swarm_state()
    created = state == "inactive"
    if created:
        st.docker("swarm", "init", "--advertise-addr", "127.0.0.1")
    else:
        assert state == "active" and manager, f"engine in swarm state {state}, not a manager"
    had_label = True  # until known: a label found is never removed
    try:
        had_label = bool(edge_nodes())
        yield
    finally:
        if created:
            st.docker("swarm", "leave", "--force", check=False)
        elif not had_label:
            for node in edge_nodes():
                st.docker("node", "update", "--label-rm", st.EDGE_LABEL, node, check=False)


def stack_env(tmp: Path, world: Path, run: str, **more: str) -> dict[str, str]:
    """The compose variables of a stack run of the replay detector on `world`, its runs and
    (empty: replay loads no checkpoint) models folders under `tmp`, ports of its own."""
    runs, models = tmp / "runs", tmp / "models"
    runs.mkdir(exist_ok=True)
    models.mkdir(exist_ok=True)
    return os.environ | {
        "LASP_RUN": run, "LASP_DETECTOR": "replay", "LASP_CPUS": "1.0",
        "LASP_DATA_HOST": str(world), "LASP_RUNS_HOST": str(runs),
        "LASP_MODELS_HOST": str(models), "LASP_UID": str(os.getuid()),
        "LASP_GID": str(os.getgid()), "LASP_ROUTER_PORT": str(free_port()),
        "LASP_PROMETHEUS_PORT": str(free_port()), **more,
    }


def service_logs(stack: str, services: list[str]) -> str:
    """The last lines each service logged and its latest task states (for a failure)."""
    out = []
    for name in services:
        res = subprocess.run(["docker", "service", "logs", "--no-task-ids", "--tail", "12",
                              f"{stack}_{name}"], capture_output=True, text=True, timeout=60)
        states = st.task_states(f"{stack}_{name}")[:3]
        out.append(f"--- {name} {states} ---\n{(res.stdout + res.stderr)[-1500:]}")
    return "\n".join(out)
