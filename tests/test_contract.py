"""The bus contract against docs/architecture.md, the services' declarations and the transport.

docs/architecture.md is the repository's own account of the processes, topics,
messages, latency profiles and run outcomes; its tables marked
``<!-- contract: NAME -->`` are parsed here and held against the code. The page is
the only account checked: nothing here reads a file outside the repository, so a clean
clone runs every test.
"""

from __future__ import annotations

import re
from dataclasses import fields
from pathlib import Path

import pytest
import yaml
import zenoh

from lasp.services import compensator, detector, replayer, router, scorer
from lasp.shared.bus import KIND_OF, QOS
from lasp.shared.contract import CONTRACT, ROLES, ContractError, NodeSpec, table_markdown
from lasp.shared.messages import KINDS
from lasp.shared.profiles import PROFILE_DIR, load_profile
from lasp.shared.settings import SETTINGS
from lasp.shared.topics import FAMILIES, Topics

REPO = Path(__file__).resolve().parents[1]
ARCHITECTURE = REPO / "docs" / "architecture.md"
SPECS = {m.SPEC.role: m.SPEC for m in (router, replayer, detector, compensator, scorer)}

# Data families; control, liveliness and warm-up are the harness's own; advance and done
# the simulated clock's barrier.
DATA = {"frames", "ticks", "clock", "detections", "stream"}
SIM = {"advance", "done"}


def _contract_table(name: str) -> list[dict[str, str]]:
    """The rows of the Markdown table after ``<!-- contract: name -->`` in the page, as
    {header: cell} maps."""
    text = ARCHITECTURE.read_text()
    marker = f"<!-- contract: {name} -->"
    assert text.count(marker) == 1, f"{ARCHITECTURE.name} needs one {marker!r} table"
    lines = text.split(marker, 1)[1].strip().splitlines()
    table = []
    for line in lines:
        if not line.startswith("|"):
            break
        table.append([c.strip() for c in line.strip().strip("|").split("|")])
    assert len(table) >= 3 and set(table[1]) <= {"---"}, f"no table after {marker!r}"
    header = table[0]
    rows = []
    for cells in table[2:]:
        assert len(cells) == len(header), (name, cells)
        rows.append(dict(zip(header, cells, strict=True)))
    return rows


def _names(cell: str) -> set[str]:
    """The `backticked` names of a cell ("—" holds none)."""
    return set(re.findall(r"`([^`]+)`", cell))


def _families(cell: str) -> set[str]:
    names = _names(cell)
    assert names <= set(FAMILIES), f"unknown topic families {sorted(names - set(FAMILIES))}"
    return names


def _doc_processes() -> dict[str, dict[str, set[str]]]:
    """docs/architecture.md's process table: role -> column -> families (the barrier
    column as `barrier sends` and `barrier hears`)."""
    out = {}
    for row in _contract_table("processes"):
        (role,) = _names(row["process"])
        assert role not in out, f"{role} has two rows"
        out[role] = {k: _families(row[k])
                     for k in ("subscribes", "publishes", "queries", "harness")}
        parts = dict(p.strip().split(" ", 1) for p in row["barrier"].split(";")
                     if p.strip() not in ("", "—"))
        assert set(parts) <= {"sends", "hears"}, (role, row["barrier"])
        out[role] |= {f"barrier {k}": _families(parts.get(k, "")) for k in ("sends", "hears")}
    return out


def _doc_data(role: str) -> tuple[set[str], set[str]]:
    """The page's row of `role`: (subscribes, publishes), data families only ({""}: none)."""
    row = _doc_processes()[role]
    return ({f for f in row["subscribes"] if f in DATA} or {""},
            {f for f in row["publishes"] if f in DATA})


def _declared_data(role: str) -> tuple[set[str], set[str]]:
    spec = SPECS[role]
    subs = {f for f in spec.subscribes if f in DATA} or {""}
    # querying the replayer's clock is not a subscription in the process table's sense
    subs = {f for f in subs if f != "clock"} or {""}
    return subs, {f for f in spec.publishes if f in DATA}


def test_every_family_has_one_row_and_the_transport_takes_its_qos_from_it() -> None:
    assert set(CONTRACT) == set(FAMILIES)
    for name, fam in CONTRACT.items():
        if fam.message is None:
            continue
        assert KIND_OF[name] is fam.message
        assert QOS[name].latest == fam.latest
        assert QOS[name].express == fam.express
        assert QOS[name].priority == getattr(zenoh.Priority, fam.priority)
        want = zenoh.CongestionControl.BLOCK if fam.reliable else zenoh.CongestionControl.DROP
        assert QOS[name].congestion == want
    # docs/architecture.md §4: frames droppable, latest wins; detections and stream reliable
    assert CONTRACT["frames"].latest and not CONTRACT["frames"].reliable
    assert CONTRACT["detections"].reliable and CONTRACT["stream"].reliable


def test_keys_in_the_table_are_the_topics_keys() -> None:
    t = Topics("r1")
    for name, fam in CONTRACT.items():
        attr = getattr(t, name)
        key = attr("x") if callable(attr) else attr
        want = re.sub(r"<[a-z]+>$", "x", fam.key).replace("<run>", "r1")
        assert key == want, name


def test_services_declare_what_the_architecture_page_says() -> None:
    assert set(SPECS) == set(ROLES)
    doc = _doc_processes()
    assert set(doc) == set(ROLES)
    for role in ROLES:
        assert _declared_data(role) == _doc_data(role), role


def test_the_process_table_holds_every_declared_family() -> None:
    """Beyond the data families: the clock queries and the harness families of each row."""
    for role, row in _doc_processes().items():
        spec = SPECS[role]
        assert row["queries"] == ({"clock"} & set(spec.subscribes)), role
        assert (row["harness"] == set(spec.subscribes) - DATA - SIM
                == set(spec.publishes) - DATA - SIM), role
        assert row["barrier sends"] == set(spec.publishes) & SIM, role
        assert row["barrier hears"] == set(spec.subscribes) & SIM, role
        assert (row["subscribes"] | row["queries"] | row["harness"] | row["barrier hears"]
                == set(spec.subscribes)), role
        assert row["publishes"] | row["harness"] | row["barrier sends"] == set(spec.publishes), role


def test_declarations_agree_with_the_table_both_ways() -> None:
    for name, fam in CONTRACT.items():
        for role in ROLES:
            assert (name in SPECS[role].publishes) == (role in fam.publishers), (name, role)
            assert (name in SPECS[role].subscribes) == (role in fam.subscribers), (name, role)


def test_a_declaration_against_the_contract_is_refused() -> None:
    with pytest.raises(ContractError, match="may not publish on frames"):
        NodeSpec("compensator", subscribes=("ticks",), publishes=("frames",))
    with pytest.raises(ContractError, match="may not subscribe to stream"):
        NodeSpec("detector", subscribes=("stream",), publishes=())
    with pytest.raises(ContractError, match="unknown topic family"):
        NodeSpec("scorer", subscribes=("nosuch",), publishes=())
    with pytest.raises(ContractError, match="did not declare"):
        SPECS["detector"].check_publish("stream")


def test_the_table_renders_every_family() -> None:
    md = table_markdown()
    for name in CONTRACT:
        assert f"| {name} |" in md


def test_compose_defaults_are_the_settings_table() -> None:
    """Every `${LASP_X:-d}` in docker-compose.yml is the table's default (or its stated
    compose choice): one default per setting."""
    text = (REPO / "docker-compose.yml").read_text()
    yaml.safe_load(text)  # the file parses
    found = re.findall(r"\$\{(LASP_[A-Z_0-9]+):-([^}]*)\}", text)
    assert found
    checked = 0
    for env, value in found:
        setting = SETTINGS.get(env)
        if setting is None:
            continue  # compose-only knobs (host paths, ports, uid)
        want = setting.compose if setting.compose is not None else setting.default
        assert value == want, (env, value, want)
        checked += 1
    assert checked >= 8


def test_the_readme_shows_the_contract_as_it_is() -> None:
    assert table_markdown() in (REPO / "docs" / "architecture.md").read_text()


def test_the_architecture_page_shows_the_contract_as_it_is() -> None:
    assert _contract_table("topics")  # the marked table is the rendered one
    assert table_markdown() in ARCHITECTURE.read_text()


def test_the_message_table_names_every_kind_and_real_fields() -> None:
    rows = {next(iter(_names(r["kind"]))): r for r in _contract_table("messages")}
    assert set(rows) == set(KINDS)
    for kind, row in rows.items():
        have = {f.name for f in fields(KINDS[kind])}
        named = _names(row["main fields"])
        assert named and named <= have, (kind, sorted(named - have))
        family = row["family"].split()[0]
        if family in KIND_OF:
            assert KIND_OF[family] is KINDS[kind], kind


def test_the_profile_table_is_the_shipped_profiles() -> None:
    rows = {next(iter(_names(r["profile"]))): r for r in _contract_table("profiles")}
    assert set(rows) == {p.stem for p in PROFILE_DIR.glob("*.json")}
    for name, row in rows.items():
        prof = load_profile(name)
        assert prof.fps == pytest.approx(float(row["FPS"])), name
        assert prof.median_ms == pytest.approx(float(row["median ms"]), abs=0.005), name
        assert prof.median_ms == pytest.approx(1000.0 / prof.fps, rel=0.01), name


def test_the_outcome_table_is_the_scorers_exit_codes() -> None:
    rows = {next(iter(_names(r["outcome"]))): int(r["scorer exit code"])
            for r in _contract_table("outcomes")}
    assert rows == scorer.EXIT_CODES


def test_lasp_contract_prints_the_table_the_docs_hold() -> None:
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "lasp.cli", "contract"], capture_output=True,
                         text=True, timeout=60, check=True).stdout
    assert out.strip() == table_markdown().strip()
    assert out.strip() in (REPO / "docs" / "architecture.md").read_text()


def test_the_simulated_clock_counts_every_data_stream_over_a_reliable_barrier() -> None:
    """docs/architecture.md §6: the barrier counts every message family a service
    publishes data on, its members are the roles that hear `advance` and send `done`, and
    both barrier families are reliable (a lost round would hang or skew a run)."""
    from lasp.shared.contract import MEMBERS
    from lasp.shared.simclock.streams import COUNTED

    data_messages = {n for n in DATA if CONTRACT[n].message is not None}
    assert data_messages == set(COUNTED)
    assert set(MEMBERS) == set(CONTRACT["advance"].subscribers) == set(
        CONTRACT["done"].publishers)
    assert CONTRACT["advance"].publishers == CONTRACT["done"].subscribers == ("replayer",)
    for fam in SIM:
        assert CONTRACT[fam].reliable and not CONTRACT[fam].latest, fam
    text = ARCHITECTURE.read_text()
    section = text[text.index("### The simulated clock"):text.index("## 7. What is scored")]
    for key in (CONTRACT["advance"].key, CONTRACT["done"].key):
        assert key in section, key
