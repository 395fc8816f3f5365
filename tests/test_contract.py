"""The bus contract table against DESIGN §2-§3, the services' declarations and the transport."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml
import zenoh

from lasp.services import compensator, detector, replayer, router, scorer
from lasp.shared.contract import CONTRACT, ROLES, ContractError, NodeSpec, table_markdown
from lasp.shared.settings import SETTINGS
from lasp.shared.topics import FAMILIES, Topics
from lasp.shared.transport import KIND_OF, QOS

REPO = Path(__file__).resolve().parents[1]
DESIGN = REPO.parent / "shared" / "DESIGN.md"
SPECS = {m.SPEC.role: m.SPEC for m in (router, replayer, detector, compensator, scorer)}

# DESIGN §2's table (data families only: control and liveliness are the harness's own).
DESIGN_SECTION_2 = {
    "replayer": ({""}, {"frames", "ticks", "clock"}),
    "detector": ({"frames"}, {"detections"}),
    "compensator": ({"ticks", "detections"}, {"stream"}),
    "scorer": ({"ticks", "detections", "stream"}, set()),
}
DATA = {"frames", "ticks", "clock", "detections", "stream"}


def _design_rows(text: str) -> dict[str, tuple[set[str], set[str]]]:
    """The §2 table of DESIGN.md: service -> (subscribes, publishes), data families only."""
    section = text.split("## 2.", 1)[1].split("## 3.", 1)[0]
    rows = {}
    names = {"replayer": "replayer", "detector worker": "detector",
             "compensator (one per method)": "compensator", "scorer": "scorer"}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 3 and cells[0] in names:
            subs = {w for w in re.findall(r"[a-z]+", cells[1]) if w in DATA} or {""}
            pubs = {w for w in re.findall(r"[a-z]+", cells[2]) if w in DATA}
            rows[names[cells[0]]] = (subs, pubs)
    return rows


def _declared_data(role: str) -> tuple[set[str], set[str]]:
    spec = SPECS[role]
    subs = {f for f in spec.subscribes if f in DATA} or {""}
    # querying the replayer's clock is not a subscription in DESIGN's sense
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
    # DESIGN §3: frames droppable and latest-wins; detections and stream outputs reliable
    assert CONTRACT["frames"].latest and not CONTRACT["frames"].reliable
    assert CONTRACT["detections"].reliable and CONTRACT["stream"].reliable


def test_keys_in_the_table_are_the_topics_keys() -> None:
    t = Topics("r1")
    for name, fam in CONTRACT.items():
        attr = getattr(t, name)
        key = attr("x") if callable(attr) else attr
        want = re.sub(r"<[a-z]+>$", "x", fam.key).replace("<run>", "r1")
        assert key == want, name


def test_services_declare_what_design_section_2_says() -> None:
    assert set(SPECS) == set(ROLES)
    for role, want in DESIGN_SECTION_2.items():
        assert _declared_data(role) == want, role


def test_the_copy_of_section_2_is_the_design_file() -> None:
    if not DESIGN.is_file():
        pytest.skip(f"{DESIGN} is not beside this checkout (a clean clone)")
    assert _design_rows(DESIGN.read_text()) == DESIGN_SECTION_2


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
    assert table_markdown() in (REPO / "README.md").read_text()
