"""`lasp bench`: the docker-compose topology as local processes, one run, one report.

Services start in dependency order (one-shot ones run to completion first, the
router must accept connections before the rest connect); the replayer waits for
everyone's liveliness before playing. The run ends when the scorer has written
its report; the others are then stopped (SIGTERM, then SIGKILL). Each service's
output goes to `<run>/logs/<service>.log`; `<run>/targets.json` lists the
metrics endpoints (Prometheus file_sd format) and `<run>/pids.json` the processes.

A run with a `placement` (lasp.shared.netns) puts services on separate test hosts
(network namespaces): each is started with `ip netns exec`, dials the router at its
host's address, and has shared memory off (hosts do not share memory, and Zenoh
would otherwise pass frames through /dev/shm, which namespaces share, around the link).
If the router or the replayer fails, the run cannot complete: it is stopped at once.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import socket
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from lasp.shared.compose import (
    DEFAULT_COMPOSE,
    REPO,
    ComposeError,
    LocalService,
    load_compose,
    local_plan,
)
from lasp.shared.ports import free_port

if TYPE_CHECKING:
    from lasp.shared.netns import Placement

log = logging.getLogger("lasp.bench")


@dataclass
class BenchConfig:
    data: Path
    runs: Path
    run: str
    compose: Path = DEFAULT_COMPOSE
    env: dict[str, str] = field(default_factory=dict)  # compose variables (LASP_CPUS, ...)
    timeout_s: float = 600.0
    keep_ports: bool = False
    project_dir: Path | None = None  # relative volume paths (default: the compose file's folder)
    placement: Placement | None = None  # services on separate test hosts (network namespaces)


@dataclass
class BenchResult:
    run_dir: Path
    report: dict | None
    exit_codes: dict[str, int | None]
    error: str | None = None  # why the run was stopped early (timeout, a vital service failed)


class ProcessGroup:
    """The started services; stopping is always complete (nothing is left running)."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs = run_dir / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)

    def start(self, svc: LocalService) -> subprocess.Popen:
        env = {**os.environ, **svc.env, "PYTHONUNBUFFERED": "1"}
        out = open(self.logs / f"{svc.name}.log", "wb")  # noqa: SIM115 (owned by the process)
        proc = subprocess.Popen(
            svc.argv,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            cwd=REPO,
        )
        out.close()
        self.procs[svc.name] = proc
        self._write_pids()
        return proc

    def _write_pids(self) -> None:
        (self.run_dir / "pids.json").write_text(
            json.dumps({n: p.pid for n, p in self.procs.items()}, indent=1)
        )

    def stop(self, grace_s: float = 5.0) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                _signal_group(p, signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for p in self.procs.values():
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(p, signal.SIGKILL)
                p.wait(5)

    def exit_codes(self) -> dict[str, int | None]:
        return {n: p.poll() for n, p in self.procs.items()}


def _signal_group(p: subprocess.Popen, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(p.pid, sig)


def _wait_port(
    port: int, proc: subprocess.Popen, timeout: float, placement: Placement | None = None
) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the router exited with code {proc.returncode}")
        if placement is not None:
            if placement.can_connect("router", port):
                return
            time.sleep(0.1)
            continue
        try:
            with socket.create_connection(("127.0.0.1", port), 0.5):
                return
        except OSError:
            time.sleep(0.1)
    raise RuntimeError(f"the router did not listen on port {port} within {timeout} s")


VITAL = ("router", "replayer")  # without them the run cannot complete


def _last_line(path: Path) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return lines[-1][:300] if lines else ""


def run_bench(cfg: BenchConfig) -> BenchResult:
    """Launch the topology, wait for the report, stop everything."""
    run_dir = cfg.runs / cfg.run
    run_dir.mkdir(parents=True, exist_ok=True)
    router_port = int(cfg.env.get("LASP_ROUTER_PORT") or free_port())
    variables = {
        **os.environ,
        "LASP_RUN": cfg.run,
        "LASP_DATA_HOST": str(cfg.data.resolve()),
        "LASP_RUNS_HOST": str(cfg.runs.resolve()),
        "LASP_ROUTER_PORT": str(router_port),
        **cfg.env,
    }
    doc = load_compose(cfg.compose, variables)
    plan = local_plan(doc, cfg.project_dir or cfg.compose.parent, cfg.keep_ports)
    if cfg.placement is not None:
        plan = [cfg.placement.place(svc) for svc in plan]
    names = {s.name for s in plan}
    for needed in ("router", "scorer", "replayer"):
        if needed not in names:
            raise ComposeError(f"{cfg.compose}: the topology needs a '{needed}' service")
    (run_dir / "targets.json").write_text(
        json.dumps(
            [
                {
                    "targets": [
                        f"{cfg.placement.address_of(s.name) if cfg.placement else '127.0.0.1'}"
                        f":{s.metrics_port}"
                    ],
                    "labels": {"service": s.name, "run": cfg.run},
                }
                for s in plan
                if s.metrics_port
            ],
            indent=1,
        )
    )
    group = ProcessGroup(run_dir)
    try:
        for svc in plan:
            proc = group.start(svc)
            log.info("started %s (pid %d)", svc.name, proc.pid)
            if svc.one_shot:
                code = proc.wait(cfg.timeout_s)
                if code != 0:
                    raise RuntimeError(
                        f"{svc.name} failed with code {code}; see "
                        f"{group.logs / (svc.name + '.log')}"
                    )
            if svc.name == "router":
                _wait_port(router_port, proc, 30.0, cfg.placement)
        scorer = group.procs["scorer"]
        deadline = time.monotonic() + cfg.timeout_s
        reported: set[str] = set()
        error = None
        while scorer.poll() is None and error is None:
            if time.monotonic() > deadline:
                error = f"timeout after {cfg.timeout_s:.0f} s"
                log.error("%s: stopping the run", error)
                break
            for name, p in group.procs.items():
                if p.poll() not in (None, 0) and name not in reported:
                    last = _last_line(group.logs / f"{name}.log")
                    why = f"{name} exited with code {p.returncode}" + (f": {last}" if last else "")
                    log.warning("%s", why)
                    reported.add(name)
                    if name in VITAL:
                        error = why
                        log.error("%s: stopping the run", error)
            time.sleep(0.2)
    finally:
        group.stop()
    report_path = run_dir / "report.json"
    report = json.loads(report_path.read_text()) if report_path.is_file() else None
    return BenchResult(run_dir, report, group.exit_codes(), error)
