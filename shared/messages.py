"""The bus messages: typed, versioned, validated on construction and on receipt.

Every message is a msgpack map ``{"v": SCHEMA_VERSION, "kind": <kind>, ...}``
(see :mod:`lasp.shared.wire` for the array extension). One frozen dataclass per
kind; constructing one validates it, so a sender finds its own bugs at once and
a receiver gets the very same checks from :func:`decode`. Anything wrong —
not msgpack, unknown kind or version, missing field, wrong type, dtype or
shape, insane value — raises :class:`MessageError` with a one-line reason,
never another exception type.

Decoded arrays are read-only views into the received payload (no numpy copy);
``.copy()`` one before mutating it. Unknown extra keys are ignored, so a newer
sender can add optional fields without breaking older receivers; changing or
removing a field bumps ``SCHEMA_VERSION``.

All times are int64 microseconds: ``t``-named fields are *data* time (dataset
clock), ``wall``/``w_``-named fields are the sender's realtime clock
(``time.time_ns() // 1000``).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, ClassVar, TypeVar, overload

import numpy as np

from . import wire
from .boxes import Boxes
from .classes import ATTRIBUTES, DETECTION_CLASSES
from .topics import NAME

SCHEMA_VERSION = 1
TIME_MAX = 2**62  # µs; anything above is not a timestamp (year 146,000)
MAX_CAMERAS = 16
MAX_BOXES = 100_000
CONTROL_OPS = ("end_of_stream", "shutdown")
NONE = -1  # Stream.t0 / Stream.seq when no detection was available yet

__all__ = [
    "CONTROL_OPS",
    "NONE",
    "SCHEMA_VERSION",
    "Camera",
    "ClockProbe",
    "ClockReply",
    "Control",
    "Detections",
    "Frame",
    "Message",
    "MessageError",
    "Stream",
    "Tick",
    "boxes_from_wire",
    "boxes_to_wire",
    "check_boxes",
    "decode",
    "encode",
]


class MessageError(ValueError):
    """A message is malformed; ``str(err)`` is a one-line reason."""


# -- field checks -------------------------------------------------------------------------

_NAME = NAME  # names in messages are key chunks too (topics.NAME)


def _fail(where: str, reason: str) -> MessageError:
    return MessageError(f"{where}: {reason}")


def _int(where: str, v: Any, lo: int = 0, hi: int = TIME_MAX) -> int:
    if type(v) is int and lo <= v <= hi:  # the common case first: one type test, no isinstance
        return v
    if isinstance(v, bool) or not isinstance(v, int | np.integer):
        raise _fail(where, f"expected int, got {type(v).__name__}")
    v = int(v)
    if not lo <= v <= hi:
        raise _fail(where, f"{v} outside [{lo}, {hi}]")
    return v


def _float(where: str, v: Any, lo: float, hi: float) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
        raise _fail(where, f"expected float, got {type(v).__name__}")
    v = float(v)
    if not (math.isfinite(v) and lo <= v <= hi):
        raise _fail(where, f"{v} outside [{lo}, {hi}]")
    return v


def _bool(where: str, v: Any) -> bool:
    if not isinstance(v, bool | np.bool_):
        raise _fail(where, f"expected bool, got {type(v).__name__}")
    return bool(v)


def _name(where: str, v: Any, *, empty: bool = False) -> str:
    """Names that end up in key expressions or metric labels: [A-Za-z0-9_.-]{1,64}."""
    if not isinstance(v, str):
        raise _fail(where, f"expected str, got {type(v).__name__}")
    if not (empty and v == "") and not _NAME.fullmatch(v):
        raise _fail(where, f"{v[:80]!r} is not a name ([A-Za-z0-9_.-], 1-64 chars)")
    return v


# Names seen valid before (run, channel tuples repeat on every frame): a set lookup
# instead of a regex per name on the hot path. Bounded; only valid values get in.
_KNOWN_CACHE = 1024
_KNOWN_NAMES: set[str] = set()
_KNOWN_CHANNELS: set[tuple[str, ...]] = set()


def _known_name(v: Any) -> bool:
    """``v`` is a str matching ``_NAME`` (raises TypeError if unhashable)."""
    if v in _KNOWN_NAMES:
        return True
    if type(v) is not str or _NAME.fullmatch(v) is None:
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
            and all(type(x) is str and _NAME.fullmatch(x) for x in v)):
        return False
    if len(_KNOWN_CHANNELS) >= _KNOWN_CACHE:
        _KNOWN_CHANNELS.clear()
    _KNOWN_CHANNELS.add(v)
    return True


def _text(where: str, v: Any, *, max_len: int = 256, empty: bool = True) -> str:
    if not isinstance(v, str):
        raise _fail(where, f"expected str, got {type(v).__name__}")
    if len(v) > max_len or (not empty and not v) or not v.isprintable():
        raise _fail(where, f"{v[:80]!r} is not printable text of 1-{max_len} chars")
    return v


_F8 = np.dtype(np.float64)
_I8 = np.dtype(np.int64)
_LITTLE = sys.byteorder == "little"
# Arrays up to this many elements are reduced by Python's sum/min over a memoryview:
# right after a sleep (every frame at 12 Hz) a numpy reduction costs ~65-100 µs of
# cold dispatch on these VMs, sum() over a few hundred doubles ~10 µs.
_SMALL = 512


def _array(where: str, v: Any, dtype: np.dtype, shape: tuple[int | None, ...]) -> np.ndarray:
    """Exact dtype (receivers get views, never silent casts) and shape (None = any)."""
    if not isinstance(v, np.ndarray):
        raise _fail(where, f"expected array, got {type(v).__name__}")
    if v.dtype is not dtype and v.dtype != dtype:  # builtin dtypes are singletons: `is` hits
        raise _fail(where, f"dtype {v.dtype}, expected {np.dtype(dtype)}")
    if v.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, v.shape, strict=True)
    ):
        want = tuple("*" if s is None else s for s in shape)
        raise _fail(where, f"shape {v.shape}, expected {want}")
    return v


def _fsum(v: np.ndarray) -> float:
    """The sum of a numeric array as a float (NaN/inf propagate, no FP warnings)."""
    if v.dtype is _F8 and v.size <= _SMALL and _LITTLE:
        try:
            return sum(v.data.cast("B").cast("d"))
        except TypeError:  # not C-contiguous
            pass
    with np.errstate(all="ignore"):  # inf - inf in a sum is the very thing we detect
        return float(np.add.reduce(v, axis=None))


def _imin(v: np.ndarray) -> int:
    """The minimum of a non-empty integer array."""
    if v.dtype is _I8 and v.size <= _SMALL and _LITTLE:
        try:
            return min(v.data.cast("B").cast("q"))
        except TypeError:
            pass
    return int(np.minimum.reduce(v, axis=None))


def _finite(where: str, v: np.ndarray) -> None:
    # One reduction, no temporary: a sum is finite iff every element is (barring
    # overflow near 1e308, which is not a sane coordinate either).
    if v.size and not math.isfinite(_fsum(v)):
        raise _fail(where, "contains NaN or inf (or absurd magnitudes)")


def _scalars(where: str, v: Any, *, ints_only: bool = False) -> dict:
    """A small flat dict of str -> scalar (info, counts): easy to log, never nested."""
    if not isinstance(v, Mapping):
        raise _fail(where, f"expected map, got {type(v).__name__}")
    if len(v) > 256:
        raise _fail(where, f"{len(v)} entries, at most 256")
    out = {}
    for k, x in v.items():
        _name(f"{where} key", k)
        if ints_only:
            out[k] = _int(f"{where}[{k}]", x, 0, 2**63 - 1)
        elif isinstance(x, bool | int | float | str) or x is None:
            out[k] = x
        elif isinstance(x, np.generic):
            out[k] = x.item()
        else:
            raise _fail(f"{where}[{k}]", f"expected a scalar, got {type(x).__name__}")
    return out


def _set(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)  # frozen dataclasses normalise in __post_init__


# -- boxes ----------------------------------------------------------------------------------

_BOX_SHAPES: dict[str, tuple[int | None, ...]] = {
    "center": (None, 3), "size": (None, 3), "yaw": (None,), "velocity": (None, 2),
    "label": (None,), "score": (None,), "attribute": (None,),
}


def boxes_to_wire(boxes: Boxes) -> dict[str, Any]:
    """The arrays of ``boxes`` as a map (float64/int64, contiguous; copies only if needed)."""
    out: dict[str, Any] = {}
    for name in _BOX_SHAPES:
        dt = np.int64 if name in ("label", "attribute") else np.float64
        out[name] = np.ascontiguousarray(getattr(boxes, name), dtype=dt)
    if boxes.traj is not None:
        out["traj"] = np.ascontiguousarray(boxes.traj, dtype=np.float64)
        out["traj_prob"] = np.ascontiguousarray(boxes.traj_prob, dtype=np.float64)
        out["traj_times"] = np.ascontiguousarray(boxes.traj_times, dtype=np.float64)
    if boxes.extra:
        out["extra"] = dict(boxes.extra)
    return out


def boxes_from_wire(d: Any, where: str = "boxes", *, check: bool = True) -> Boxes:
    """Validate a wire map and build :class:`Boxes` from it (arrays stay views).

    ``check=False`` skips the value checks (types and shapes are always checked),
    for callers that run :func:`check_boxes` themselves.
    """
    if not isinstance(d, Mapping):
        raise _fail(where, f"expected map, got {type(d).__name__}")
    arrs = {}
    for name, shape in _BOX_SHAPES.items():
        if name not in d:
            raise _fail(where, f"missing field {name!r}")
        dt = _I8 if name in ("label", "attribute") else _F8
        arrs[name] = _array(f"{where}.{name}", d[name], dt, shape)
    traj_ndim = {"traj": 4, "traj_prob": 2, "traj_times": 1}
    if any(d.get(k) is not None for k in traj_ndim):
        for k, nd in traj_ndim.items():
            arrs[k] = _array(f"{where}.{k}", d.get(k), _F8, (None,) * nd)
    extra = d.get("extra", {})
    if not isinstance(extra, Mapping) or not all(isinstance(k, str) for k in extra):
        raise _fail(f"{where}.extra", "expected a map with str keys")
    try:
        boxes = Boxes(**arrs, extra=dict(extra))
    except ValueError as exc:
        raise _fail(where, str(exc)) from None
    if check:
        check_boxes(boxes, where)
    return boxes


def check_boxes(b: Boxes, where: str = "boxes") -> None:
    """Sane values: finite geometry, scores in [0, 1], known classes and attributes."""
    with np.errstate(all="ignore"):  # inf - inf in a sum is the very thing we detect
        _check_boxes(b, where)


def _check_boxes(b: Boxes, where: str) -> None:
    if len(b) > MAX_BOXES:
        raise _fail(where, f"{len(b)} boxes, at most {MAX_BOXES}")
    if not len(b):
        return
    for name in ("center", "size", "yaw", "score"):
        _finite(f"{where}.{name}", getattr(b, name))
    if np.isinf(b.velocity).any():  # nuScenes leaves some velocities NaN; inf is wrong
        raise _fail(f"{where}.velocity", "contains inf")
    if b.size.min() < 0:
        raise _fail(f"{where}.size", "negative box size")
    if b.score.min() < 0 or b.score.max() > 1:
        raise _fail(f"{where}.score", "outside [0, 1]")
    if b.label.min() < 0 or b.label.max() >= len(DETECTION_CLASSES):
        raise _fail(f"{where}.label", f"outside [0, {len(DETECTION_CLASSES)})")
    if b.attribute.min() < -1 or b.attribute.max() >= len(ATTRIBUTES):
        raise _fail(f"{where}.attribute", f"outside [-1, {len(ATTRIBUTES)})")
    if b.traj is not None:
        for name in ("traj", "traj_prob", "traj_times"):
            _finite(f"{where}.{name}", getattr(b, name))
        prob = b.traj_prob
        if prob.size and (prob.min() < 0 or np.abs(prob.sum(axis=1) - 1.0).max() > 1e-3):
            raise _fail(f"{where}.traj_prob", "not probabilities summing to 1 per box")
        if len(b.traj_times) > 1 and (b.traj_times[1:] <= b.traj_times[:-1]).any():
            raise _fail(f"{where}.traj_times", "not strictly increasing")


def _boxes_unchecked(d: Any, where: str) -> Boxes:
    return boxes_from_wire(d, where, check=False)  # __post_init__ checks values once


def _boxes(where: str, v: Any) -> Boxes:
    if not isinstance(v, Boxes):
        raise _fail(where, f"expected Boxes, got {type(v).__name__}")
    check_boxes(v, where)
    return v


# -- message kinds -------------------------------------------------------------------------


class _Msg:
    """Base: wire conversion driven by the dataclass fields."""

    __slots__ = ()
    KIND: ClassVar[str]
    # fields whose wire value needs conversion: name -> (to_wire, from_wire(value, where))
    _CODECS: ClassVar[dict[str, tuple[Any, Any]]] = {}

    @classmethod
    def _spec(cls) -> tuple[tuple[str, bool, Any, Any], ...]:
        """(name, optional, to_wire, from_wire) per field, computed once per class."""
        spec = _SPECS.get(cls)
        if spec is None:
            spec = tuple(
                (f.name, f.default is not MISSING or f.default_factory is not MISSING,
                 *cls._CODECS.get(f.name, (None, None)))
                for f in fields(cls)  # type: ignore[arg-type]
            )
            _SPECS[cls] = spec
        return spec

    def to_wire(self) -> dict[str, Any]:
        d: dict[str, Any] = {"v": SCHEMA_VERSION, "kind": self.KIND}
        for name, _opt, out, _in in self._spec():
            v = getattr(self, name)
            d[name] = out(v) if out else v
        return d

    @classmethod
    def from_wire(cls, d: Mapping[str, Any]) -> _Msg:
        kw = {}
        for name, optional, _out, into in cls._spec():
            if name not in d:
                if optional:
                    continue  # has a default: optional on the wire
                raise MessageError(f"{cls.KIND}: missing field {name!r}")
            kw[name] = into(d[name], f"{cls.KIND}.{name}") if into else d[name]
        return cls(**kw)


_SPECS: dict[type, tuple[tuple[str, bool, Any, Any], ...]] = {}


def _jpegs(where: str, v: Any) -> tuple[bytes, ...]:
    if not isinstance(v, list | tuple):
        raise _fail(where, f"expected a list of JPEG bytes, got {type(v).__name__}")
    out = []
    for i, j in enumerate(v):
        if isinstance(j, memoryview | bytearray):
            j = bytes(j)
        if not isinstance(j, bytes):
            raise _fail(f"{where}[{i}]", f"expected bytes, got {type(j).__name__}")
        if not j.startswith(b"\xff\xd8"):
            raise _fail(f"{where}[{i}]", "not JPEG data (no SOI marker)")
        out.append(j)
    return tuple(out)


def _names(where: str, v: Any) -> tuple[str, ...]:
    if not isinstance(v, list | tuple):
        raise _fail(where, f"expected a list of names, got {type(v).__name__}")
    return tuple(_name(f"{where}[{i}]", x) for i, x in enumerate(v))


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
class Frame(_Msg):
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
    _CODECS: ClassVar[dict[str, tuple[Any, Any]]] = {
        "channels": (list, None), "jpegs": (list, None),  # __post_init__ checks them
    }

    # The hot path spelled out (the generic versions loop over the fields): same map,
    # same key order, so the same bytes; a test holds them equal to the generic ones.
    def to_wire(self) -> dict[str, Any]:
        return {
            "v": SCHEMA_VERSION, "kind": "frame", "run": self.run, "scene": self.scene,
            "index": self.index, "t": self.t, "wall": self.wall, "channels": list(self.channels),
            "jpegs": list(self.jpegs), "cam_t": self.cam_t, "intrinsic": self.intrinsic,
            "sensor_to_ego": self.sensor_to_ego, "ego_to_global": self.ego_to_global,
            "last": self.last, "sample_token": self.sample_token,
        }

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
            return _Msg.from_wire.__func__(cls, d)  # says which field is missing

    def __post_init__(self) -> None:
        # Lists from the wire become tuples whichever path checks them.
        if type(self.channels) is list:
            _set(self, "channels", tuple(self.channels))
        if type(self.jpegs) is list:
            _set(self, "jpegs", tuple(self.jpegs))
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
            and type(ct) is np.ndarray and ct.dtype is _I8 and ct.shape == (len(ch),)
            and type(k) is np.ndarray and k.dtype is _F8 and k.shape == (len(ch), 3, 3)
            and type(s2e) is np.ndarray and s2e.dtype is _F8 and s2e.shape == (len(ch), 4, 4)
            and type(e2g) is np.ndarray and e2g.dtype is _F8 and e2g.shape == (len(ch), 4, 4)
            and _LITTLE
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
        _name("frame.run", self.run)
        _text("frame.scene", self.scene, empty=False)
        _set(self, "index", _int("frame.index", self.index))
        _set(self, "t", _int("frame.t", self.t))
        _set(self, "wall", _int("frame.wall", self.wall, 1))
        _set(self, "channels", _names("frame.channels", self.channels))
        _set(self, "jpegs", _jpegs("frame.jpegs", self.jpegs))
        _set(self, "last", _bool("frame.last", self.last))
        _text("frame.sample_token", self.sample_token)
        c = len(self.channels)
        if not 1 <= c <= MAX_CAMERAS:
            raise _fail("frame.channels", f"{c} cameras, expected 1..{MAX_CAMERAS}")
        if len(set(self.channels)) != c:
            raise _fail("frame.channels", "duplicate camera channel")
        if len(self.jpegs) != c:
            raise _fail("frame.jpegs", f"{len(self.jpegs)} images for {c} cameras")
        _array("frame.cam_t", self.cam_t, _I8, (c,))
        _array("frame.intrinsic", self.intrinsic, _F8, (c, 3, 3))
        _array("frame.sensor_to_ego", self.sensor_to_ego, _F8, (c, 4, 4))
        _array("frame.ego_to_global", self.ego_to_global, _F8, (c, 4, 4))
        if _imin(self.cam_t) < 0:
            raise _fail("frame.cam_t", "negative data time")
        for name in ("intrinsic", "sensor_to_ego", "ego_to_global"):
            _finite(f"frame.{name}", getattr(self, name))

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


@dataclass(frozen=True, slots=True)
class Tick(_Msg):
    """A query time (``lasp/<run>/ticks``): "answer for data time t now"."""

    scene: str
    index: int  # sweep index within the scene
    t: int  # query data time, µs
    wall: int  # replayer wall time at publication, µs
    last: bool = False  # the last tick of its scene

    KIND: ClassVar[str] = "tick"

    def __post_init__(self) -> None:
        _text("tick.scene", self.scene, empty=False)
        _set(self, "index", _int("tick.index", self.index))
        _set(self, "t", _int("tick.t", self.t))
        _set(self, "wall", _int("tick.wall", self.wall, 1))
        _set(self, "last", _bool("tick.last", self.last))


def _check_worker_times(k: str, recv: int, start: int, end: int) -> None:
    if not recv <= start <= end:
        raise _fail(k, f"wall times out of order: recv {recv}, start {start}, end {end}")


@dataclass(frozen=True, slots=True, eq=False)
class Detections(_Msg):
    """A detector worker's answer for one frame (``lasp/<run>/detections/<worker>``).

    ``w_recv``/``w_start``/``w_end`` are the worker's wall times (frame received,
    processing started, ended); ``w_frame`` echoes the frame's publish wall time
    (the replayer's clock) so the scorer can state transport delay. ``info`` is a
    flat str -> scalar map, e.g. ``{"dropped": 3, "cpu_share": 0.5}``.
    """

    worker: str
    seq: int  # per-worker sequence number, from 0, +1 per message
    detector: str
    scene: str
    index: int  # the frame's index
    t0: int  # the frame's data time, µs
    w_frame: int
    w_recv: int
    w_start: int
    w_end: int
    boxes: Boxes
    info: dict[str, Any] = field(default_factory=dict)

    KIND: ClassVar[str] = "detections"
    _CODECS: ClassVar[dict[str, tuple[Any, Any]]] = {"boxes": (boxes_to_wire, _boxes_unchecked)}

    def __post_init__(self) -> None:
        k = "detections"
        _name(f"{k}.worker", self.worker)
        _set(self, "seq", _int(f"{k}.seq", self.seq, 0, 2**63 - 1))
        _name(f"{k}.detector", self.detector)
        _text(f"{k}.scene", self.scene, empty=False)
        _set(self, "index", _int(f"{k}.index", self.index))
        for name in ("t0", "w_frame", "w_recv", "w_start", "w_end"):
            _set(self, name, _int(f"{k}.{name}", getattr(self, name), 0 if name == "t0" else 1))
        _check_worker_times(k, self.w_recv, self.w_start, self.w_end)
        _boxes(f"{k}.boxes", self.boxes)
        _set(self, "info", _scalars(f"{k}.info", self.info))


@dataclass(frozen=True, slots=True, eq=False)
class Stream(_Msg):
    """A compensator's answer at a query time (``lasp/<run>/stream/<method>``).

    ``t0``/``seq``/``worker`` identify the detection it was derived from, or are
    ``NONE``/``NONE``/``""`` when no detection had arrived yet (boxes empty).
    """

    method: str
    scene: str
    index: int  # the tick's index
    t: int  # the query data time, µs
    wall: int  # compensator wall time of the answer, µs
    boxes: Boxes
    t0: int = NONE
    seq: int = NONE
    worker: str = ""

    KIND: ClassVar[str] = "stream"
    _CODECS: ClassVar[dict[str, tuple[Any, Any]]] = {"boxes": (boxes_to_wire, _boxes_unchecked)}

    def __post_init__(self) -> None:
        k = "stream"
        _name(f"{k}.method", self.method)
        _text(f"{k}.scene", self.scene, empty=False)
        _set(self, "index", _int(f"{k}.index", self.index))
        _set(self, "t", _int(f"{k}.t", self.t))
        _set(self, "wall", _int(f"{k}.wall", self.wall, 1))
        _boxes(f"{k}.boxes", self.boxes)
        _set(self, "t0", _int(f"{k}.t0", self.t0, NONE))
        _set(self, "seq", _int(f"{k}.seq", self.seq, NONE, 2**63 - 1))
        _name(f"{k}.worker", self.worker, empty=True)
        if (self.seq == NONE) != (self.t0 == NONE):
            raise _fail(k, "t0 and seq must both be set or both be NONE")

    @property
    def has_source(self) -> bool:
        return self.seq != NONE


@dataclass(frozen=True, slots=True)
class Control(_Msg):
    """Run control (``lasp/<run>/control``): ``end_of_stream`` (with counts) or ``shutdown``."""

    op: str  # one of CONTROL_OPS
    sender: str  # the service name
    wall: int
    counts: dict[str, int] = field(default_factory=dict)  # e.g. {"frames": 240, "ticks": 240}
    reason: str = ""

    KIND: ClassVar[str] = "control"

    def __post_init__(self) -> None:
        if self.op not in CONTROL_OPS:
            raise _fail("control.op", f"{self.op!r} not one of {CONTROL_OPS}")
        _name("control.sender", self.sender)
        _set(self, "wall", _int("control.wall", self.wall, 1))
        _set(self, "counts", _scalars("control.counts", self.counts, ints_only=True))
        _text("control.reason", self.reason)


@dataclass(frozen=True, slots=True)
class ClockProbe(_Msg):
    """Query payload on ``lasp/<run>/clock``: the client's send wall time t1."""

    t1: int

    KIND: ClassVar[str] = "clock_probe"

    def __post_init__(self) -> None:
        _set(self, "t1", _int("clock_probe.t1", self.t1, 1))


@dataclass(frozen=True, slots=True)
class ClockReply(_Msg):
    """The clock's answer: probe times (t1 echoed, t2 receive, t3 send) and the epoch.

    ``w0``/``t0``/``rate`` are None until the replayer has fixed the run epoch.
    """

    t1: int
    t2: int
    t3: int
    w0: int | None = None
    t0: int | None = None
    rate: float | None = None

    KIND: ClassVar[str] = "clock"

    def __post_init__(self) -> None:
        for name in ("t1", "t2", "t3"):
            _set(self, name, _int(f"clock.{name}", getattr(self, name), 1))
        if self.t3 < self.t2:
            raise _fail("clock", "reply sent (t3) before the probe was received (t2)")
        epoch = (self.w0, self.t0, self.rate)
        if any(x is None for x in epoch):
            if any(x is not None for x in epoch):
                raise _fail("clock", "w0, t0 and rate must be all set or all None")
            return
        _set(self, "w0", _int("clock.w0", self.w0, 1))
        _set(self, "t0", _int("clock.t0", self.t0))
        _set(self, "rate", _float("clock.rate", self.rate, 1e-3, 1e3))


Message = Frame | Tick | Detections | Stream | Control | ClockProbe | ClockReply
KINDS: dict[str, type[_Msg]] = {
    c.KIND: c for c in (Frame, Tick, Detections, Stream, Control, ClockProbe, ClockReply)
}
M = TypeVar("M", bound=_Msg)


def encode(msg: Message) -> bytes:
    """The msgpack payload of ``msg``."""
    if not isinstance(msg, _Msg):
        raise MessageError(f"cannot encode {type(msg).__name__}: not a message")
    try:
        return wire.pack(msg.to_wire())
    except (TypeError, ValueError, OverflowError) as exc:
        raise MessageError(f"{msg.KIND}: cannot encode: {exc}") from None


@overload
def decode(payload: bytes | bytearray | memoryview, expect: None = None) -> Message: ...
@overload
def decode(payload: bytes | bytearray | memoryview, expect: type[M]) -> M: ...
@overload
def decode(payload: bytes | bytearray | memoryview, expect: tuple[type[M], ...]) -> M: ...


def decode(payload, expect=None):
    """Parse and validate a payload; ``expect`` restricts the accepted kind(s).

    Raises :class:`MessageError` (and nothing else) for any malformed input.
    """
    try:
        d = wire.unpack(payload)
    except wire.WireError as exc:
        raise MessageError(str(exc)) from None
    if not isinstance(d, dict):
        raise MessageError(f"message is a {type(d).__name__}, not a map")
    v = d.get("v")
    if v != SCHEMA_VERSION or isinstance(v, bool):
        raise MessageError(f"unsupported schema version {v!r} (this build speaks {SCHEMA_VERSION})")
    kind = d.get("kind")
    cls = KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise MessageError(f"unknown message kind {kind!r}")
    if expect is not None:
        allowed = expect if isinstance(expect, tuple) else (expect,)
        if cls not in allowed:
            want = "/".join(c.KIND for c in allowed)
            raise MessageError(f"got a {kind!r} message where {want!r} was expected")
    try:
        return cls.from_wire(d)
    except MessageError:
        raise
    except (TypeError, ValueError, KeyError, IndexError, OverflowError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise MessageError(f"{kind}: {reason}") from None
