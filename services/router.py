"""`lasp serve router`: a Zenoh session in router mode is a working router.

No router binary is packaged on the registries this project uses, so containers
and hosts connect to this one (`tcp/<host>:7447`). It sets the same short link
lease as every service, so a hung service is noticed within about a second, and
logs every service coming and going (its event loop's only events) until stopped.
Routers link to each other as Zenoh routers do: one given `--zenoh-connect` (or
LASP_ZENOH_CONNECT) endpoints of another router dials it and routes between its own
clients and the other's, which is how the swarm stack runs one router per host
(lasp/experiment/stack.py). Each takes its own `--name`, so the run sees both come and go.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging

from lasp.arguments import add_node_arguments, bus_config, node_config
from lasp.shared.contract import ROUTER
from lasp.shared.node import Node, node_spec

log = logging.getLogger("lasp.services.router")

SPEC = node_spec("router")
DEFAULT_LISTEN = "tcp/0.0.0.0:7447"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_node_arguments(p)
    p.add_argument("--listen", action="append", default=None,
                   help=f"endpoint(s) to listen on (default {DEFAULT_LISTEN})")
    p.add_argument("--name", default=ROUTER,
                   help=f"service name, one per router of a run (default {ROUTER})")


def run(args: argparse.Namespace) -> int:
    cfg = bus_config(args)
    listen = tuple(args.listen or cfg.listen or (DEFAULT_LISTEN,))
    cfg = dataclasses.replace(cfg, mode="router", listen=listen)
    with Node(node_config(args, bus=cfg), args.name, SPEC) as node:
        log.info("router listening on %s (%s)", ", ".join(listen), cfg)
        node.subscribe("alive")
        for ev in node.events():  # a router follows no run: it ends when told to stop
            log.info("%s %s", ev.message.service, "up" if ev.message.up else "gone")
    return 0
