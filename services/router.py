"""`lasp serve router`: a Zenoh session in router mode is a working router.

No router binary is packaged on the registries this project uses, so containers
and hosts connect to this one (`tcp/<host>:7447`). It sets the same short link
lease as every service, so a hung service is noticed within about a second.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import time

from .common import add_common_arguments, service

log = logging.getLogger("lasp.services.router")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_common_arguments(p)
    p.add_argument(
        "--listen",
        action="append",
        default=None,
        help="endpoint(s) to listen on (default tcp/0.0.0.0:7447)",
    )


def run(args: argparse.Namespace) -> int:
    from lasp.shared.transport import BusConfig

    cfg = BusConfig.from_args(args)
    listen = tuple(args.listen or cfg.listen or ("tcp/0.0.0.0:7447",))
    args.zenoh_mode = "router"
    args.zenoh_listen = list(listen)
    with service(args, "router") as rt:
        log.info(
            "router listening on %s (%s)",
            ", ".join(listen),
            dataclasses.replace(cfg, mode="router", listen=listen),
        )
        alive = rt.bus.watch_alive(lambda svc, up: log.info("%s %s", svc, "up" if up else "gone"))
        while not rt.stop.wait(0.5):
            pass
        alive.close()
        time.sleep(0.05)
    return 0
