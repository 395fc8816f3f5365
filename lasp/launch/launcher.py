"""`lasp bench`: the docker-compose topology as local processes, one run, one report.

Services start in dependency order (one-shot ones run to completion first, the
router must accept connections before the rest connect); the replayer waits for
everyone's liveliness before playing. The run ends when the scorer has written
its report; the others are then stopped (SIGTERM, then SIGKILL). Each service's
output goes to `<run>/logs/<service>.log`; `<run>/targets.json` lists the
metrics endpoints (Prometheus file_sd format) and `<run>/pids.json` the processes.

A run that cannot start stops within seconds: until the replayer plays, any
service that exits has failed the start-up (the replayer would wait for it), so
the run is stopped at once with that service's last log line as the reason. A stop
signal to the launcher stops every service in order (processes.py, signals.py).

A run with a `placement` (lasp.launch.netns) puts services on separate test hosts
(network namespaces): each is started with `ip netns exec`, dials the router at its
host's address, and has shared memory off (hosts do not share memory, and Zenoh
would otherwise pass frames through /dev/shm, which namespaces share, around the link).
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import socket
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from lasp.launch.ports import free_port

from .compose import (
    DEFAULT_COMPOSE,
    ComposeError,
    LocalService,
    load_compose,
    local_plan,
    without_detector,
)
from .preflight import preflight
from .processes import SETTLE_S, ProcessGroup, last_line
from .shm import Segments
from .signals import Interrupted

if TYPE_CHECKING:
    from .netns import Placement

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
    # a detector run outside the launcher (lasp.client) under this worker name: the topology's
    # detector is left out and the replayer waits for this name instead
    external_detector: str | None = None


SCORER_EXIT = {"partial": 3, "failed": 4}  # services/scorer.py exits with the run's outcome


@dataclass
class BenchResult:
    run_dir: Path
    report: dict | None
    exit_codes: dict[str, int | None]
    error: str | None = None  # why the run was stopped early (timeout, a start-up failure)
    interrupted: int | None = None  # the signal the launcher was stopped by
    notes: list[str] = field(default_factory=list)  # what the pre-flight found (coverage)
    stopped: set[str] = field(default_factory=set)  # services the launcher had to stop
    shm_seen: list[str] = field(default_factory=list)  # Zenoh segments the services mapped
    shm_released: list[str] = field(default_factory=list)  # ...that the launcher unlinked

    @property
    def outcome(self) -> str | None:
        """The report's status (complete, partial or failed); None if it has none."""
        return ((self.report or {}).get("outcome") or {}).get("status")

    def problems(self) -> list[str]:
        """Why this run is not a complete one, one line each (empty: it is)."""
        out = [self.error] if self.error else []
        for name, code in self.exit_codes.items():
            if code == 0 or (self.error or "").startswith(f"{name} exited"):
                continue
            if name == "scorer" and SCORER_EXIT.get(self.outcome) == code:
                continue  # the scorer's code is the outcome, said below
            if name not in self.stopped:
                last = last_line(self.run_dir / "logs" / f"{name}.log")
                out.append(f"{name} exited with code {code}" + (f": {last}" if last else ""))
            elif not self.error:  # stopped at the end of a run, it should have exited cleanly
                out.append(f"{name} did not stop cleanly (code {code})")
        if self.report is None:
            out.append("no report was written")
        elif self.outcome not in (None, "complete"):
            reasons = (self.report.get("outcome") or {}).get("reasons") or []
            why = f": {'; '.join(reasons)}" if reasons else ""
            out.append(f"the run is {self.outcome}{why}")
        return out


def _wait_port(
    port: int, proc: subprocess.Popen, timeout: float, placement: Placement | None = None
) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise StartError(f"the router exited with code {proc.returncode}")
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
    raise StartError(f"the router did not listen on port {port} within {timeout} s")


class StartError(RuntimeError):
    """The topology could not be started (a one-shot failed, the router did not listen)."""


def run_bench(cfg: BenchConfig) -> BenchResult:
    """Launch the topology, wait for the report, stop everything (also when interrupted:
    signals.Interrupted raised inside is turned into the result's `interrupted`)."""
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
    if cfg.external_detector:
        doc = without_detector(doc, cfg.external_detector)
    plan = local_plan(doc, cfg.project_dir or cfg.compose.parent, cfg.keep_ports)
    if cfg.placement is not None:
        plan = [cfg.placement.place(svc) for svc in plan]
    names = {s.name for s in plan}
    for needed in ("router", "scorer", "replayer"):
        if needed not in names:
            raise ComposeError(f"{cfg.compose}: the topology needs a '{needed}' service")
    notes = preflight(plan, run_dir)  # PreflightError (a ComposeError): nothing has started
    _write_targets(run_dir, cfg, plan)
    group = ProcessGroup(run_dir)
    segments = Segments()

    def sample() -> None:
        segments.sample(p.pid for p in group.procs.values() if p.poll() is None)

    error = interrupted = None
    try:
        _start(cfg, plan, group, router_port)
        error = _watch(group, {s.name for s in plan if s.one_shot}, cfg.timeout_s, sample)
    except StartError as exc:
        error = str(exc)
    except Interrupted as exc:
        error, interrupted = f"stopped by {exc.name}", exc.signum
    finally:
        # the router, stopped last, maps everyone's segments; after a run that ended by
        # itself the producers first get SETTLE_S to exit on their own
        late = _stop(group, sample, SETTLE_S if error is None else 0.0)
        interrupted = interrupted or late
    released = segments.release()
    report_path = run_dir / "report.json"
    report = json.loads(report_path.read_text()) if report_path.is_file() else None
    return BenchResult(run_dir, report, group.exit_codes(), error, interrupted, notes,
                       stopped=group.stopped, shm_seen=sorted(map(str, segments.seen)),
                       shm_released=[str(p) for p in released])


def _write_targets(run_dir: Path, cfg: BenchConfig, plan: list[LocalService]) -> None:
    """The metrics endpoints, in Prometheus' file_sd format."""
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


def _start(cfg: BenchConfig, plan: list[LocalService], group: ProcessGroup, port: int) -> None:
    """Every service in dependency order: one-shots to completion, the router listening."""
    for svc in plan:
        proc = group.start(svc)
        log.info("started %s (pid %d)", svc.name, proc.pid)
        if svc.one_shot:
            try:
                code = proc.wait(cfg.timeout_s)
            except subprocess.TimeoutExpired:
                raise StartError(f"{svc.name} did not finish within {cfg.timeout_s:.0f} s"
                                 ) from None
            if code != 0:
                last = group.last_line(svc.name)
                raise StartError(f"{svc.name} exited with code {code}" + (f": {last}" if last
                                                                          else ""))
        if svc.name == "router":
            _wait_port(port, proc, 30.0, cfg.placement)


PLAYING = "INFO playing "  # the replayer's log line as a scene starts (services/replayer.py)


def _watch(group: ProcessGroup, one_shots: set[str], timeout_s: float,
           every_second: Callable[[], None]) -> str | None:
    """Wait for the scorer to end; the reason to stop early, if any.

    Until the replayer plays, any service that exits has failed the run's start-up
    (it would only be waited for): the run stops at once, quoting its last log line.
    Once it plays, a service that goes is an outage the scorer records (the run goes
    on: the others end by themselves once the replayer is gone, see shared/node.py).
    """
    scorer = group.procs["scorer"]
    deadline = time.monotonic() + timeout_s
    reported: set[str] = set(one_shots)
    playing = False
    for tick in itertools.count():
        if tick % 5 == 0:
            every_second()
        playing = playing or PLAYING in _read(group.logs / "replayer.log")
        for name, p in group.procs.items():
            code = p.poll()
            if code is None or name in reported:
                continue
            reported.add(name)
            if code == 0 and playing:
                continue
            last = group.last_line(name)
            why = f"{name} exited with code {code}" + (f": {last}" if last else "")
            if not playing:
                log.error("%s: the run cannot start; stopping it", why)
                return why
            if name != "scorer":  # the scorer's code is the run's outcome, reported after
                log.warning("%s", why)
        if scorer.poll() is not None:
            return None
        if time.monotonic() > deadline:
            log.error("timeout after %.0f s: stopping the run", timeout_s)
            return f"timeout after {timeout_s:.0f} s"
        time.sleep(0.2)


def _read(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def _stop(group: ProcessGroup, before_last: Callable[[], None],
          settle_s: float = 0.0) -> int | None:
    """Stop everything; a stop signal that arrives meanwhile cannot break it off."""
    try:
        group.stop(before_last, settle_s)
        return None
    except Interrupted as exc:
        group.stop(before_last)  # later signals are ignored (owned_signals): this completes
        return exc.signum
