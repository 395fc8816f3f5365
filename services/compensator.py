"""`lasp serve compensator --method M`: answers every tick at once from the latest detections.

Detections update the method's state as they arrive; each tick is answered with
`predict(t_query)` and published on `lasp/<run>/stream/<method>`
(shared/compensation/answerer.py holds the logic). After the replayer's end of
stream it keeps answering for `--drain` seconds, then sends its own.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from lasp.shared.compensation.answerer import Answerer
from lasp.shared.compensation.registry import available_methods, make_compensator
from lasp.shared.contract import compensator_name
from lasp.shared.node import Node, NodeConfig, NodeFactory, node_spec
from lasp.shared.settings import DRAIN, FOLLOW

log = logging.getLogger("lasp.services.compensator")

SPEC = node_spec("compensator", subscribes=("ticks", "detections"), publishes=("stream",))


@dataclass(frozen=True)
class Config:
    """What a compensator runs with: its command line (shared/settings.py), typed."""

    method: str | None = None  # a name of the registry; run() refuses any other
    worker: str = FOLLOW.initial  # the worker to follow, * = any
    name: str | None = None  # default compensator-<method>
    drain: float = DRAIN.initial  # seconds answering after the end of stream
    node: NodeConfig = field(default_factory=NodeConfig)


def run(cfg: Config, node_class: NodeFactory = Node) -> int:
    """Answer every tick until the replayer's end of stream and `drain` s more
    (`node_class`: a fake node in tests, tests/helpers/fake_node.py)."""
    if cfg.method not in available_methods():
        log.error("--method must be one of %s, got %r", ", ".join(available_methods()), cfg.method)
        return 2
    with node_class(cfg.node, cfg.name or compensator_name(cfg.method), SPEC) as node:
        node.subscribe("detections", cfg.worker)
        node.subscribe("ticks")
        out = node.publisher("stream", cfg.method)
        ans = Answerer(cfg.method, make_compensator(cfg.method), node.telemetry)
        log.info("%s answering ticks from detections of %s", cfg.method, cfg.worker)
        for ev in node.events(drain_s=cfg.drain):
            if ev.family == "ticks":
                out.put(ans.on_tick(ev.message))
            elif ev.family == "detections":
                ans.on_detections(ev.message)
        node.finish(ans.counts())
    return 0
