"""What the decoder fuzzer (tests/test_fuzz.py) shares: its Hypothesis profiles, value
strategies for JSON, YAML and msgpack documents, and the tally of outcomes.

Profiles bound every fuzz test in examples and in time, so the normal test suite (and CI)
runs them: `ci` (the default) tries a few hundred inputs per decoder; `deep`
(``LASP_FUZZ_PROFILE=deep``) twenty times as many, for a hunt by hand; `noshrink` stops
at the first failure unshrunk (checking a mutant). The deadline is per
example and generous (the CI machine is shared and loaded): a decoder that takes seconds
on one small input is a hang in the making, and Hypothesis reports it.
"""

from __future__ import annotations

import copy
import json
import os
from collections import Counter
from collections.abc import Callable
from datetime import timedelta
from typing import Any

import numpy as np
from hypothesis import HealthCheck, Phase, settings
from hypothesis import strategies as st

settings.register_profile(
    "ci", max_examples=150, deadline=timedelta(seconds=5), derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    print_blob=True, database=None,
)
settings.register_profile(
    "deep", max_examples=3000, deadline=timedelta(seconds=5),
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    print_blob=True,
)
settings.register_profile(  # a mutant check: fail fast, without shrinking the input
    "noshrink", parent=settings.get_profile("ci"),
    phases=[Phase.explicit, Phase.reuse, Phase.generate],
)
settings.load_profile(os.environ.get("LASP_FUZZ_PROFILE", "ci"))

def examples(n: int) -> int:
    """`n` examples under the ci profile, scaled with the profile loaded (deep: 20x)."""
    return max(1, n * settings.default.max_examples // 150)


# -- outcomes -------------------------------------------------------------------------------

# decoder -> Counter(tried, accepted, errors, drops): printed by the fuzz module at its end,
# and written as JSON to $LASP_FUZZ_COUNTS when set (the figures the note asks for)
TALLY: dict[str, Counter] = {}


def judge(decoder: str, call: Callable[[], Any], errors: type[BaseException] | tuple) -> Any:
    """Run one decode; a documented error is an outcome, anything else fails the example.

    Returns what the decoder returned (None after a documented error), so the caller can
    hold an accepted value to the decoder's own promises.
    """
    tally = TALLY.setdefault(decoder, Counter())
    tally["tried"] += 1
    try:
        out = call()
    except errors as exc:
        tally["errors"] += 1
        text = str(exc)
        assert text and "\n" not in text.strip(), f"not a one-line reason: {text!r}"
        return None
    tally["accepted"] += 1
    return out


def count(decoder: str, what: str, n: int = 1) -> None:
    TALLY.setdefault(decoder, Counter())[what] += n


def write_tally() -> None:
    path = os.environ.get("LASP_FUZZ_COUNTS")
    if path:
        with open(path, "w") as f:
            json.dump({k: dict(v) for k, v in sorted(TALLY.items())}, f, indent=1)


# -- value strategies ---------------------------------------------------------------------

_KEYS = st.text(st.characters(codec="utf-8"), max_size=12)
_INTS = st.one_of(st.integers(-(2**70), 2**70), st.sampled_from([0, 1, -1, 2**63, 2**64, 10**400]))
_FLOATS = st.floats(allow_nan=True, allow_infinity=True)

json_scalars = st.one_of(st.none(), st.booleans(), _INTS, _FLOATS,
                         st.text(st.characters(codec="utf-8"), max_size=20))
json_values = st.recursive(
    json_scalars,
    lambda kids: st.one_of(st.lists(kids, max_size=5), st.dictionaries(_KEYS, kids, max_size=5)),
    max_leaves=20,
)


def _arrays() -> st.SearchStrategy[np.ndarray]:
    from hypothesis.extra import numpy as hnp

    dtypes = st.sampled_from([np.float64, np.int64, np.float32, np.int32, np.uint8, np.bool_])
    return hnp.arrays(dtypes, hnp.array_shapes(min_dims=0, max_dims=5, min_side=0, max_side=4))


_plain_scalars = json_scalars.filter(lambda x: not (isinstance(x, int) and abs(x) >= 2**63))
plain_values = st.recursive(  # JSON-like values msgpack can pack (64-bit integers)
    _plain_scalars,
    lambda kids: st.one_of(st.lists(kids, max_size=5), st.dictionaries(_KEYS, kids, max_size=5)),
    max_leaves=12,
)
msgpack_scalars = st.one_of(_plain_scalars, st.binary(max_size=40), _arrays())
msgpack_values = st.recursive(
    msgpack_scalars,
    lambda kids: st.one_of(st.lists(kids, max_size=5), st.dictionaries(_KEYS, kids, max_size=5)),
    max_leaves=12,
)


@st.composite
def mutated(draw: st.DrawFn, doc: dict, values: st.SearchStrategy = json_values,
            extra_keys: list[str] | None = None) -> dict:
    """`doc` (a valid document) with one to three of its keys (nested ones too) replaced
    by any value, deleted, or a key added: inputs near the valid ones, where checks are
    most likely to be missing."""
    doc = copy.deepcopy(doc)

    def paths(d: Any, prefix: tuple = ()) -> list[tuple]:
        out = []
        if isinstance(d, dict):
            for k, v in d.items():
                out.append((*prefix, k))
                out += paths(v, (*prefix, k))
        elif isinstance(d, list):
            for i, v in enumerate(d):
                out.append((*prefix, i))
                out += paths(v, (*prefix, i))
        return out

    for _ in range(draw(st.integers(1, 3))):
        where = paths(doc)
        action = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
        if action == "add" or not where:
            key = draw(st.sampled_from(extra_keys) if extra_keys else _KEYS)
            doc[key] = draw(values)
            continue
        path = draw(st.sampled_from(where))
        parent = doc
        for p in path[:-1]:
            parent = parent[p]
        if action == "delete":
            del parent[path[-1]]
        else:
            parent[path[-1]] = draw(values)
    return doc


@st.composite
def damaged_bytes(draw: st.DrawFn, good: bytes) -> bytes:
    """`good` truncated, with bytes flipped, inserted or cut out."""
    b = bytearray(good)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "insert", "cut", "truncate"]))
        i = draw(st.integers(0, max(len(b) - 1, 0)))
        if op == "flip" and b:
            b[i] ^= draw(st.integers(1, 255))
        elif op == "insert":
            b[i:i] = draw(st.binary(min_size=1, max_size=8))
        elif op == "cut" and b:
            del b[i : i + draw(st.integers(1, 8))]
        elif op == "truncate":
            del b[i:]
    return bytes(b)


def nested(depth: int, open_: str = "[", close: str = "]") -> str:
    """A document nested `depth` deep: parsers that recurse run out of stack on it."""
    return open_ * depth + close * depth
