"""`lasp serve router`: a Zenoh session in router mode is a working router.

No router binary is packaged on the registries this project uses, so containers
and hosts connect to this one (`tcp/<host>:7447`). It sets the same short link
lease as every service, so a hung service is noticed within about a second, and
logs every service coming and going (its event loop's only events) until stopped.
Routers link to each other as Zenoh routers do: one given `--zenoh-connect` (or
LASP_ZENOH_CONNECT) endpoints of another router dials it and routes between its own
clients and the other's, which is how the swarm stack runs one router per host
(lasp/engines/stack.py). Each takes its own `--name`, so the run sees both come and go.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field

from lasp.shared.node import Node, NodeConfig, NodeFactory, node_spec
from lasp.shared.settings import ROUTER_NAME

log = logging.getLogger("lasp.services.router")

SPEC = node_spec("router")
DEFAULT_LISTEN = "tcp/0.0.0.0:7447"


@dataclass(frozen=True)
class Config:
    """What a router runs with: its command line (shared/settings.py), typed."""

    listen: list[str] | None = None  # endpoints; None: the zenoh flags', else DEFAULT_LISTEN
    name: str = ROUTER_NAME.initial  # one per router of a run
    node: NodeConfig = field(default_factory=NodeConfig)


def run(cfg: Config, node_class: NodeFactory = Node) -> int:
    """Route, logging every service coming and going, until told to stop
    (`node_class`: a fake node in tests, tests/helpers/fake_node.py)."""
    bus = cfg.node.bus
    listen = tuple(cfg.listen or bus.listen or (DEFAULT_LISTEN,))
    bus = dataclasses.replace(bus, mode="router", listen=listen)
    with node_class(dataclasses.replace(cfg.node, bus=bus), cfg.name, SPEC) as node:
        log.info("router listening on %s (%s)", ", ".join(listen), bus)
        node.subscribe("alive")
        for ev in node.events():  # a router follows no run: it ends when told to stop
            log.info("%s %s", ev.message.service, "up" if ev.message.up else "gone")
    return 0
