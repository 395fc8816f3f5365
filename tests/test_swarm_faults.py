"""Faults under the engine, measured (issue 22 part 4): `lasp swarm faults` on a real
single-node swarm (tests/helpers/swarm.py, the images .ci/run built once for
tests/test_container.py and tests/test_swarm.py).

One generated scene of 45 s at 96x54 (one deployment for all faults: each waits until its
service is back and the run has settled, so the report keeps their outages apart) plays
through the stack while the command kills the detector's task, freezes it, kills the
router's and cuts a compensator off the overlay network; the engine restarts what was
killed. The run must play to its end and be partial with every outage among its reasons,
each outage must have ended, and no detection that reached the scorer may be missing from
the report. The command exits 1 when any of that fails, and writes faults.json beside the
report, which this test reads again. Skipped, with the reason, only when no Docker engine
answers.
"""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import pytest
from helpers.docker_engine import require_engine
from helpers.swarm import lasp_cli, single_node_swarm, stack_env
from helpers.world import make_world

from lasp.engines import stack as st

SCENE_S = 45.0  # the faults take about 30 s of it here, recovery included
DEADLINE_S = 600.0

pytestmark = [pytest.mark.slow, pytest.mark.timeout(int(DEADLINE_S) + 300)]


def test_faults_under_the_engine_end_as_the_contract_says(tmp_path: Path) -> None:
    require_engine()
    world = make_world(tmp_path / "world", scenes=1, duration=SCENE_S, width=96, height=54,
                       split_val=0.0)  # its one scene is in the train split: play that one
    env = stack_env(tmp_path, world, "faults", LASP_SPLIT="train")
    stack = f"lasp-faults-{uuid.uuid4().hex[:8]}"
    with single_node_swarm():
        try:
            res = lasp_cli("swarm", "faults", "--stack", stack, "--dir", str(tmp_path / "swarm"),
                           "--timeout", str(DEADLINE_S), env=env, timeout=DEADLINE_S + 120)
            left = stack in st.docker("stack", "ls", "--format", "{{.Name}}").split()
        finally:  # the command removes its stack; this only catches one it left
            st.remove(stack)
    print(res.stdout)
    assert res.returncode == 0, f"{res.stdout}\n{res.stderr}"
    faults = json.loads((tmp_path / "runs" / "faults" / "faults.json").read_text())
    assert faults["violations"] == []
    rows = {r["fault"]: r for r in faults["rows"]}
    assert list(rows) == ["detector-kill", "detector-pause", "router-restart", "compensator-cut"]
    for key in ("detector-kill", "router-restart"):  # killed: the engine started a new task
        assert rows[key]["engine"].startswith("task restarted in"), rows[key]
    for key in ("detector-pause", "compensator-cut"):  # frozen, cut off: the same task
        assert rows[key]["engine"] == "task kept running", rows[key]
    expected = {"detector-kill": "detector-0", "detector-pause": "detector-0",
                "router-restart": "router link", "compensator-cut": "compensator-kalman"}
    for key, service in expected.items():
        gone = [o for o in rows[key]["outages"] if o["kind"] == "gone"]
        assert gone and all(o["service"] == service and o["duration_s"] > 0 for o in gone), \
            rows[key]
        assert rows[key]["reasons"] and rows[key]["status"] == "partial", rows[key]
    ledger = faults["ledger"]
    assert ledger["lost"] == 0 and ledger["received"] == ledger["counted"] + ledger["repeats"]
    assert faults["outcome"]["status"] == "partial"
    assert not left, f"lasp swarm faults left its stack {stack} deployed"
