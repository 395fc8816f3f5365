"""`lasp serve compensator --method M`: answers every tick at once from the latest detections.

Detections update the method's state as they arrive; each tick is answered with
`predict(t_query)` and published on `lasp/<run>/stream/<method>`
(shared/compensation/answerer.py holds the logic). After the replayer's end of
stream it keeps answering for `--drain` seconds, then sends its own.
"""

from __future__ import annotations

import argparse
import logging

from lasp.arguments import add_node_arguments, node_config
from lasp.shared.compensation.answerer import Answerer
from lasp.shared.compensation.registry import available_methods, make_compensator
from lasp.shared.contract import compensator_name
from lasp.shared.node import Node, node_spec
from lasp.shared.settings import default

log = logging.getLogger("lasp.services.compensator")

SPEC = node_spec("compensator", subscribes=("ticks", "detections"), publishes=("stream",))


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_node_arguments(p)
    p.add_argument("--method", default=default("LASP_METHOD"),
                   help=f"one of {', '.join(available_methods())} (env LASP_METHOD)")
    p.add_argument("--worker", default=default("LASP_WORKER") or "*",
                   help="detector worker to follow (default: any; env LASP_WORKER)")
    p.add_argument("--name", default=None, help="service name (default compensator-<method>)")
    p.add_argument("--drain", type=float, default=1.0,
                   help="seconds to keep answering after end of stream")


def run(args: argparse.Namespace) -> int:
    if args.method not in available_methods():
        log.error("--method must be one of %s, got %r", ", ".join(available_methods()), args.method)
        return 2
    with Node(node_config(args), args.name or compensator_name(args.method), SPEC) as node:
        node.subscribe("detections", args.worker)
        node.subscribe("ticks")
        out = node.publisher("stream", args.method)
        ans = Answerer(args.method, make_compensator(args.method), node.telemetry)
        log.info("%s answering ticks from detections of %s", args.method, args.worker)
        for ev in node.events(drain_s=args.drain):
            if ev.family == "ticks":
                out.put(ans.on_tick(ev.message))
            elif ev.family == "detections":
                ans.on_detections(ev.message)
        node.finish(ans.counts())
    return 0
