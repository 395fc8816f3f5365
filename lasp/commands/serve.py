"""`lasp serve <service>`: start one service of the streaming benchmark as this process.

Only the chosen service's module is imported, so no command pays for the imports of
services it does not run. Here, the entry point, is the only place a service's command
line is parsed: its flags are its settings (shared/settings.COMMAND_LINES) and the
service's `run()` takes its typed `Config`, never the argparse namespace.
"""

from __future__ import annotations

import argparse
import importlib
from typing import Any

SERVICES = {
    "router": "a Zenoh router (a session in router mode) for multi-host or container runs",
    "replayer": "plays a dataroot's camera sweeps in real time; publishes frames, ticks, clock",
    "detector": "runs a detector plugin on the newest frame whenever it is free",
    "compensator": "answers every tick at once from the latest detections (one method)",
    "scorer": "logs everything, scores online and offline, writes the report",
}


def service_parser(name: str) -> tuple[argparse.ArgumentParser, Any]:
    """The parser of `lasp serve <name>` and the service module it runs."""
    from lasp.arguments import service_parser as parser_of

    module = importlib.import_module(f"lasp.services.{name}")
    return parser_of(name, prog=f"lasp serve {name}", description=SERVICES[name]), module


def parse_service(name: str, argv: list[str]) -> tuple[Any, Any]:
    """Service `name`'s typed config from the command line `argv`, and its module."""
    from lasp.arguments import service_config

    parser, module = service_parser(name)
    return service_config(module.Config, parser.parse_args(argv)), module


def _run(args: argparse.Namespace) -> int:
    config, module = parse_service(args.service, args.options)
    return int(module.run(config) or 0)


def register(sub: argparse._SubParsersAction) -> None:
    serve = sub.add_parser(
        "serve", help="start one service (router, replayer, detector, compensator, scorer)",
        description="start one service; `lasp serve SERVICE --help` lists its options",
    )
    serve.add_argument("service", choices=list(SERVICES), metavar="SERVICE",
                       help=", ".join(SERVICES))
    serve.add_argument("options", nargs=argparse.REMAINDER, help="the service's own options")
    serve.set_defaults(func=_run)
