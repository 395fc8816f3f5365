"""Message schema: round trips, view decoding, and every kind of malformed input."""

from __future__ import annotations

import contextlib
import dataclasses

import msgpack
import numpy as np
import pytest
from helpers.messages import T, W, all_messages, make_boxes, make_detections, make_frame

from lasp.shared import messages as m
from lasp.shared.boxes import Boxes
from lasp.shared.messages import wire
from lasp.shared.messages.boxes import boxes_from_wire, boxes_to_wire
from lasp.shared.messages.fields import Msg
from lasp.shared.messages.frame import MAX_CAMERAS


def assert_same(a, b) -> None:
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, Boxes):
            for g in dataclasses.fields(x):
                u, v = getattr(x, g.name), getattr(y, g.name)
                if isinstance(u, np.ndarray):
                    np.testing.assert_array_equal(u, v)
                    assert u.dtype == v.dtype
                else:
                    assert u == v
        elif isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y)
            assert x.dtype == y.dtype
        else:
            assert x == y, f.name


# -- round trips -----------------------------------------------------------------------------


@pytest.mark.parametrize("msg", all_messages(), ids=lambda x: type(x).__name__)
def test_round_trip_every_kind(msg):
    payload = m.encode(msg)
    assert isinstance(payload, bytes)
    back = m.decode(payload)
    assert_same(msg, back)
    assert m.decode(memoryview(payload), type(msg)).KIND == msg.KIND
    assert m.decode(bytearray(payload)).KIND == msg.KIND


def test_payload_is_a_plain_msgpack_map():
    raw = msgpack.unpackb(m.encode(make_detections()), ext_hook=lambda code, data: (code, data))
    assert raw["v"] == m.SCHEMA_VERSION and raw["kind"] == "detections"
    code, data = raw["boxes"]["center"]
    assert code == wire.ARRAY_EXT and data[1:4] == b"<f8"


def test_decoded_arrays_are_read_only_views():
    f = m.decode(m.encode(make_frame()), m.Frame)
    d = m.decode(m.encode(make_detections()), m.Detections)
    for arr in (f.intrinsic, f.ego_to_global, f.cam_t, d.boxes.center, d.boxes.traj, d.boxes.label):
        assert not arr.flags.owndata  # a view: numpy did not copy
        assert not arr.flags.writeable
        assert arr.flags.aligned and arr.flags.c_contiguous
    with pytest.raises(ValueError):
        d.boxes.center[0, 0] = 1.0
    assert d.boxes.center.copy().flags.writeable


def test_frame_camera_views():
    f = m.decode(m.encode(make_frame(cams=3)), m.Frame)
    cams = f.cameras
    assert [c.channel for c in cams] == ["CAM_0", "CAM_1", "CAM_2"]
    assert cams[2].t == T + 2000
    assert cams[1].jpeg.startswith(b"\xff\xd8")
    assert np.shares_memory(cams[1].ego_to_global, f.ego_to_global)


def test_wire_arrays_of_every_allowed_kind():
    for arr in (np.zeros((0, 3)), np.arange(6, dtype=">i4").reshape(2, 3), np.eye(3)[:, :2],
                np.array(True), np.arange(24.0).reshape(2, 3, 4).transpose(2, 0, 1),
                np.zeros(5, np.uint8), np.ones((2, 2), np.float32)):
        back = wire.unpack(wire.pack({"a": arr}))["a"]
        np.testing.assert_array_equal(back, arr)
        assert back.dtype == arr.dtype.newbyteorder("<") and back.dtype.byteorder != ">"


def test_encode_converts_numpy_scalars():
    tick = m.Tick(scene="s", index=np.int64(2), t=np.int64(T), wall=np.int64(W),
                  last=np.bool_(True))
    assert type(tick.index) is int and type(tick.last) is bool
    assert m.decode(m.encode(tick)).t == T


# -- malformed input: always MessageError ----------------------------------------------------


def raw_payload(msg, **changes) -> bytes:
    d = msg.to_wire()
    for k, v in changes.items():
        if v is _DELETE:
            del d[k]
        else:
            d[k] = v
    return wire.pack(d)


_DELETE = object()


def test_random_bytes_raise_message_error():
    rng = np.random.default_rng(7)
    for n in [0, 1, 2, 3, 8, 100, 5000]:
        for _ in range(50):
            with pytest.raises(m.MessageError):
                m.decode(rng.bytes(n))


@pytest.mark.parametrize("msg", all_messages(), ids=lambda x: type(x).__name__)
def test_every_truncation_raises(msg):
    payload = m.encode(msg)
    step = max(1, len(payload) // 400)
    for cut in range(0, len(payload), step):
        with pytest.raises(m.MessageError):
            m.decode(payload[:cut])


def test_bit_flips_never_raise_anything_else():
    rng = np.random.default_rng(3)
    payloads = [m.encode(x) for x in all_messages()]
    for _ in range(3000):
        p = bytearray(payloads[rng.integers(len(payloads))])
        for _ in range(rng.integers(1, 4)):
            i = rng.integers(len(p))
            p[i] ^= 1 << rng.integers(8)
        with contextlib.suppress(m.MessageError):  # a flip may leave a valid message
            m.decode(bytes(p))


def test_trailing_bytes_and_non_map():
    ok = m.encode(m.ClockProbe(t1=W))
    with pytest.raises(m.MessageError, match="trailing"):
        m.decode(ok + b"\x00")
    for top in ([1, 2], "frame", 5, None):
        with pytest.raises(m.MessageError, match="not a map"):
            m.decode(msgpack.packb(top))
    with pytest.raises(m.MessageError):
        m.decode("not bytes")  # type: ignore[arg-type]


@pytest.mark.parametrize("version", [0, 2, "1", None, True, _DELETE])
def test_wrong_version(version):
    with pytest.raises(m.MessageError, match="schema version"):
        m.decode(raw_payload(m.ClockProbe(t1=W), v=version))


def test_wrong_or_unexpected_kind():
    with pytest.raises(m.MessageError, match="unknown message kind"):
        m.decode(raw_payload(m.ClockProbe(t1=W), kind="frames"))
    with pytest.raises(m.MessageError, match="where 'frame' was expected"):
        m.decode(m.encode(m.ClockProbe(t1=W)), m.Frame)
    assert m.decode(m.encode(m.ClockProbe(t1=W)), (m.Frame, m.ClockProbe)).t1 == W


@pytest.mark.parametrize("field", ["scene", "t", "wall", "index"])
def test_missing_field(field):
    with pytest.raises(m.MessageError, match=f"missing field '{field}'"):
        m.decode(raw_payload(m.Tick(scene="s", index=1, t=T, wall=W), **{field: _DELETE}))


def test_optional_fields_may_be_absent_and_extra_keys_are_ignored():
    p = raw_payload(m.Tick(scene="s", index=1, t=T, wall=W), last=_DELETE, future_field=[1, 2])
    assert m.decode(p).last is False


def test_wrong_dtype_and_shape_of_boxes():
    det = make_detections()
    good = det.to_wire()

    def with_box(**arrs):
        d = dict(good)
        d["boxes"] = {**good["boxes"], **arrs}
        return wire.pack(d)

    cases = {
        "dtype float32": with_box(center=good["boxes"]["center"].astype(np.float32)),
        "label float": with_box(label=good["boxes"]["label"].astype(np.float64)),
        "shape": with_box(center=np.zeros((5, 2))),
        "length": with_box(score=np.zeros(4)),
        "not array": with_box(yaw=[0.0] * 5),
        "traj partial": with_box(traj_prob=None),
        "traj modes": with_box(traj_prob=np.full((5, 5), 0.2)),
    }
    for name, payload in cases.items():
        with pytest.raises(m.MessageError):
            m.decode(payload)
            pytest.fail(name)


def test_bad_array_extensions():
    def ext(head: bytes, raw: bytes = b"") -> bytes:
        return wire.pack({"v": 1, "kind": "clock_probe", "t1": msgpack.ExtType(1, head + raw)})

    def head(dtype: bytes, *dims: int) -> bytes:
        h = bytes([len(dtype)]) + dtype + bytes([len(dims)]) + b"".join(
            d.to_bytes(8, "little") for d in dims)
        return h + b"\0" * (-len(h) % 8)

    bad = {
        "object dtype": ext(head(b"|O", 1), b"\0" * 8),
        "big endian": ext(head(b">f8", 1), b"\0" * 8),
        "not a dtype": ext(head(b"<zz", 1), b"\0" * 8),
        "size mismatch": ext(head(b"<f8", 3), b"\0" * 16),
        "huge shape": ext(head(b"<f8", 2**40, 2**40), b""),
        "truncated header": ext(b"\x03<f"),
        "unknown ext": wire.pack({"v": 1, "kind": "clock_probe", "t1": msgpack.ExtType(9, b"")}),
    }
    for name, payload in bad.items():
        with pytest.raises(m.MessageError):
            m.decode(payload)
            pytest.fail(name)


@pytest.mark.parametrize("change", [
    {"t": -5}, {"t": 2**63 - 1}, {"wall": 0}, {"index": "3"}, {"index": 1.5}, {"last": 1},
    {"scene": ""}, {"scene": 7},
])
def test_insane_tick_values(change):
    with pytest.raises(m.MessageError):
        m.decode(raw_payload(m.Tick(scene="s", index=1, t=T, wall=W), **change))


def test_insane_frame_values():
    f = make_frame(cams=2)
    w = f.to_wire()
    bad = [
        {"jpegs": [b"PNG..", w["jpegs"][1]]},
        {"jpegs": [w["jpegs"][0]]},
        {"channels": ["CAM_A", "CAM_A"]},
        {"channels": ["CAM A", "CAM_B"]},
        {"intrinsic": np.zeros((2, 4, 4))},
        {"ego_to_global": np.full((2, 4, 4), np.inf)},
        {"sensor_to_ego": np.full((2, 4, 4), np.nan)},
        {"cam_t": np.zeros(2, np.float64)},
        {"cam_t": np.array([-1, 5])},
        {"run": "a/b"},
    ]
    for change in bad:
        with pytest.raises(m.MessageError):
            m.decode(wire.pack({**w, **change}))
            pytest.fail(str(change))


def test_insane_box_values_at_construction():
    b = make_boxes(3)
    bad = [
        dataclasses.replace(b, score=np.array([0.5, 1.5, 0.1])),
        dataclasses.replace(b, center=np.array([[0, 0, np.nan]] * 3)),
        dataclasses.replace(b, label=np.array([0, 10, 1])),
        dataclasses.replace(b, attribute=np.array([-2, 0, 1])),
        dataclasses.replace(b, size=-b.size),
        dataclasses.replace(b, velocity=np.full((3, 2), np.inf)),
    ]
    for boxes in bad:
        with pytest.raises(m.MessageError):
            make_detections(boxes=boxes)
    nan_velocity = dataclasses.replace(b, velocity=np.full((3, 2), np.nan))  # as nuScenes GT
    make_detections(boxes=nan_velocity)


def test_insane_other_values():
    with pytest.raises(m.MessageError, match="out of order"):
        make_detections(w_start=W + 800)
    with pytest.raises(m.MessageError):
        make_detections(info={"nested": {"a": 1}})
    with pytest.raises(m.MessageError):
        make_detections(seq=-1)
    with pytest.raises(m.MessageError, match="both"):
        m.Stream(method="x", scene="s", index=0, t=T, wall=W, boxes=Boxes.empty(), t0=T)
    with pytest.raises(m.MessageError):
        m.Control(op="reboot", sender="x", wall=W)
    with pytest.raises(m.MessageError):
        m.Control(op="end_of_stream", sender="x", wall=W, counts={"frames": -1})
    with pytest.raises(m.MessageError):
        m.ClockReply(t1=W, t2=W, t3=W - 1)
    with pytest.raises(m.MessageError):
        m.ClockReply(t1=W, t2=W, t3=W, w0=W)
    with pytest.raises(m.MessageError):
        m.ClockReply(t1=W, t2=W, t3=W, w0=W, t0=0, rate=0.0)
    with pytest.raises(m.MessageError):
        m.encode("not a message")  # type: ignore[arg-type]


def test_boxes_wire_helpers():
    b = make_boxes(4, traj=True)
    w = boxes_to_wire(b)
    assert set(w) >= {"center", "traj", "traj_prob", "traj_times"}
    back = boxes_from_wire(wire.unpack(wire.pack(w)))
    np.testing.assert_array_equal(back.traj, b.traj)
    # float32 / int32 inputs are cast on the way out
    b32 = dataclasses.replace(b, center=b.center.astype(np.float32), label=b.label.astype(np.int32))
    assert boxes_to_wire(b32)["label"].dtype == np.int64
    with pytest.raises(m.MessageError):
        boxes_from_wire({"center": np.zeros((1, 3))})
    with_extra = dataclasses.replace(b, extra={"track_id": np.arange(4)})
    got = boxes_from_wire(wire.unpack(wire.pack(boxes_to_wire(with_extra))))
    np.testing.assert_array_equal(got.extra["track_id"], np.arange(4))


# -- the frame's hot path (inline checks) against the full checks ---------------------------


def _frame_cases() -> tuple[list[dict], list[dict]]:
    """Wire-map changes to a 2-camera frame: (ones every receiver must drop, ones it keeps)."""
    f = make_frame(cams=2)
    w = f.to_wire()
    j0, j1 = w["jpegs"]
    bad = [
        {"run": "a/b"}, {"run": ""}, {"run": "x" * 65}, {"run": 5}, {"run": ["r"]},
        {"scene": ""}, {"scene": "a\nb"}, {"scene": "s" * 257}, {"scene": 7},
        {"index": -1}, {"index": True}, {"index": 1.5}, {"index": "3"}, {"index": 2**62 + 1},
        {"t": -5}, {"t": 2**63 - 1}, {"wall": 0}, {"wall": None},
        {"last": 1}, {"last": None}, {"sample_token": "t\x00k"}, {"sample_token": 3},
        {"channels": ["CAM_A", "CAM_A"]}, {"channels": ["CAM A", "CAM_B"]},
        {"channels": ["CAM_A", 5]}, {"channels": ["CAM_A", ["x"]]}, {"channels": "CAM_A"},
        {"channels": [], "jpegs": [], "cam_t": np.zeros(0, np.int64),
         "intrinsic": np.zeros((0, 3, 3)), "sensor_to_ego": np.zeros((0, 4, 4)),
         "ego_to_global": np.zeros((0, 4, 4))},
        {"jpegs": [b"PNG..", j1]}, {"jpegs": [j0]}, {"jpegs": [j0, "text"]}, {"jpegs": j0},
        {"cam_t": np.zeros(2, np.float64)}, {"cam_t": np.array([-1, 5])},
        {"cam_t": np.zeros(3, np.int64)}, {"cam_t": np.zeros(2, np.int32)},
        {"intrinsic": np.zeros((2, 4, 4))}, {"intrinsic": np.zeros((2, 3, 3), np.float32)},
        {"intrinsic": [[0.0] * 3] * 3},
        {"ego_to_global": np.full((2, 4, 4), np.inf)},
        {"sensor_to_ego": np.full((2, 4, 4), np.nan)},
        {"sensor_to_ego": np.where(np.eye(4, dtype=bool), np.inf, 0.0)[None].repeat(2, 0)},
        {"ego_to_global": np.array([[[1e308] * 4] * 4] * 2)},  # sums to inf: absurd
    ]
    good = [
        {}, {"sample_token": ""}, {"last": True}, {"index": 0, "t": 0, "wall": 1},
        {"index": 2**62, "t": 2**62, "wall": 2**62},
        {"ego_to_global": np.full((2, 4, 4), -1e5)},
        {"extra_field": [1, 2]},
    ]
    return bad, good


def test_frame_checks_drop_every_insane_value_and_keep_the_sane():
    w = make_frame(cams=2).to_wire()
    bad, good = _frame_cases()
    for change in bad:
        with pytest.raises(m.MessageError):
            m.decode(wire.pack({**w, **change}))
            pytest.fail(str(change))
        with pytest.raises(m.MessageError):  # the sender finds it too
            m.Frame(**{k: v for k, v in {**w, **change}.items() if k not in ("v", "kind")})
            pytest.fail(str(change))
    for change in good:
        got = m.decode(wire.pack({**w, **change}), m.Frame)
        assert got._plainly_valid(), change  # plain values take the hot path


def test_frame_hot_path_never_accepts_what_the_full_checks_refuse():
    """_plainly_valid() True implies _check() passes and changes nothing."""
    w = make_frame(cams=2).to_wire()
    bad, good = _frame_cases()
    for change in bad + good:
        fields = {k: v for k, v in {**w, **change}.items() if k not in ("v", "kind", "extra_field")}
        f = object.__new__(m.Frame)
        for k, v in fields.items():
            object.__setattr__(f, k, tuple(v) if k in ("channels", "jpegs") and
                               isinstance(v, list) else v)
        if f._plainly_valid():
            before = {k: getattr(f, k) for k in fields}
            f._check()
            for k, v in before.items():  # the same objects (tuples rebuilt, equal)
                got = getattr(f, k)
                assert got is v or (type(got) is type(v) is tuple and got == v), (change, k)
            assert change in good, change


def test_frame_values_the_full_checks_normalise():
    f = make_frame(cams=3)
    kw = {k: getattr(f, k) for k in (x.name for x in dataclasses.fields(m.Frame))}
    odd = m.Frame(**{**kw, "index": np.int64(4), "last": np.bool_(True),
                     "jpegs": [bytearray(j) for j in f.jpegs], "channels": list(f.channels),
                     "intrinsic": np.asfortranarray(f.intrinsic),  # not C-contiguous: full checks
                     "ego_to_global": np.tile(f.ego_to_global, (1, 1, 2))[:, :, :4]})
    assert type(odd.index) is int and odd.index == 4 and odd.last is True
    assert all(type(j) is bytes for j in odd.jpegs) and type(odd.channels) is tuple
    back = m.decode(m.encode(odd), m.Frame)
    np.testing.assert_array_equal(back.intrinsic, f.intrinsic)
    np.testing.assert_array_equal(back.ego_to_global, f.ego_to_global)
    many = make_frame(cams=MAX_CAMERAS)
    assert m.decode(m.encode(many), m.Frame)._plainly_valid()
    with pytest.raises(m.MessageError, match="cameras"):
        make_frame(cams=MAX_CAMERAS + 1)


def test_frame_wire_conversion_matches_the_generic_one():
    f = make_frame(cams=4)
    special, generic = f.to_wire(), Msg.to_wire(f)
    assert list(special) == list(generic)  # same keys in the same order: the same bytes
    assert all(special[k] is generic[k] or special[k] == generic[k] for k in special)
    assert m.encode(f) == wire.pack(generic)
    d = wire.unpack(m.encode(f))
    assert_same(m.Frame.from_wire(d), Msg.from_wire.__func__(m.Frame, d))
    del d["cam_t"]
    with pytest.raises(m.MessageError, match="missing field 'cam_t'"):
        m.Frame.from_wire(d)


def test_array_header_cache_still_checks_the_byte_count():
    good = wire.pack({"a": np.arange(3, dtype=np.float64)})
    assert wire.unpack(good)["a"].tolist() == [0.0, 1.0, 2.0]  # the header is now cached
    raw = msgpack.unpackb(good, ext_hook=lambda code, data: data)["a"]
    for data in (raw[:-8], raw + b"\0" * 8, raw[:20], raw[:2]):
        with pytest.raises(wire.WireError):
            wire.unpack(msgpack.packb({"a": msgpack.ExtType(1, data)}))


def test_value_checks_read_every_dtype_right():
    """The small-array sums over raw memory must only ever see float64/int64 data."""
    b = make_boxes(3)
    for dt in (np.float32, np.float16, np.int32):
        center = b.center.astype(dt)
        make_detections(boxes=dataclasses.replace(b, center=center))  # finite: fine
        if np.issubdtype(dt, np.floating):
            center[1, 2] = np.nan
            with pytest.raises(m.MessageError, match="NaN"):
                make_detections(boxes=dataclasses.replace(b, center=center))
    big = make_boxes(400)  # past the small-array size: numpy does the sums
    make_detections(boxes=big)
    with pytest.raises(m.MessageError, match="NaN"):
        make_detections(boxes=dataclasses.replace(
            big, center=np.where(np.arange(1200).reshape(400, 3) == 777, np.inf, big.center)))
    strided = np.repeat(b.center, 2, axis=0)[::2]  # not C-contiguous
    with pytest.raises(m.MessageError, match="NaN"):
        make_detections(boxes=dataclasses.replace(b, yaw=np.array([0.0, np.nan, 1.0])[::1],
                                                  center=strided))
