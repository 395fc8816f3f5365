"""The bus messages: typed, versioned, validated on construction and on receipt.

    from lasp.shared.clock import now_us
    from lasp.shared.messages import Tick, decode, encode
    payload = encode(Tick(scene="scene-0001", index=0, t=0, wall=now_us()))
    tick = decode(payload, Tick)      # MessageError (and nothing else) if malformed

Every kind, :data:`Message`, :func:`encode` and :func:`decode` come from here. One job
per module: ``kinds`` the message kinds and the codec's entry points, ``frame`` the
camera frame (the largest message, with its fast checks), ``fields`` how a field is
checked and how a kind's fields go to and from the wire, ``boxes`` boxes on the wire
and their checks, ``wire`` msgpack with numpy arrays as an extension type. The helpers
the modules hand each other are for this package only.
"""

from .fields import SCHEMA_VERSION, MessageError
from .frame import Camera, Frame
from .kinds import (
    CONTROL_OPS,
    KINDS,
    NONE,
    STARTED,
    Advance,
    ClockProbe,
    ClockReply,
    Control,
    Detections,
    Done,
    Message,
    Stream,
    Tick,
    decode,
    encode,
)

__all__ = [
    "CONTROL_OPS",
    "KINDS",
    "NONE",
    "SCHEMA_VERSION",
    "STARTED",
    "Advance",
    "Camera",
    "ClockProbe",
    "ClockReply",
    "Control",
    "Detections",
    "Done",
    "Frame",
    "Message",
    "MessageError",
    "Stream",
    "Tick",
    "decode",
    "encode",
]
