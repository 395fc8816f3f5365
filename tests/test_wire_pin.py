"""The wire format is pinned: the same message gives the same bytes, release after release.

`tests/data/wire_pins.json` holds the SHA-256 of `messages.encode` for every sample
message of `helpers.messages` (one of each kind and its variants), written once from
the contract as it stood. A refactor that changes one byte of any payload fails here,
so an outside client written from the old contract keeps decoding every run. A change
of the wire on purpose bumps `messages.SCHEMA_VERSION` and rewrites the file with
`python tests/test_wire_pin.py --write`.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

from helpers.messages import all_messages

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


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    PINS.write_text(json.dumps({"schema_version": m.SCHEMA_VERSION, "sha256": digests()},
                               indent=1) + "\n")
