"""Bring your own detector: a ten-line client of the streaming benchmark.

    from lasp.client import DetectorClient

    with DetectorClient(run="bench", connect="tcp/127.0.0.1:7447", name="my-detector") as client:
        for frame in client.frames():            # the newest frame, whenever you are free
            images = [cam.image for cam in frame.cameras]   # H x W x 3 BGR, decoded on demand
            out = my_model(images, frame.intrinsics, frame.sensor_to_ego, frame.ego_to_global)
            client.send(frame, {"center": out.xyz, "size": out.wlh, "yaw": out.yaw,
                                "velocity": out.vxy, "label": out.names, "score": out.score})
    # ends by itself after the replayer's end of stream, and sends its own

Run it against `lasp bench --external-detector my-detector` (the benchmark without
its built-in worker; the replayer waits for `my-detector` before playing).

Why a client and not a plugin: a participant's detector has its own environment
(CUDA, another torch, another language behind a socket); it should only have to
take frames and give boxes, as in sAP's streaming API. To the rest of the
benchmark the client *is* a detector worker: it runs the node loop of every
service (shared/node.py) with the contract's `detector` role, holds a
liveliness token under its name, publishes `Detections` on
`lasp/<run>/detections/<name>` and ends with its own end of stream, so the
compensators follow it and the scorer reports it like the built-in one.

What the benchmark measures is what the client stamps: `w_recv` when the frame
reached this process, `w_start` when `frames()` handed it to you, `w_end` when
you called `send`. Frames are latest-wins: while you compute, newer frames
replace each other and only the newest is handed out next; the ones you never
saw are counted as dropped (`client.dropped`), exactly as the worker counts them.
Boxes are in the *global* frame (see lasp/client_boxes.py for the dict form).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterator, Mapping, Sequence
from functools import cached_property
from typing import Any

import numpy as np

from lasp.shared.boxes import Boxes
from lasp.shared.bus import BusConfig
from lasp.shared.clock import now_us
from lasp.shared.detectors.worker import FrameAccount
from lasp.shared.images import decode_jpeg
from lasp.shared.messages import STARTED, Detections, Frame
from lasp.shared.node import Node, NodeConfig, node_spec
from lasp.shared.topics import NAME

from .client_boxes import BoxesError, as_boxes

__all__ = ["BoxesError", "ClientCamera", "ClientFrame", "DetectorClient", "as_boxes"]

log = logging.getLogger("lasp.client")

# The detector service's declaration (services/detector.py), so the contract's checks
# hold for a client exactly as for the built-in worker.
SPEC = node_spec("detector", subscribes=("frames", "clock"), publishes=("detections",))


class ClientCamera:
    """One camera of a frame: calibration, pose and the image, decoded on first use."""

    def __init__(self, frame: Frame, i: int) -> None:
        self.channel: str = frame.channels[i]
        self.t: int = int(frame.cam_t[i])  # this camera's own data time, µs
        self.jpeg: bytes = frame.jpegs[i]
        self.intrinsic: np.ndarray = frame.intrinsic[i]  # (3, 3)
        self.sensor_to_ego: np.ndarray = frame.sensor_to_ego[i]  # (4, 4)
        self.ego_to_global: np.ndarray = frame.ego_to_global[i]  # (4, 4), at this camera's t

    @cached_property
    def image(self) -> np.ndarray:
        """The image, H x W x 3 uint8 BGR (OpenCV's order). Decoded only when asked: a
        detector that works on the JPEG bytes, or on some cameras only, pays nothing."""
        img = decode_jpeg(self.jpeg)
        if img is None:
            raise ValueError(f"{self.channel}: the frame carries an undecodable JPEG")
        return img

    def __repr__(self) -> str:
        return f"ClientCamera({self.channel}, t={self.t})"


class ClientFrame:
    """A frame handed out by :meth:`DetectorClient.frames`: the sweep and when it came.

    Arrays are read-only views into the received message; copy one before changing it.
    """

    def __init__(self, message: Frame, received_us: int, taken_us: int, new_scene: bool,
                 dropped_before: int, client: DetectorClient) -> None:
        self.message = message  # the bus message (lasp.shared.messages.Frame)
        self.received_us = received_us  # wall µs it reached this process (w_recv)
        self.taken_us = taken_us  # wall µs frames() handed it out (w_start)
        self.new_scene = new_scene  # first frame of a scene: reset any temporal state
        self.dropped_before = dropped_before  # frames of this scene never taken just before it
        self._client = client
        self.answered = False

    # what the frame is
    @property
    def scene(self) -> str:
        """The scene's token (the dataroot's scene table)."""
        return self.message.scene

    @property
    def index(self) -> int:
        """The sweep's index within its scene, from 0."""
        return self.message.index

    @property
    def t(self) -> int:
        """Data time, µs (the dataset clock; the reference camera's, CAM_FRONT)."""
        return self.message.t

    @property
    def wall(self) -> int:
        """Wall time, µs, the replayer published the frame at (its clock)."""
        return self.message.wall

    @property
    def last(self) -> bool:
        """The last frame of its scene."""
        return self.message.last

    @property
    def sample_token(self) -> str:
        """The nuScenes sample token (a sweep between key frames: its CAM_FRONT sample_data)."""
        return self.message.sample_token

    # cameras
    @property
    def channels(self) -> tuple[str, ...]:
        return self.message.channels

    @cached_property
    def cameras(self) -> tuple[ClientCamera, ...]:
        return tuple(ClientCamera(self.message, i) for i in range(len(self.message.channels)))

    @property
    def images(self) -> list[np.ndarray]:
        """Every camera's image (H x W x 3 BGR), in `channels` order; decoded once each."""
        return [cam.image for cam in self.cameras]

    @property
    def intrinsics(self) -> np.ndarray:
        """(C, 3, 3) camera matrices, in `channels` order."""
        return self.message.intrinsic

    @property
    def sensor_to_ego(self) -> np.ndarray:
        """(C, 4, 4) camera-to-ego transforms."""
        return self.message.sensor_to_ego

    @property
    def ego_to_global(self) -> np.ndarray:
        """(C, 4, 4) ego poses, each at its own camera's data time (nuScenes cameras fire
        at different times)."""
        return self.message.ego_to_global

    @property
    def ego_pose(self) -> np.ndarray:
        """(4, 4) ego-to-global at the frame's data time `t` (the reference camera's pose)."""
        at_t = np.flatnonzero(self.message.cam_t == self.message.t)
        return self.message.ego_to_global[int(at_t[0]) if len(at_t) else 0]

    def __repr__(self) -> str:
        return (f"ClientFrame(scene={self.scene}, index={self.index}, t={self.t}, "
                f"{len(self.channels)} cameras)")


class DetectorClient:
    """Takes the newest frame whenever the caller is free, sends the caller's boxes.

    `run` is the benchmark's run id (the key space lasp/<run>/...), `connect` the
    router's endpoint(s), `name` the worker name the benchmark knows this detector by
    (its detections topic, its row in the report, what `--external-detector` waits for).
    `description` goes into the report ("what produced the detections").

    Use it as a context manager (or call :meth:`close`): leaving it sends this
    detector's end of stream if `frames()` did not already, and closes the session.
    Ctrl-C / SIGTERM end `frames()` cleanly when the client runs in the main thread.
    """

    def __init__(self, run: str = "bench", connect: str | Sequence[str] = "tcp/127.0.0.1:7447",
                 name: str = "my-detector", *, description: str | None = None,
                 detector: str = "external", shared_memory: bool = True,
                 upstream_timeout: float = 5.0, log_level: str = "INFO",
                 bus_config: BusConfig | None = None) -> None:
        for what, value in (("name", name), ("run", run), ("detector", detector)):
            if not isinstance(value, str) or not NAME.fullmatch(value):
                raise ValueError(f"{what} {value!r} is not a name ([A-Za-z0-9_.-], 1-64 chars)")
        endpoints = (connect,) if isinstance(connect, str) else tuple(connect)
        self.name, self.run, self.detector = name, run, detector
        self.description = description or f"{name} (external detector, lasp.client)"
        self.bus_config = bus_config or BusConfig(
            mode="client", connect=endpoints, listen=(), multicast_scouting=False,
            shared_memory=shared_memory)
        self._config = NodeConfig(run=run, bus=self.bus_config, metrics_port=0,
                                  log_level=log_level, upstream_timeout=upstream_timeout)
        self.frames_account = FrameAccount()
        self.clock_offset_us = 0  # to the replayer's clock, once measured
        self._node: Node | None = None
        self._out = None
        self._finished = False
        self._lock = threading.Lock()

    # -- lifecycle
    def __enter__(self) -> DetectorClient:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Join the run: open the session, hold the liveliness token, subscribe to frames."""
        if self._node is not None:
            return
        node = Node(self._config, self.name, SPEC)
        if threading.current_thread() is threading.main_thread():
            node.__enter__()  # SIGINT/SIGTERM end frames() instead of killing the process
        try:
            node.subscribe("frames")
            self._out = node.publisher("detections", self.name)
        except BaseException:
            node.__exit__(None, None, None)
            raise
        self._node = node
        log.info("%s joined run %s", self.name, self.run)

    def close(self) -> None:
        """Send the end of stream (once) and close the session."""
        node, self._node = self._node, None
        if node is None:
            return
        try:
            self._finish(node)
        finally:
            node.__exit__(None, None, None)

    # -- the loop
    def frames(self) -> Iterator[ClientFrame]:
        """The newest frame each time the caller asks (older ones dropped and counted).

        Ends by itself after the replayer's end of stream (or once the replayer has been
        gone past `upstream_timeout`, or on SIGINT/SIGTERM), then sends this detector's
        end of stream.
        """
        node = self._require_node()
        measuring = False
        for ev in node.events():
            if ev.family != "frames":
                continue
            if not measuring:  # the first frame: the replayer's clock is up
                node.measure_clock_offset(lambda c: setattr(self, "clock_offset_us", c.offset_us))
                measuring = True
            msg: Frame = ev.message
            new_scene = self.frames_account.take(msg.scene, msg.index)
            yield ClientFrame(msg, ev.arrival_us, now_us(), new_scene,
                              self.frames_account.skipped_now, self)
        self._finish(node)

    def send(self, frame: ClientFrame, boxes: Boxes | Mapping[str, Any],
             info: Mapping[str, Any] | None = None) -> Detections:
        """Publish the boxes (global frame) found in `frame`; returns the message sent.

        `boxes`: :class:`Boxes` or a dict of arrays (lasp/client_boxes.py); a malformed
        one raises BoxesError here, in your process, not in the receivers'. `info`: extra
        flat str -> scalar entries for the record (e.g. {"gpu_ms": 31.2}).
        """
        self._require_node()
        if not isinstance(frame, ClientFrame) or frame._client is not self:
            raise TypeError("send() takes a frame that this client's frames() handed out")
        if frame.answered:
            raise ValueError(f"frame {frame.index} of scene {frame.scene} was already answered")
        checked = as_boxes(boxes)
        with self._lock:
            if self._finished:
                raise RuntimeError(f"{self.name} has sent its end of stream; nothing more "
                                   "can be sent")
            w_end = now_us()
            det = Detections(
                worker=self.name, seq=self.frames_account.processed, detector=self.detector,
                scene=frame.scene, index=frame.index, t0=frame.t, w_frame=frame.wall,
                w_recv=frame.received_us, w_start=frame.taken_us, w_end=w_end, boxes=checked,
                info={**(info or {}),
                      "dropped": self.frames_account.dropped,
                      "compute_ms": round((w_end - frame.taken_us) / 1e3, 3),
                      "clock_offset_us": self.clock_offset_us,
                      "description": self.description,
                      STARTED: self.frames_account.started_us},
            )
            self._out.put(det)
            self.frames_account.processed += 1
            frame.answered = True
        return det

    # -- counts
    @property
    def sent(self) -> int:
        """Detections sent so far (the next one's sequence number)."""
        return self.frames_account.processed

    @property
    def dropped(self) -> int:
        """Frames of the played scenes this client never took (newer ones replaced them)."""
        return self.frames_account.dropped

    def counts(self) -> dict[str, int]:
        """What the end of stream reports (the built-in worker's counts)."""
        return {"processed": self.sent, "dropped": self.dropped,
                STARTED: self.frames_account.started_us}

    def _require_node(self) -> Node:
        if self._node is None:
            raise RuntimeError("the client is not open: use `with DetectorClient(...) as c:` "
                               "or call open()")
        return self._node

    def _finish(self, node: Node) -> None:
        with self._lock:
            if self._finished:
                return
            self._finished = True
        node.finish(self.counts())
        log.info("%s done: %d frames answered, %d dropped", self.name, self.sent, self.dropped)
