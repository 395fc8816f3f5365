"""`lasp serve <service>`: start one service of the streaming benchmark as this process."""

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


def register(sub: argparse._SubParsersAction) -> None:
    serve = sub.add_parser(
        "serve", help="start one service (router, replayer, detector, compensator, scorer)"
    )
    ssub = serve.add_subparsers(dest="service", metavar="SERVICE", required=True)
    for name, doc in SERVICES.items():
        p = ssub.add_parser(name, help=doc, description=doc)
        module = importlib.import_module(f"lasp.services.{name}")
        module.add_arguments(p)
        p.set_defaults(func=module.run)
