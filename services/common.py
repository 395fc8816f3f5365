"""What every service shares: its command-line options, its bus and metrics, a stop signal.

Each service module defines `add_arguments(parser)` and `run(args) -> int`, and is
started as `lasp serve <name>`. Options default from the environment (`LASP_RUN`,
`LASP_METRICS_PORT`, `LASP_ZENOH_*`), which is how docker compose and `lasp bench`
configure one topology.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import threading
from collections.abc import Iterator
from dataclasses import dataclass

from lasp.shared.telemetry import Telemetry
from lasp.shared.transport import Bus, BusConfig

log = logging.getLogger("lasp.services")


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--run",
        default=os.environ.get("LASP_RUN", "bench"),
        help="run id: the key space lasp/<run>/... (env LASP_RUN)",
    )
    parser.add_argument(
        "--metrics-port",
        type=int,
        default=int(os.environ.get("LASP_METRICS_PORT", "0") or 0),
        help="Prometheus /metrics port, 0 = off (env LASP_METRICS_PORT)",
    )
    parser.add_argument("--log-level", default=os.environ.get("LASP_LOG_LEVEL", "INFO"))
    BusConfig.add_arguments(parser)


def setup_logging(level: str, service: str) -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format=f"%(asctime)s {service} %(levelname)s %(message)s",
    )


@dataclass
class ServiceRuntime:
    """A running service: its bus, metrics and the event that says "stop now"."""

    name: str
    bus: Bus
    telemetry: Telemetry
    stop: threading.Event


@contextlib.contextmanager
def service(args: argparse.Namespace, name: str) -> Iterator[ServiceRuntime]:
    """Open metrics and bus for a service; SIGTERM/SIGINT set `stop` and close the bus,
    which wakes every blocked receive so the service can finish and report."""
    setup_logging(args.log_level, name)
    stop = threading.Event()
    with Telemetry(name, port=args.metrics_port or None) as tm:
        if tm.port:
            log.info("metrics on :%d/metrics", tm.port)
        with Bus(BusConfig.from_args(args), args.run, name, telemetry=tm) as bus:
            rt = ServiceRuntime(name, bus, tm, stop)

            def on_signal(signum: int, _frame: object) -> None:
                log.info("signal %d: stopping", signum)
                stop.set()

            previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
            try:
                yield rt
            finally:
                for s, h in previous.items():
                    signal.signal(s, h)
