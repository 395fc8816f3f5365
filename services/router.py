"""`lasp serve router`: a Zenoh session in router mode is a working router.

No router binary is packaged on the registries this project uses, so containers
and hosts connect to this one (`tcp/<host>:7447`). It sets the same short link
lease as every service, so a hung service is noticed within about a second, and
logs every service coming and going.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging

from lasp.shared.contract import ROUTER, NodeSpec
from lasp.shared.node import Node, add_node_arguments
from lasp.shared.transport import BusConfig

log = logging.getLogger("lasp.services.router")

SPEC = NodeSpec("router", subscribes=("alive", "warmup"), publishes=("alive", "warmup"))
DEFAULT_LISTEN = "tcp/0.0.0.0:7447"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_node_arguments(p)
    p.add_argument("--listen", action="append", default=None,
                   help=f"endpoint(s) to listen on (default {DEFAULT_LISTEN})")


def run(args: argparse.Namespace) -> int:
    cfg = BusConfig.from_args(args)
    listen = tuple(args.listen or cfg.listen or (DEFAULT_LISTEN,))
    cfg = dataclasses.replace(cfg, mode="router", listen=listen)
    with Node(args, ROUTER, SPEC, bus_config=cfg) as node:
        log.info("router listening on %s (%s)", ", ".join(listen), cfg)
        node.on_alive(lambda svc, up: log.info("%s %s", svc, "up" if up else "gone"))
        while not node.wait(0.5):
            pass
    return 0
