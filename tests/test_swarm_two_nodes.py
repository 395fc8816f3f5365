"""Two swarm nodes on one machine: the stack across a link that tc rate-limits.

The engine .ci/run started is the manager; a second `dockerd` in a network namespace of its
own (lasp/engines/netns_engine.py: its own data root, exec root, socket and cgroup
parent, one veth pair to this host) joins as a worker labelled lasp.role=edge and gets the
image `deploy/container/build.sh` made (`docker save | docker load`). `lasp swarm up
--routers per-host` places the detector, `inputs` and the edge's own Zenoh router on the
worker, everything else on the manager, so frames and detections cross the veth between the
two routers, over the overlay network (VXLAN). The link is limited to RATE_MBIT with tbf
before the run: the report must be complete, and each frame must reach the detector at
least half its time on the wire later than it left (the bytes the manager's end sent, per
frame, at that rate). Skipped, with the reason, where no engine answers or the kernel does
not allow namespaces, veth pairs, tbf or VXLAN, or dockerd does not start in the namespace.
Everything is undone at the end, also on failure: the stack removed, the worker gone from
the swarm, its engine stopped, the namespace, the veth and the engine's files deleted.
"""

from __future__ import annotations

import json
import re
import subprocess
import tempfile
import uuid
from pathlib import Path

import pytest
from helpers.docker_engine import require_engine
from helpers.reports import compensator_rows
from helpers.swarm import lasp_cli, service_logs, stack_env
from helpers.world import make_world

from lasp.engines import stack as st
from lasp.engines.netns_engine import EngineError, TwoNodeSwarm, engine_unavailable
from lasp.launch.netns import LinkShape

IMAGE = "lasp-stream:latest"
SERVICES = ["router", "inputs", "scorer", "detector", "compensator-zero-hold",
            "compensator-constant-velocity", "compensator-kalman-held", "compensator-kalman",
            "compensator-trajectory",
            "replayer"]
ON_WORKER = {"router-edge", "inputs", "detector"}
# 160x90 cameras: a 6-camera frame is ~28 KB, ~28 ms at 8 Mbit/s, a third of the link at
# 12 frames a second (it keeps up: no queue builds across the run)
RATE_MBIT = 8.0
DEADLINE_S = 400.0

pytestmark = [pytest.mark.slow, pytest.mark.timeout(int(DEADLINE_S) + 400)]


def _sent_bytes(tc_show: str) -> int:
    m = re.search(r"Sent (\d+) bytes", tc_show)
    return int(m.group(1)) if m else 0


def _nodes_of(stack: str, service: str) -> set[str]:
    """The node IDs the service's tasks were given."""
    tasks = st.docker("service", "ps", "-q", "--no-trunc", f"{stack}_{service}").split()
    return {st.docker("inspect", "--format", "{{.NodeID}}", t).strip() for t in tasks}


def test_the_stack_runs_across_two_nodes_and_the_link_shows_in_the_report(
        tmp_path: Path) -> None:
    require_engine()
    reason = engine_unavailable()
    if reason:
        pytest.skip(f"no second node on this machine: {reason}")
    assert st.docker("image", "ls", "-q", IMAGE).strip(), \
        f"no {IMAGE}: deploy/container/build.sh makes it (.ci/run does, before the tests)"
    world = make_world(tmp_path / "world", scenes=2, duration=6.0, width=160, height=90,
                       split_val=0.5)
    run, stack = "two-nodes", f"lasp-2n-{uuid.uuid4().hex[:8]}"
    env = stack_env(tmp_path, world, run)
    where = ["--stack", stack, "--dir", str(tmp_path / "swarm")]
    root = Path(tempfile.mkdtemp(prefix="lasp-node-"))  # short: the engine's socket is in it
    two = TwoNodeSwarm(root, [IMAGE], labels=[f"{st.EDGE_LABEL}={st.EDGE}"])
    try:
        two.up()
    except EngineError as exc:
        pytest.skip(f"no second node on this machine: {exc}")
    try:
        print(f"worker {two.engine.node_id} joined; {IMAGE} loaded in {two.load_s:.0f} s")
        two.link.shape(LinkShape(rate_mbit=RATE_MBIT))
        up = lasp_cli("swarm", "up", *where, "--services", ",".join(SERVICES),
                      "--routers", "per-host", env=env, timeout=300)
        assert up.returncode == 0, up.stderr + up.stdout
        rep = lasp_cli("swarm", "report", *where, "--timeout", str(DEADLINE_S), env=env,
                       timeout=DEADLINE_S + 60)
        logs = "" if rep.returncode == 0 else service_logs(stack, [*SERVICES, "router-edge"])
        assert rep.returncode == 0, f"{rep.stderr}{rep.stdout}\n{logs}"
        worker_node = two.engine.node_id
        placed = {name: _nodes_of(stack, name) for name in [*SERVICES, "router-edge"]}
        for name, nodes in placed.items():
            assert (nodes == {worker_node}) == (name in ON_WORKER), (name, nodes, worker_node)
        qdiscs = two.link.qdiscs()
    finally:
        try:
            down = lasp_cli("swarm", "down", "--stack", stack, env=env, timeout=300)
        finally:
            two.down()
    assert down.returncode == 0, down.stderr
    assert not root.exists()
    assert two.link.ns not in subprocess.run(["ip", "netns", "list"], capture_output=True,
                                             text=True).stdout

    report = json.loads((Path(env["LASP_RUNS_HOST"]) / run / "report.json").read_text())
    assert report["outcome"]["status"] == "complete", report["outcome"]
    assert all(e["answered"] > 0 for e in compensator_rows(report["methods"]).values())
    w = report["workers"]["detector-0"]
    assert w["frames_processed"] > 0, w
    assert "rate 8Mbit" in qdiscs["host"], qdiscs
    per_frame = _sent_bytes(qdiscs["host"]) / w["frames_published"]
    wire_ms = per_frame * 8 / (RATE_MBIT * 1e6) * 1e3
    print(f"\ntwo nodes, {RATE_MBIT:g} Mbit/s: {per_frame / 1e3:.0f} KB/frame sent to the "
          f"worker ({wire_ms:.0f} ms on the wire); frame transport p50 "
          f"{w['frame_transport_ms']['p50']:.1f} ms, p95 {w['frame_transport_ms']['p95']:.1f};"
          f" detection transport p50 {w['detection_transport_ms']['p50']:.1f} ms")
    assert per_frame > 15_000, qdiscs  # the frames crossed the link
    assert w["frame_transport_ms"]["p50"] > 0.5 * wire_ms, (w["frame_transport_ms"], wire_ms)
