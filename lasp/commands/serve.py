"""`lasp serve <service>`: start one service of the streaming benchmark as this process.

Only the chosen service's module is imported (its options are parsed by its own
parser), so no command pays for the imports of services it does not run.
"""

from __future__ import annotations

import argparse
import importlib

SERVICES = {
    "router": "a Zenoh router (a session in router mode) for multi-host or container runs",
    "replayer": "plays a dataroot's camera sweeps in real time; publishes frames, ticks, clock",
    "detector": "runs a detector plugin on the newest frame whenever it is free",
    "compensator": "answers every tick at once from the latest detections (one method)",
    "scorer": "logs everything, scores online and offline, writes the report",
}


def service_parser(name: str) -> tuple[argparse.ArgumentParser, object]:
    """The parser of `lasp serve <name>` and the service module it runs."""
    module = importlib.import_module(f"lasp.services.{name}")
    p = argparse.ArgumentParser(prog=f"lasp serve {name}", description=SERVICES[name])
    module.add_arguments(p)
    return p, module


def _run(args: argparse.Namespace) -> int:
    parser, module = service_parser(args.service)
    return int(module.run(parser.parse_args(args.options)) or 0)


def register(sub: argparse._SubParsersAction) -> None:
    serve = sub.add_parser(
        "serve", help="start one service (router, replayer, detector, compensator, scorer)",
        description="start one service; `lasp serve SERVICE --help` lists its options",
    )
    serve.add_argument("service", choices=list(SERVICES), metavar="SERVICE",
                       help=", ".join(SERVICES))
    serve.add_argument("options", nargs=argparse.REMAINDER, help="the service's own options")
    serve.set_defaults(func=_run)
