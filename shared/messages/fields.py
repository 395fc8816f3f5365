"""A bus message's fields: how each is checked, and how a kind's fields go to and from the wire.

The building blocks of the message kinds (:mod:`lasp.shared.messages.kinds`,
:mod:`lasp.shared.messages.frame`): every check raises :class:`MessageError` with a
one-line reason naming the field, and normalises what it accepts (numpy scalars
to Python ones, lists to tuples), so a receiver holds the same values the sender
built. The helpers here are for the modules of :mod:`lasp.shared.messages` only, not
for outside callers (the package's ``__init__`` exports the public names).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from dataclasses import MISSING, fields
from typing import Any, ClassVar

import numpy as np

from ..topics import NAME

SCHEMA_VERSION = 1
TIME_MAX = 2**62  # µs; anything above is not a timestamp (year 146,000)


class MessageError(ValueError):
    """A message is malformed; ``str(err)`` is a one-line reason."""


# -- field checks -------------------------------------------------------------------------

_NAME = NAME  # names in messages are key chunks too (topics.NAME)


def fail(where: str, reason: str) -> MessageError:
    return MessageError(f"{where}: {reason}")


def check_int(where: str, v: Any, lo: int = 0, hi: int = TIME_MAX) -> int:
    if type(v) is int and lo <= v <= hi:  # the common case first: one type test, no isinstance
        return v
    if isinstance(v, bool) or not isinstance(v, int | np.integer):
        raise fail(where, f"expected int, got {type(v).__name__}")
    v = int(v)
    if not lo <= v <= hi:
        raise fail(where, f"{v} outside [{lo}, {hi}]")
    return v


def check_float(where: str, v: Any, lo: float, hi: float) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
        raise fail(where, f"expected float, got {type(v).__name__}")
    v = float(v)
    if not (math.isfinite(v) and lo <= v <= hi):
        raise fail(where, f"{v} outside [{lo}, {hi}]")
    return v


def check_bool(where: str, v: Any) -> bool:
    if not isinstance(v, bool | np.bool_):
        raise fail(where, f"expected bool, got {type(v).__name__}")
    return bool(v)


def check_name(where: str, v: Any, *, empty: bool = False) -> str:
    """Names that end up in key expressions or metric labels: [A-Za-z0-9_.-]{1,64}."""
    if not isinstance(v, str):
        raise fail(where, f"expected str, got {type(v).__name__}")
    if not (empty and v == "") and not _NAME.fullmatch(v):
        raise fail(where, f"{v[:80]!r} is not a name ([A-Za-z0-9_.-], 1-64 chars)")
    return v


def check_text(where: str, v: Any, *, max_len: int = 256, empty: bool = True) -> str:
    if not isinstance(v, str):
        raise fail(where, f"expected str, got {type(v).__name__}")
    if len(v) > max_len or (not empty and not v) or not v.isprintable():
        raise fail(where, f"{v[:80]!r} is not printable text of 1-{max_len} chars")
    return v


F8 = np.dtype(np.float64)
I8 = np.dtype(np.int64)
LITTLE = sys.byteorder == "little"
# Arrays up to this many elements are reduced by Python's sum/min over a memoryview:
# right after a sleep (every frame at 12 Hz) a numpy reduction costs ~65-100 µs of
# cold dispatch on these VMs, sum() over a few hundred doubles ~10 µs.
_SMALL = 512


def check_array(where: str, v: Any, dtype: np.dtype, shape: tuple[int | None, ...]) -> np.ndarray:
    """Exact dtype (receivers get views, never silent casts) and shape (None = any)."""
    if not isinstance(v, np.ndarray):
        raise fail(where, f"expected array, got {type(v).__name__}")
    if v.dtype is not dtype and v.dtype != dtype:  # builtin dtypes are singletons: `is` hits
        raise fail(where, f"dtype {v.dtype}, expected {np.dtype(dtype)}")
    if v.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, v.shape, strict=True)
    ):
        want = tuple("*" if s is None else s for s in shape)
        raise fail(where, f"shape {v.shape}, expected {want}")
    return v


def _fsum(v: np.ndarray) -> float:
    """The sum of a numeric array as a float (NaN/inf propagate, no FP warnings)."""
    if v.dtype is F8 and v.size <= _SMALL and LITTLE:
        try:
            return sum(v.data.cast("B").cast("d"))
        except TypeError:  # not C-contiguous
            pass
    with np.errstate(all="ignore"):  # inf - inf in a sum is the very thing we detect
        return float(np.add.reduce(v, axis=None))


def imin(v: np.ndarray) -> int:
    """The minimum of a non-empty integer array."""
    if v.dtype is I8 and v.size <= _SMALL and LITTLE:
        try:
            return min(v.data.cast("B").cast("q"))
        except TypeError:
            pass
    return int(np.minimum.reduce(v, axis=None))


def check_finite(where: str, v: np.ndarray) -> None:
    # One reduction, no temporary: a sum is finite iff every element is (barring
    # overflow near 1e308, which is not a sane coordinate either).
    if v.size and not math.isfinite(_fsum(v)):
        raise fail(where, "contains NaN or inf (or absurd magnitudes)")


def check_scalars(where: str, v: Any, *, ints_only: bool = False) -> dict:
    """A small flat dict of str -> scalar (info, counts): easy to log, never nested."""
    if not isinstance(v, Mapping):
        raise fail(where, f"expected map, got {type(v).__name__}")
    if len(v) > 256:
        raise fail(where, f"{len(v)} entries, at most 256")
    out = {}
    for k, x in v.items():
        check_name(f"{where} key", k)
        if ints_only:
            out[k] = check_int(f"{where}[{k}]", x, 0, 2**63 - 1)
        elif isinstance(x, bool | int | float | str) or x is None:
            out[k] = x
        elif isinstance(x, np.generic):
            out[k] = x.item()
        else:
            raise fail(f"{where}[{k}]", f"expected a scalar, got {type(x).__name__}")
    return out


def set_field(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)  # frozen dataclasses normalise in __post_init__


# -- the field-driven wire conversion ----------------------------------------------------


_ALWAYS: Any = object()  # a field of the kind's first version: always on the wire


class Msg:
    """Base: wire conversion driven by the dataclass fields.

    The wire rule (docs/architecture.md#5-messages): a receiver ignores keys it does
    not know, and a field with a default may be missing. So a field added to a kind
    after its first version goes in ``ADDED``: it needs a default, and it is written
    only when its value differs from that default. A sender that leaves it alone sends
    the very bytes of the version before, an older receiver reads any message of the
    newer sender, and no ``SCHEMA_VERSION`` bump is needed (tests/test_wire_pin.py
    holds each kind's first-version fields). Changing or removing a field is a bump.
    """

    __slots__ = ()
    KIND: ClassVar[str]
    # fields whose wire value needs conversion: name -> (to_wire, from_wire(value, where))
    CODECS: ClassVar[dict[str, tuple[Any, Any]]] = {}
    # optional fields added after the kind's first version (scalars): written only when
    # they differ from their default
    ADDED: ClassVar[frozenset[str]] = frozenset()

    @classmethod
    def _spec(cls) -> tuple[tuple[str, bool, Any, Any, Any], ...]:
        """(name, optional, to_wire, from_wire, omitted-when value) per field, computed
        once per class; the last is _ALWAYS but for the ADDED fields (their default)."""
        spec = _SPECS.get(cls)
        if spec is None:
            spec = tuple(
                (f.name, f.default is not MISSING or f.default_factory is not MISSING,
                 *cls.CODECS.get(f.name, (None, None)), _omitted_at(cls, f))
                for f in fields(cls)  # type: ignore[arg-type]
            )
            _SPECS[cls] = spec
        return spec

    def to_wire(self) -> dict[str, Any]:
        d: dict[str, Any] = {"v": SCHEMA_VERSION, "kind": self.KIND}
        for name, _opt, out, _in, omitted in self._spec():
            v = getattr(self, name)
            if omitted is not _ALWAYS and v == omitted:
                continue  # an added field at its default: the older version's bytes
            d[name] = out(v) if out else v
        return d

    def added_to_wire(self, d: dict[str, Any]) -> dict[str, Any]:
        """`d` with the ADDED fields that differ from their default (a kind whose
        to_wire is spelled out, the frame, ends with this)."""
        for name, _opt, out, _in, omitted in self._spec():
            if omitted is not _ALWAYS:
                v = getattr(self, name)
                if v != omitted:
                    d[name] = out(v) if out else v
        return d

    @classmethod
    def from_wire(cls, d: Mapping[str, Any]) -> Msg:
        kw = {}
        for name, optional, _out, into, _omitted in cls._spec():
            if name not in d:
                if optional:
                    continue  # has a default: optional on the wire
                raise MessageError(f"{cls.KIND}: missing field {name!r}")
            kw[name] = into(d[name], f"{cls.KIND}.{name}") if into else d[name]
        return cls(**kw)


def _omitted_at(cls: type, f: Any) -> Any:
    """The value at which field `f` of `cls` stays off the wire (_ALWAYS: never)."""
    if f.name not in cls.ADDED:  # type: ignore[attr-defined]
        return _ALWAYS
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    raise TypeError(f"{cls.__name__}.{f.name} is ADDED but has no default")


_SPECS: dict[type, tuple[tuple[str, bool, Any, Any, Any], ...]] = {}
