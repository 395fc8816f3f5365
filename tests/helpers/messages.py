"""Sample messages of every kind, deterministic (seeded), shared by the message, node,
service and wire-pin tests; and `det` / `tick`, the minimal detections and ticks the bus,
node and service tests send, stamped with the live wall clock (so not wire samples)."""

from __future__ import annotations

import numpy as np

from lasp.shared import messages as m
from lasp.shared.boxes import Boxes
from lasp.shared.clock import now_us

T = 1_533_151_603_547_590  # a nuScenes-like data time, µs
W = 1_700_000_000_000_000  # a wall time, µs


def make_boxes(n: int = 5, traj: bool = False, seed: int = 0) -> Boxes:
    rng = np.random.default_rng(seed)
    kw = {}
    if traj:
        prob = rng.uniform(0.1, 1, (n, 6))
        kw = dict(traj=rng.normal(size=(n, 6, 12, 2)), traj_prob=prob / prob.sum(1, keepdims=True),
                  traj_times=np.arange(1, 13) * 0.5)
    return Boxes(
        center=rng.normal(size=(n, 3)) * 20, size=rng.uniform(0.5, 4, (n, 3)),
        yaw=rng.uniform(-np.pi, np.pi, n), velocity=rng.normal(size=(n, 2)),
        label=rng.integers(0, 10, n), score=rng.uniform(0, 1, n),
        attribute=rng.integers(-1, 8, n), **kw,
    )


def make_frame(cams: int = 6, jpeg_size: int = 2000, **kw) -> m.Frame:
    rng = np.random.default_rng(1)
    pose = np.eye(4)
    pose[:3, 3] = (600.0, 1600.0, 0.0)
    cameras = [
        m.Camera(f"CAM_{i}", T + 1000 * i, b"\xff\xd8" + rng.bytes(jpeg_size) + b"\xff\xd9",
                 np.array([[1266.0, 0, 816], [0, 1266.0, 491], [0, 0, 1]]), np.eye(4), pose)
        for i in range(cams)
    ]
    fields = dict(run="run1", scene="scene-0061", index=7, t=T, wall=W, last=False,
                  sample_token="ca9a282c9e77460f8360f564131a8af5")
    fields.update(kw)
    return m.Frame.from_cameras(cameras, **fields)


def make_detections(n: int = 5, traj: bool = True, **kw) -> m.Detections:
    fields = dict(worker="worker-0", seq=3, detector="replay", scene="scene-0061", index=7, t0=T,
                  w_frame=W, w_recv=W + 900, w_start=W + 1000, w_end=W + 51_000,
                  boxes=make_boxes(n, traj), info={"dropped": 2, "cpu_share": 0.5, "note": "x"})
    fields.update(kw)
    return m.Detections(**fields)


def all_messages() -> list:
    return [
        make_frame(),
        m.Tick(scene="scene-0061", index=7, t=T, wall=W, last=True),
        make_detections(traj=True),
        make_detections(n=0, traj=False),
        m.Stream(method="zero-hold", scene="scene-0061", index=8, t=T + 83_000, wall=W + 83_100,
                 boxes=make_boxes(4), t0=T, seq=3, worker="worker-0"),
        m.Stream(method="kalman", scene="scene-0061", index=0, t=T, wall=W, boxes=Boxes.empty()),
        m.Control(op="end_of_stream", sender="replayer", wall=W, counts={"frames": 40}),
        m.Control(op="shutdown", sender="lasp-bench", wall=W, reason="user interrupt"),
        m.ClockProbe(t1=W),
        m.ClockReply(t1=W, t2=W + 40, t3=W + 55, w0=W - 10, t0=T, rate=2.0),
        m.ClockReply(t1=W, t2=W + 40, t3=W + 55),
        m.Advance(at=W, k=2, counts={"frames": 40, "ticks": 40, "detections/worker-0": 7,
                                     "stream/kalman": 40}),
        m.Advance(at=W + 83_333, k=0, end=True),
        m.Done(sender="compensator-kalman", at=W, k=2, sent={"stream/kalman": 41},
               wake=W + 555_000),
        m.Done(sender="scorer", at=0, k=-1),
    ]


# -- live samples: wall times from the clock, for tests over a real bus (not pinned) --------


def det(seq: int, boxes: Boxes | None = None) -> m.Detections:
    """Detections of worker w0 for frame `seq` of scene-1 (no boxes unless given)."""
    w = now_us()
    return m.Detections(worker="w0", seq=seq, detector="test", scene="scene-1", index=seq, t0=T,
                        w_frame=w, w_recv=w, w_start=w, w_end=w,
                        boxes=Boxes.empty() if boxes is None else boxes)


def tick(i: int) -> m.Tick:
    """Tick `i` of scene-1 at the 12 Hz sweep rate."""
    return m.Tick(scene="scene-1", index=i, t=T + i * 83_333, wall=now_us())
