"""The decoder fuzzer (issue 33 item 4): every decoder of outside input, fed by Hypothesis.

Each decoder promises one documented error type for bad input (or, on the bus and in the
run log, a counted drop). These tests hold it to that: an input ends as a value the
decoder accepts, or as that error with a one-line reason; any other exception, a crash or
a hang (the per-example deadline, tests/helpers/fuzz.py) fails the test, and Hypothesis
shrinks it to the smallest such input. Inputs are both arbitrary (random bytes, text,
nesting deep enough to exhaust a recursive parser) and near-valid (a shipped document
with a few fields replaced, deleted or added, or its bytes damaged), which is where
checks go missing.

Bounded for CI by the `ci` profile (a few hundred examples per decoder, derandomized so
a run is repeatable); `LASP_FUZZ_PROFILE=deep` hunts longer by hand, and
`LASP_FUZZ_COUNTS=FILE` writes the tally of inputs tried, errors and drops.
"""

from __future__ import annotations

import copy
import json
import math
import struct
from pathlib import Path
from types import SimpleNamespace

import msgpack
import numpy as np
import pytest
import yaml
from helpers import fuzz
from helpers.fuzz import (
    damaged_bytes,
    json_values,
    judge,
    msgpack_values,
    mutated,
    nested,
    plain_values,
)
from helpers.messages import all_messages
from hypothesis import example, given, settings
from hypothesis import strategies as st

from lasp.experiment.grid import GridError, load_grid
from lasp.results import publish, records
from lasp.shared.bus.decoder import Decoder
from lasp.shared.messages import MessageError, decode, encode, wire
from lasp.shared.messages.fields import Msg
from lasp.shared.profiles import LatencyProfile, ProfileError, load_profile
from lasp.shared.scoring.framing import MAGIC, frame
from lasp.shared.scoring.ledger import detection_ledger
from lasp.shared.scoring.records import ALIVE_TOPIC, parse_records
from lasp.shared.scoring.runlog import META_TOPIC, LogHealth, LogTail, RunLogError, iter_log
from lasp.shared.training import TrainConfig, TrainConfigError

REPO = Path(__file__).resolve().parents[1]
# a hang the deadline does not catch ends here (scaled with the profile: deep tries 20x)
pytestmark = pytest.mark.timeout(fuzz.examples(120))

MESSAGES = all_messages()
PAYLOADS = [encode(m) for m in MESSAGES]
DEPTHS = st.sampled_from([3, 200, 5000, 200_000])


@pytest.fixture(scope="module", autouse=True)
def _tally():
    yield
    fuzz.write_tally()
    print("\nfuzz tally:", {k: dict(v) for k, v in sorted(fuzz.TALLY.items())})


def _unpacked(payload: bytes) -> dict:
    """A valid payload as plain, writable Python values (arrays copied out of the view)."""
    return copy.deepcopy(wire.unpack(payload))


# -- bus messages ---------------------------------------------------------------------------

def _near_valid_payload() -> st.SearchStrategy[bytes]:
    def one(i: int) -> st.SearchStrategy[bytes]:
        fields = _unpacked(PAYLOADS[i])
        keys = ["v", "kind", *fields]
        return mutated(fields, msgpack_values, keys).map(wire.pack)
    return st.integers(0, len(PAYLOADS) - 1).flatmap(one)


payloads = st.one_of(
    st.sampled_from(PAYLOADS),  # valid ones: the accepting path is held to its promise too
    st.binary(max_size=200),
    st.sampled_from(PAYLOADS).flatmap(damaged_bytes),
    _near_valid_payload(),
    msgpack_values.map(wire.pack),
    DEPTHS.map(lambda d: b"\x91" * d + b"\xc0"),  # lists nested d deep
)


@settings(max_examples=fuzz.examples(400))
@given(payload=payloads)
def test_a_bus_payload_decodes_to_a_valid_message_or_a_message_error(payload: bytes) -> None:
    msg = judge("bus messages", lambda: decode(payload), MessageError)
    if msg is not None:  # accepted: a message its sender could have built and sent
        assert isinstance(msg, Msg)
        again = decode(encode(msg))
        assert type(again) is type(msg)


class _Counter:
    def __init__(self) -> None:
        self.n = 0

    def labels(self, **_: str) -> _Counter:
        return self

    def inc(self) -> None:
        self.n += 1


@settings(max_examples=fuzz.examples(300))
@given(payload=payloads)
def test_the_bus_drops_and_counts_a_bad_sample_and_passes_a_good_one(payload: bytes) -> None:
    received, malformed = _Counter(), _Counter()
    dec = Decoder(received, malformed, None, key="lasp/run1/detections/w0")
    sample = SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: payload),
                             key_expr="lasp/run1/detections/w0")
    msg = judge("bus samples", lambda: dec(sample), ())
    if msg is None:
        fuzz.count("bus samples", "drops")
    assert malformed.n == (1 if msg is None else 0)  # every drop counted, no good one
    assert received.n == 1


# -- the run log ------------------------------------------------------------------------------

_TOPICS = st.sampled_from([META_TOPIC, ALIVE_TOPIC, "lasp/run1/ticks", "lasp/run1/detections/w0",
                           "lasp/run1/stream/kalman", "lasp/run1/control", "elsewhere", ""])
_record_payloads = st.one_of(
    st.sampled_from(PAYLOADS), payloads,
    msgpack_values.map(wire.pack),
    st.fixed_dictionaries({"service": plain_values, "up": plain_values}).map(msgpack.packb),
    st.dictionaries(st.text(max_size=8), plain_values, max_size=4).map(msgpack.packb),
    plain_values.map(msgpack.packb),
)
_walls = st.one_of(st.integers(0, 2**63 - 1), st.integers(-(2**63), -1))


def _legacy(wall: int, topic: str, payload: bytes) -> bytes:
    body = msgpack.packb([wall, topic, payload], use_bin_type=True)
    return struct.pack("<I", len(body)) + body


_chunks = st.one_of(
    st.builds(frame, _walls, _TOPICS, _record_payloads),
    st.builds(frame, _walls, _TOPICS, _record_payloads).flatmap(damaged_bytes),
    st.builds(_legacy, _walls, _TOPICS, _record_payloads),
    st.binary(max_size=40),
    st.binary(max_size=16).map(lambda b: MAGIC + b),
)


@given(chunks=st.lists(_chunks, max_size=8))
def test_a_run_log_reads_as_records_and_counted_damage_or_a_run_log_error(
        chunks: list[bytes], tmp_path_factory: pytest.TempPathFactory) -> None:
    path = tmp_path_factory.mktemp("log") / "run.log"
    path.write_bytes(b"".join(chunks))
    health = LogHealth()
    run = judge("run log", lambda: parse_records(iter_log(path, health)), RunLogError)
    if run is not None:
        assert isinstance(run.meta, dict)
        fuzz.count("run log", "drops", health.skipped + sum(run.malformed.values()))
        report = {"log": {"received": {"detections": len(run.detections)}},
                  "workers": {"w": {"frames_processed": len(run.detections)}}}
        assert detection_ledger(path, report).logged >= len(run.detections)
    tail = LogTail(path)  # the live scorer's reader: never raises on what it finds
    assert len(tail.read_new()) == (0 if run is None else health.records)


# -- result records (bench/results, docs/results) ------------------------------------------

BENCH_RECORD = json.loads((REPO / "bench/results/bench_compensator.json").read_text())
EXPERIMENT_RECORD = json.loads((REPO / "docs/results/paper_table4.json").read_text())


def _text_of(doc: object) -> str:
    return json.dumps(doc, ensure_ascii=False)


def _files(valid: dict) -> st.SearchStrategy[str | bytes]:
    """A file's contents: the valid document mutated, any JSON, any text or bytes, nesting."""
    return st.one_of(
        mutated(valid).map(_text_of), mutated(valid).map(_text_of),
        json_values.map(_text_of), st.text(max_size=100), st.binary(max_size=100),
        DEPTHS.map(nested), DEPTHS.map(lambda d: nested(d, '{"a":', "}").replace("{}", "1")),
    )


def _write(path: Path, content: str | bytes) -> Path:
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return path


@given(content=_files(BENCH_RECORD))
def test_a_bench_record_makes_a_table_or_a_record_error(
        content: str | bytes, tmp_path_factory: pytest.TempPathFactory) -> None:
    folder = tmp_path_factory.mktemp("records")
    _write(folder / "x.json", content)
    table = judge("bench records", lambda: records.bench_table(records.load_records(folder)),
                  records.RecordError)
    assert table is None or table.startswith("| benchmark")


@given(content=_files(EXPERIMENT_RECORD))
def test_an_experiment_record_makes_a_page_or_a_publish_error(
        content: str | bytes, tmp_path_factory: pytest.TempPathFactory) -> None:
    folder = tmp_path_factory.mktemp("results")
    _write(folder / "x.json", content)
    page = judge("experiment records", lambda: publish.render(folder, folder.parent / "r.md"),
                 publish.PublishError)
    assert page is None or page.startswith("# Results")


# -- latency profiles ---------------------------------------------------------------------------

ORIN = json.loads((REPO / "deploy/profiles/orin.json").read_text())
EMPIRICAL = {"name": "e", "median_ms": 100.0, "sigma": 0.1, "min_ms": 50.0, "max_ms": 300.0,
             "quantiles_ms": [50.0, 80.0, 100.0, 150.0, 300.0]}


@given(content=st.one_of(_files(ORIN), _files(EMPIRICAL)))
def test_a_profile_file_loads_as_a_sane_profile_or_a_profile_error(
        content: str | bytes, tmp_path_factory: pytest.TempPathFactory) -> None:
    path = _write(tmp_path_factory.mktemp("prof") / "p.json", content)
    prof = judge("profiles", lambda: load_profile(str(path)), ProfileError)
    if prof is not None:  # accepted: every figure a number a worker can pad to
        assert isinstance(prof, LatencyProfile)
        figures = [prof.median_ms, prof.sigma, prof.min_ms, prof.max_ms, *prof.quantiles_ms]
        assert all(isinstance(x, float) and math.isfinite(x) for x in figures), prof
        draws = np.asarray(prof.sample_ms(np.random.default_rng(0), 16))
        assert np.isfinite(draws).all()


# -- training configs -------------------------------------------------------------------------

SMOKE = json.loads((REPO / "deploy/train/smoke.json").read_text())


@given(content=st.one_of(_files(SMOKE), mutated(SMOKE).map(lambda d: yaml.safe_dump(d))),
       as_yaml=st.booleans(),
       extends=st.sampled_from(["", "parent.json", "missing.json", "self.json", 5]))
@example(  # found by the deep profile: ZeroDivisionError out of ModelConfig's checks
    content=json.dumps({**SMOKE, "model": {**SMOKE["model"], "num_heads": 0}}),
    as_yaml=False, extends="")
def test_a_training_config_loads_or_raises_a_train_config_error(
        content: str | bytes, as_yaml: bool, extends: object,
        tmp_path_factory: pytest.TempPathFactory) -> None:
    folder = tmp_path_factory.mktemp("train")
    (folder / "parent.json").write_text(json.dumps(SMOKE))
    name = "self.yaml" if as_yaml else "self.json"
    path = _write(folder / name, content)
    if extends and isinstance(content, str):  # a chain: this file over a parent (or itself)
        try:
            doc = json.loads(content)
        except (ValueError, RecursionError):
            doc = None
        if isinstance(doc, dict):
            doc["extends"] = extends
            path.write_text(json.dumps(doc))
    cfg = judge("training configs", lambda: TrainConfig.load(path), TrainConfigError)
    if cfg is not None:
        assert TrainConfig.from_json(cfg.to_json()).to_dict() == cfg.to_dict()


# -- experiment grids -------------------------------------------------------------------------

GRIDS = {name: yaml.safe_load((REPO / "deploy/experiments" / name).read_text())
         for name in ("latency_sweep.yaml", "link_sweep.yaml", "paper_table4.yaml")}


def _grid_files() -> st.SearchStrategy[tuple[str, str | bytes]]:
    near = st.sampled_from(sorted(GRIDS)).flatmap(lambda n: mutated(GRIDS[n]))
    return st.one_of(
        near.map(lambda d: ("g.yaml", yaml.safe_dump(d))),
        near.map(lambda d: ("g.json", _text_of(d))),
        _files(GRIDS["latency_sweep.yaml"]).map(lambda c: ("g.json", c)),
        st.one_of(st.text(max_size=100), st.binary(max_size=60),
                  DEPTHS.map(nested)).map(lambda c: ("g.yaml", c)),
    )


@given(named=_grid_files())
@example(  # found by the deep profile: a profile name too long for a file name, OSError
    named=("g.yaml", yaml.safe_dump({**GRIDS["latency_sweep.yaml"], "profiles": ["x" * 300]})))
def test_an_experiment_grid_loads_or_raises_a_grid_error(
        named: tuple[str, str | bytes], tmp_path_factory: pytest.TempPathFactory) -> None:
    name, content = named
    path = _write(tmp_path_factory.mktemp("grid") / name, content)
    grid = judge("experiment grids", lambda: load_grid(path), GridError)
    if grid is not None:
        assert all(c >= 0 and math.isfinite(c) for c in grid.cpus)
        assert grid.timeout_s > 0 and math.isfinite(grid.timeout_s)
