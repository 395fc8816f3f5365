"""`lasp bench`'s launcher run in a thread, on a port of its own, for the end-to-end and
fault tests; the run's pids and, when it failed, what its services said."""

from __future__ import annotations

import json
import threading
from pathlib import Path

from helpers.zenoh import free_port
from lasp.launch.launcher import BenchConfig, BenchResult, run_bench


def start_bench(world: Path, tmp: Path, run: str, **env: str) -> tuple[threading.Thread, dict, int]:
    """Start a run of the noisy-GT replay detector (unless `env` says otherwise) on `world`
    under `tmp/runs/<run>`: the thread, the box its BenchResult lands in ("result"), and
    the router's port."""
    port = free_port()
    cfg = BenchConfig(
        data=world,
        runs=tmp / "runs",
        run=run,
        timeout_s=180,
        env={"LASP_ROUTER_PORT": str(port), "LASP_DETECTOR": "replay", **env},
    )
    box: dict = {}
    th = threading.Thread(target=lambda: box.setdefault("result", run_bench(cfg)), daemon=True)
    th.start()
    return th, box, port


def failures(result: BenchResult) -> str:
    """The exit codes and, for every service that failed, the tail of its log."""
    lines = [str(result.exit_codes)]
    for name, code in result.exit_codes.items():
        log = result.run_dir / "logs" / f"{name}.log"
        if code not in (0, None) and log.is_file():
            lines += [f"--- {name} ---", *log.read_text(errors="replace").splitlines()[-15:]]
    return "\n".join(lines)


def run_pids(tmp: Path, run: str) -> dict:
    """The run's service pids as the launcher wrote them ({} until it has)."""
    path = tmp / "runs" / run / "pids.json"
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {}
