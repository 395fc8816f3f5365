"""The wire format is pinned: the same message gives the same bytes, release after release.

`tests/data/wire_pins.json` holds the SHA-256 of `messages.encode` for every sample
message of `helpers.messages` (one of each kind and its variants), written once from
the contract as it stood. A refactor that changes one byte of any payload fails here,
so an outside client written from the old contract keeps decoding every run.

The rule for changing the wire (shared/messages/fields.py `Msg`, docs/architecture.md
section 5), which the tests below hold:
- adding an optional field needs no version bump: the field goes in its kind's `ADDED`
  set with a default, is written only when it differs from it, so every pinned sample
  (which leaves it at its default) keeps its bytes and this file does not change; an
  older receiver ignores the key and reads the newer sender's messages;
- changing or removing a field, or adding one that is not ADDED, bumps
  `messages.SCHEMA_VERSION` and rewrites the file with `python tests/test_wire_pin.py
  --write` (FIRST_FIELDS below then follows the new version).
"""

from __future__ import annotations

import hashlib
import json
import sys
from dataclasses import MISSING, dataclass, fields
from pathlib import Path
from typing import ClassVar

import pytest
from helpers.messages import all_messages, make_frame

from lasp.shared import messages as m

PINS = Path(__file__).parent / "data" / "wire_pins.json"


def digests() -> dict[str, str]:
    """`<position>:<kind>` -> SHA-256 of the encoded sample."""
    return {f"{i:02d}:{type(msg).__name__}": hashlib.sha256(m.encode(msg)).hexdigest()
            for i, msg in enumerate(all_messages())}


def test_every_sample_message_encodes_to_its_pinned_bytes() -> None:
    pinned = json.loads(PINS.read_text())
    assert pinned["schema_version"] == m.SCHEMA_VERSION
    assert digests() == pinned["sha256"]


def test_the_pinned_bytes_decode_to_the_same_message() -> None:
    for msg in all_messages():
        payload = m.encode(msg)
        assert m.encode(m.decode(payload)) == payload


# Each kind's fields in schema version 1, as pinned. A field not here is an added one.
FIRST_FIELDS = {
    "frame": ("run", "scene", "index", "t", "wall", "channels", "jpegs", "cam_t", "intrinsic",
              "sensor_to_ego", "ego_to_global", "last", "sample_token"),
    "tick": ("scene", "index", "t", "wall", "last"),
    "detections": ("worker", "seq", "detector", "scene", "index", "t0", "w_frame", "w_recv",
                   "w_start", "w_end", "boxes", "info"),
    "stream": ("method", "scene", "index", "t", "wall", "boxes", "t0", "seq", "worker"),
    "control": ("op", "sender", "wall", "counts", "reason"),
    "clock_probe": ("t1",),
    "clock": ("t1", "t2", "t3", "w0", "t0", "rate"),
    # the simulated clock's barrier (kinds added under version 1: only a simulated run sends
    # them, so no receiver of a wall-clock run ever meets one)
    "advance": ("at", "k", "counts", "end"),
    "done": ("sender", "at", "k", "sent", "wake"),
}


@pytest.mark.parametrize("kind", sorted(m.KINDS))
def test_a_field_added_without_a_version_bump_is_optional_and_declared_added(kind: str) -> None:
    """Under schema version 1 a kind keeps its first fields, in order, and any other field
    is an optional one in its ADDED set (else: bump the version, rewrite the pins)."""
    assert m.SCHEMA_VERSION == 1, "a new version: record its fields in FIRST_FIELDS"
    cls = m.KINDS[kind]
    names = tuple(f.name for f in fields(cls))
    first = FIRST_FIELDS[kind]
    assert names[:len(first)] == first, f"{kind}: a first-version field changed"
    for f in fields(cls)[len(first):]:
        assert f.name in cls.ADDED, f"{kind}.{f.name}: not ADDED (or bump SCHEMA_VERSION)"
        assert f.default is not MISSING or f.default_factory is not MISSING, f.name


@dataclass(frozen=True, slots=True)
class NewerTick(m.Tick):
    """A tick of a newer sender: one optional field more."""

    note: str = ""
    ADDED: ClassVar[frozenset[str]] = frozenset({"note"})


@dataclass(frozen=True, slots=True, eq=False)
class NewerFrame(m.Frame):
    """A frame of a newer sender (the frame's to_wire is spelled out, so it is its own case)."""

    exposure_us: int = 0
    ADDED: ClassVar[frozenset[str]] = frozenset({"exposure_us"})


def test_a_newer_senders_optional_field_left_at_its_default_sends_the_old_bytes() -> None:
    tick = m.Tick(scene="scene-0061", index=7, t=1, wall=2, last=True)
    assert m.encode(NewerTick(scene="scene-0061", index=7, t=1, wall=2, last=True)) == (
        m.encode(tick))
    frame = make_frame()
    newer = NewerFrame(**{f.name: getattr(frame, f.name) for f in fields(m.Frame)})
    assert m.encode(newer) == m.encode(frame)


def test_an_older_receiver_reads_a_newer_senders_message_with_the_field_set() -> None:
    tick = m.Tick(scene="scene-0061", index=7, t=1, wall=2, last=True)
    payload = m.encode(NewerTick(scene="scene-0061", index=7, t=1, wall=2, last=True,
                                 note="from a newer sender"))
    assert payload != m.encode(tick)  # the field is on the wire
    assert m.decode(payload, m.Tick) == tick  # and this build's Tick ignores it
    frame = make_frame()
    newer = NewerFrame(**{f.name: getattr(frame, f.name) for f in fields(m.Frame)},
                       exposure_us=5000)
    assert m.encode(newer) != m.encode(frame)
    got = m.decode(m.encode(newer), m.Frame)
    assert m.encode(got) == m.encode(frame)


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    PINS.write_text(json.dumps({"schema_version": m.SCHEMA_VERSION, "sha256": digests()},
                               indent=1) + "\n")
