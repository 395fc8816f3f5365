"""msgpack with numpy arrays as an extension type, decoded without a numpy copy.

Array extension (code ``ARRAY_EXT`` = 1), data layout::

    u8 len(dtype) | dtype str (ASCII, e.g. "<f8") | u8 ndim | ndim x u64le dims
    | zero padding to a multiple of 8 | raw little-endian C-order bytes

On decode an array is an ``np.ndarray`` over the extension's payload bytes: no
copy by numpy, **read-only** (``.copy()`` before mutating) and 8-byte aligned
(so numpy takes its fast paths). A header seen before is looked up, not parsed
(one Python call per array on the hot path). msgpack's C unpacker hands the
extension payload over as one ``bytes`` object (one memcpy inside msgpack); a
pure-Python walker that viewed the Zenoh payload directly was measured at
150 µs for a 6-camera frame against 8 µs for the C unpacker, so the C unpacker
it is. ``bin`` values decode as ``bytes``.

Only bool/int/uint/float dtypes travel (never ``object``), so a hostile payload
cannot make the decoder build Python objects. Every malformation raises
:class:`WireError` with a one-line reason.
"""

from __future__ import annotations

import math
import re
import struct
import threading
from typing import Any

import msgpack
import numpy as np

ARRAY_EXT = 1
MAX_NDIM = 8
_ALLOWED_KINDS = frozenset("biuf")
_DTYPE_RE = re.compile(rb"[<|][biuf][1-9][0-9]?")
_U64 = struct.Struct("<Q")
# Headers repeat (calibration is always 3x3/4x4, boxes vary only in N): parse once.
_CACHE_SIZE = 4096
_PACK_CACHE: dict[tuple[np.dtype, tuple[int, ...]], bytes] = {}
_UNPACK_CACHE: dict[bytes, tuple[np.dtype, tuple[int, ...], int]] = {}

__all__ = ["ARRAY_EXT", "WireError", "pack", "unpack"]


class WireError(ValueError):
    """The bytes are not a well-formed payload."""


def _header_len(dlen: int, ndim: int) -> int:
    raw = 1 + dlen + 1 + 8 * ndim
    return (raw + 7) // 8 * 8


# ExtType.__new__ is Python code re-checking what we just built: make the tuple directly.
_new_ext = tuple.__new__
_ExtType = msgpack.ExtType


def _array_ext(arr: np.ndarray) -> msgpack.ExtType:
    dt = arr.dtype
    key = (dt, arr.shape)  # dtypes hash and compare by value ("=f8" == "<f8" here)
    head = _PACK_CACHE.get(key)  # a hit also means dtype and ndim were checked before
    if head is None:
        if dt.kind not in _ALLOWED_KINDS:
            raise TypeError(f"arrays of dtype {dt} cannot travel (bool/int/uint/float only)")
        if arr.ndim > MAX_NDIM:
            raise TypeError(f"arrays of more than {MAX_NDIM} dimensions cannot travel")
        if dt.str[0] == ">":
            return _array_ext(arr.astype(dt.newbyteorder("<")))
        head = _make_header(dt.str, arr.shape)
        if len(_PACK_CACHE) >= _CACHE_SIZE:
            _PACK_CACHE.clear()
        _PACK_CACHE[key] = head
    if not arr.size:
        return _new_ext(_ExtType, (ARRAY_EXT, head))
    buf = arr.data
    if not buf.c_contiguous:
        buf = np.ascontiguousarray(arr).data
    # One allocation: join copies straight from the array's buffer (head + tobytes()
    # made two large allocations, and the allocator's trim/grow cost 100 µs at 230 kB).
    return _new_ext(_ExtType, (ARRAY_EXT, b"".join((head, buf))))


def _make_header(dstr: str, shape: tuple[int, ...]) -> bytes:
    d = dstr.encode("ascii")
    head = bytearray(_header_len(len(d), len(shape)))
    head[0] = len(d)
    head[1 : 1 + len(d)] = d
    head[1 + len(d)] = len(shape)
    for i, dim in enumerate(shape):
        _U64.pack_into(head, 2 + len(d) + 8 * i, dim)
    return bytes(head)


def _default(obj: Any) -> Any:
    """msgpack hook for numpy arrays and scalars (Boxes fields, np.int64 counters)."""
    if isinstance(obj, np.ndarray):
        return _array_ext(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, memoryview):
        return obj.tobytes()
    raise TypeError(f"cannot encode {type(obj).__name__} on the wire")


_local = threading.local()


def pack(obj: Any) -> bytes:
    """Encode dicts, lists, str, int, float, bool, None, bytes and numpy arrays.

    Uses one msgpack ``Packer`` per thread: ``packb`` allocates a fresh 1 MB
    buffer per call, and its page faults made a 260 kB detections message cost
    300 µs instead of 40 µs.
    """
    packer = getattr(_local, "packer", None)
    if packer is None:
        packer = _local.packer = msgpack.Packer(default=_default, use_bin_type=True)
    try:
        return packer.pack(obj)
    except BaseException:
        packer.reset()  # a failed pack leaves partial output in the buffer
        raise


def _ext_hook(code: int, data: bytes) -> np.ndarray:
    if code != ARRAY_EXT:
        raise WireError(f"unknown msgpack extension type {code}")
    # Fast path, one Python call per array: a header seen before (the cache key is
    # the header itself, so a hit is a header that parsed) and the right byte count.
    n = len(data)
    if n > 1 and n > 1 + data[0]:
        hlen = (9 + data[0] + 8 * data[1 + data[0]]) // 8 * 8
        parsed = _UNPACK_CACHE.get(data[:hlen])  # shorter if truncated: never a key
        if parsed is not None and n - hlen == parsed[2]:
            return np.ndarray(parsed[1], parsed[0], buffer=data, offset=hlen)
    return _array_from_ext(memoryview(data))


def _array_from_ext(data: memoryview) -> np.ndarray:
    n = len(data)
    dlen = data[0] if n else 0
    if n < 2 + dlen:
        raise WireError("array extension shorter than its header")
    hlen = _header_len(dlen, data[1 + dlen])
    if n < hlen:
        raise WireError("array extension truncated in its shape")
    key = data[:hlen].tobytes()
    parsed = _UNPACK_CACHE.get(key)
    if parsed is None:
        parsed = _parse_header(key, dlen)
        if len(_UNPACK_CACHE) >= _CACHE_SIZE:
            _UNPACK_CACHE.clear()
        _UNPACK_CACHE[key] = parsed
    dtype, shape, nbytes = parsed
    if n - hlen != nbytes:
        raise WireError(f"array {dtype.str}{shape} needs {nbytes} bytes, has {n - hlen}")
    return np.ndarray(shape, dtype, buffer=data, offset=hlen)  # a view, one numpy call


def _parse_header(head: bytes, dlen: int) -> tuple[np.dtype, tuple[int, ...], int]:
    raw = head[1 : 1 + dlen]
    # Match before np.dtype ever sees it: numpy parses some dtype strings with ast.
    if not _DTYPE_RE.fullmatch(raw):
        raise WireError(f"array dtype {raw!r} not allowed (little-endian bool/int/uint/float)")
    dstr = raw.decode("ascii")
    try:
        dtype = np.dtype(dstr)
    except (TypeError, ValueError):
        raise WireError(f"array dtype {dstr!r} is not a numpy dtype") from None
    if dtype.kind not in _ALLOWED_KINDS or dtype.str != dstr:
        raise WireError(f"array dtype {dstr!r} not allowed (little-endian bool/int/uint/float)")
    ndim = head[1 + dlen]
    if ndim > MAX_NDIM:
        raise WireError(f"array has {ndim} dimensions, at most {MAX_NDIM} allowed")
    shape = tuple(_U64.unpack_from(head, 2 + dlen + 8 * i)[0] for i in range(ndim))
    if any(head[2 + dlen + 8 * ndim :]):
        raise WireError("array header padding is not zero")
    return dtype, shape, math.prod(shape) * dtype.itemsize


def unpack(payload: bytes | bytearray | memoryview) -> Any:
    """Decode exactly one msgpack object (no trailing bytes), arrays as read-only views."""
    try:
        return msgpack.unpackb(payload, ext_hook=_ext_hook, raw=False, strict_map_key=True)
    except WireError:
        raise
    except msgpack.ExtraData as exc:
        raise WireError(f"{len(exc.extra)} trailing bytes after the message") from None
    except (ValueError, TypeError, msgpack.UnpackException, RecursionError) as exc:
        # msgpack raises ValueError subclasses (FormatError, StackError, truncated
        # data) and TypeError for non-bytes payloads; first line of its message only.
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise WireError(f"not a msgpack payload: {reason}") from None
