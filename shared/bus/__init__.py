"""The bus: a Zenoh session with the project's QoS, validation, liveliness and metrics.

    from lasp.shared.bus import Bus, BusConfig
    with Bus(BusConfig.from_env(), run="r1", service="worker-0") as bus:
        frames = bus.subscribe(bus.topics.frames)            # latest-wins inbox
        out = bus.publisher(bus.topics.detections("worker-0"))
        for frame in frames:                                  # ends when the bus closes
            out.put(make_detections(frame))

One job per module (measured on eclipse-zenoh 1.10.2, see the tests and bench/):
``config`` how to join the network, ``qos`` the per-family QoS of the contract,
``decoder`` validation of what arrives, ``subscription`` a subscriber and its pump
thread, ``pump`` the daemon thread that drains a Zenoh channel, ``shm_warmup`` the
shared-memory warm-up, ``inbox`` the hand-off to a consumer, ``alive`` liveliness,
``sender`` publishing, ``session`` the :class:`Bus` that ties them to one session.
"""

from .alive import AliveWatcher
from .config import ENV_VARS, BusConfig
from .errors import BusClosed, BusError
from .inbox import Inbox
from .qos import KIND_OF, QOS, Qos
from .sender import Sender
from .session import Bus
from .subscription import Subscription

__all__ = [
    "ENV_VARS", "KIND_OF", "QOS", "AliveWatcher", "Bus", "BusClosed", "BusConfig", "BusError",
    "Inbox", "Qos", "Sender", "Subscription",
]
