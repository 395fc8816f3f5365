"""The camera frame message: a multi-camera sweep, the bus's largest and most frequent message.

Each frame is checked when it is built and again when it is received, so
:class:`Frame` spells out its hot path: wire conversion without the generic loop
over fields, and a plain-type test of every rule (``_plainly_valid``) before the
reasoned check (``_check``) that names the first failure.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..topics import NAME
from .fields import (
    F8,
    I8,
    LITTLE,
    SCHEMA_VERSION,
    TIME_MAX,
    MessageError,
    Msg,
    check_array,
    check_bool,
    check_finite,
    check_int,
    check_name,
    check_text,
    fail,
    imin,
    set_field,
)

MAX_CAMERAS = 16

# Names seen valid before (run, channel tuples repeat on every frame): a set lookup
# instead of a regex per name on the hot path. Bounded; only valid values get in.
_KNOWN_CACHE = 1024
_KNOWN_NAMES: set[str] = set()
_KNOWN_CHANNELS: set[tuple[str, ...]] = set()


def _known_name(v: Any) -> bool:
    """``v`` is a str matching ``NAME`` (raises TypeError if unhashable)."""
    if v in _KNOWN_NAMES:
        return True
    if type(v) is not str or NAME.fullmatch(v) is None:
        return False
    if len(_KNOWN_NAMES) >= _KNOWN_CACHE:
        _KNOWN_NAMES.clear()
    _KNOWN_NAMES.add(v)
    return True


def _known_channels(v: tuple) -> bool:
    """``v`` holds 1..MAX_CAMERAS distinct names (raises TypeError if unhashable)."""
    if v in _KNOWN_CHANNELS:
        return True
    if not (1 <= len(v) <= MAX_CAMERAS and len(set(v)) == len(v)
            and all(type(x) is str and NAME.fullmatch(x) for x in v)):
        return False
    if len(_KNOWN_CHANNELS) >= _KNOWN_CACHE:
        _KNOWN_CHANNELS.clear()
    _KNOWN_CHANNELS.add(v)
    return True


def _jpegs(where: str, v: Any) -> tuple[bytes, ...]:
    if not isinstance(v, list | tuple):
        raise fail(where, f"expected a list of JPEG bytes, got {type(v).__name__}")
    out = []
    for i, j in enumerate(v):
        if isinstance(j, memoryview | bytearray):
            j = bytes(j)
        if not isinstance(j, bytes):
            raise fail(f"{where}[{i}]", f"expected bytes, got {type(j).__name__}")
        if not j.startswith(b"\xff\xd8"):
            raise fail(f"{where}[{i}]", "not JPEG data (no SOI marker)")
        out.append(j)
    return tuple(out)


def _names(where: str, v: Any) -> tuple[str, ...]:
    if not isinstance(v, list | tuple):
        raise fail(where, f"expected a list of names, got {type(v).__name__}")
    return tuple(check_name(f"{where}[{i}]", x) for i, x in enumerate(v))


@dataclass(frozen=True, slots=True)
class Camera:
    """One camera of a :class:`Frame` (arrays are views into the frame's stacks)."""

    channel: str
    t: int  # this camera's own data time, µs (nuScenes cameras fire at different times)
    jpeg: bytes
    intrinsic: np.ndarray  # (3, 3) float64
    sensor_to_ego: np.ndarray  # (4, 4) float64
    ego_to_global: np.ndarray  # (4, 4) float64, the ego pose at this camera's time t


@dataclass(frozen=True, slots=True, eq=False)
class Frame(Msg):
    """A multi-camera sweep from the replayer (``lasp/<run>/frames``, droppable).

    Calibration travels stacked (one array per quantity, camera-major) — three
    arrays instead of 3 x cameras keeps encode/decode cheap. ``camera(i)`` gives a
    per-camera view. ``t`` is the frame's reference data time (the replayer's
    convention: the CAM_FRONT sweep), ``wall`` the replayer's publish wall time.
    """

    run: str
    scene: str
    index: int  # frame index within the scene, from 0
    t: int
    wall: int
    channels: tuple[str, ...]
    jpegs: tuple[bytes, ...]
    cam_t: np.ndarray  # (C,) int64, each camera's data time
    intrinsic: np.ndarray  # (C, 3, 3) float64
    sensor_to_ego: np.ndarray  # (C, 4, 4) float64
    ego_to_global: np.ndarray  # (C, 4, 4) float64
    last: bool = False  # the last frame of its scene (state can be reset after it)
    sample_token: str = ""  # the nuScenes sample token if this sweep is a keyframe

    KIND: ClassVar[str] = "frame"
    CODECS: ClassVar[dict[str, tuple[Any, Any]]] = {
        "channels": (list, None), "jpegs": (list, None),  # __post_init__ checks them
    }

    # The hot path spelled out (the generic versions loop over the fields): same map,
    # same key order, so the same bytes; a test holds them equal to the generic ones.
    def to_wire(self) -> dict[str, Any]:
        d = {
            "v": SCHEMA_VERSION, "kind": "frame", "run": self.run, "scene": self.scene,
            "index": self.index, "t": self.t, "wall": self.wall, "channels": list(self.channels),
            "jpegs": list(self.jpegs), "cam_t": self.cam_t, "intrinsic": self.intrinsic,
            "sensor_to_ego": self.sensor_to_ego, "ego_to_global": self.ego_to_global,
            "last": self.last, "sample_token": self.sample_token,
        }
        return self.added_to_wire(d) if self.ADDED else d  # fields added since (Msg)

    @classmethod
    def from_wire(cls, d: Mapping[str, Any]) -> Frame:
        try:
            return cls(
                run=d["run"], scene=d["scene"], index=d["index"], t=d["t"], wall=d["wall"],
                channels=d["channels"], jpegs=d["jpegs"], cam_t=d["cam_t"],
                intrinsic=d["intrinsic"], sensor_to_ego=d["sensor_to_ego"],
                ego_to_global=d["ego_to_global"], last=d.get("last", False),
                sample_token=d.get("sample_token", ""),
            )
        except KeyError:
            return Msg.from_wire.__func__(cls, d)  # says which field is missing

    def __post_init__(self) -> None:
        # Lists from the wire become tuples whichever path checks them.
        if type(self.channels) is list:
            set_field(self, "channels", tuple(self.channels))
        if type(self.jpegs) is list:
            set_field(self, "jpegs", tuple(self.jpegs))
        if not self._plainly_valid():
            self._check()

    def _plainly_valid(self) -> bool:
        """True if the frame passes every rule of :meth:`_check` with plain types.

        The hot path (each frame is checked when built and again when received):
        the same rules in a few inline tests, no numpy call for the small
        calibration arrays. It only ever says True for a frame ``_check`` accepts
        unchanged; anything else (a failure, or values ``_check`` would
        normalise, e.g. ``np.int64`` fields) goes through ``_check``, which gives
        the reason.
        """
        ch, jp, ct = self.channels, self.jpegs, self.cam_t
        k, s2e, e2g = self.intrinsic, self.sensor_to_ego, self.ego_to_global
        index, t, wall, scene, token = self.index, self.t, self.wall, self.scene, self.sample_token
        if not (
            type(ch) is tuple and type(jp) is tuple and len(jp) == len(ch)
            and type(index) is int and type(t) is int and type(wall) is int
            and 0 <= index <= TIME_MAX and 0 <= t <= TIME_MAX and 1 <= wall <= TIME_MAX
            and type(self.last) is bool
            and type(scene) is str and 0 < len(scene) <= 256 and scene.isprintable()
            and type(token) is str and len(token) <= 256 and token.isprintable()
            and type(ct) is np.ndarray and ct.dtype is I8 and ct.shape == (len(ch),)
            and type(k) is np.ndarray and k.dtype is F8 and k.shape == (len(ch), 3, 3)
            and type(s2e) is np.ndarray and s2e.dtype is F8 and s2e.shape == (len(ch), 4, 4)
            and type(e2g) is np.ndarray and e2g.dtype is F8 and e2g.shape == (len(ch), 4, 4)
            and LITTLE
        ):
            return False
        for j in jp:
            if type(j) is not bytes or not j.startswith(b"\xff\xd8"):
                return False
        try:
            if not (_known_name(self.run) and _known_channels(ch)):
                return False
            mv = (ct.data.cast("B").cast("q"), k.data.cast("B").cast("d"),
                  s2e.data.cast("B").cast("d"), e2g.data.cast("B").cast("d"))
        except TypeError:  # unhashable names, arrays not C-contiguous
            return False
        # One sum for the three: finite iff each is (barring overflow, which _check judges).
        return min(mv[0]) >= 0 and math.isfinite(sum(mv[1]) + sum(mv[2]) + sum(mv[3]))

    def _check(self) -> None:
        """Every rule, one call per field: raises MessageError naming the first failure."""
        check_name("frame.run", self.run)
        check_text("frame.scene", self.scene, empty=False)
        set_field(self, "index", check_int("frame.index", self.index))
        set_field(self, "t", check_int("frame.t", self.t))
        set_field(self, "wall", check_int("frame.wall", self.wall, 1))
        set_field(self, "channels", _names("frame.channels", self.channels))
        set_field(self, "jpegs", _jpegs("frame.jpegs", self.jpegs))
        set_field(self, "last", check_bool("frame.last", self.last))
        check_text("frame.sample_token", self.sample_token)
        c = len(self.channels)
        if not 1 <= c <= MAX_CAMERAS:
            raise fail("frame.channels", f"{c} cameras, expected 1..{MAX_CAMERAS}")
        if len(set(self.channels)) != c:
            raise fail("frame.channels", "duplicate camera channel")
        if len(self.jpegs) != c:
            raise fail("frame.jpegs", f"{len(self.jpegs)} images for {c} cameras")
        check_array("frame.cam_t", self.cam_t, I8, (c,))
        check_array("frame.intrinsic", self.intrinsic, F8, (c, 3, 3))
        check_array("frame.sensor_to_ego", self.sensor_to_ego, F8, (c, 4, 4))
        check_array("frame.ego_to_global", self.ego_to_global, F8, (c, 4, 4))
        if imin(self.cam_t) < 0:
            raise fail("frame.cam_t", "negative data time")
        for name in ("intrinsic", "sensor_to_ego", "ego_to_global"):
            check_finite(f"frame.{name}", getattr(self, name))

    def camera(self, i: int) -> Camera:
        return Camera(
            self.channels[i], int(self.cam_t[i]), self.jpegs[i], self.intrinsic[i],
            self.sensor_to_ego[i], self.ego_to_global[i],
        )

    @property
    def cameras(self) -> list[Camera]:
        return [self.camera(i) for i in range(len(self.channels))]

    @classmethod
    def from_cameras(cls, cameras: Sequence[Camera], **kw: Any) -> Frame:
        """Stack per-camera data; ``kw`` are the other fields (run, scene, index, t, wall...)."""
        try:
            stacks = {
                name: np.array([getattr(c, name) for c in cameras], np.float64).reshape(-1, n, n)
                for name, n in (("intrinsic", 3), ("sensor_to_ego", 4), ("ego_to_global", 4))
            }
            cam_t = np.array([c.t for c in cameras], dtype=np.int64)
        except (TypeError, ValueError) as exc:
            raise MessageError(f"frame: cannot stack cameras: {exc}") from None
        return cls(
            channels=tuple(c.channel for c in cameras), jpegs=tuple(c.jpeg for c in cameras),
            cam_t=cam_t, **stacks, **kw,
        )
