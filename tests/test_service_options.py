"""The command line of every service and of `lasp bench`, pinned.

tests/data/service_options.json was recorded from the parsers as they were before the
options became declarations in shared/settings.py (issue 30 item 1): every flag, its
parsed default, type, choices and action, and which `LASP_*` variable moves which
default. Compose files, manifests and users' scripts call these flags; a refactor of
how they are declared must not change one of them.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import pytest

from lasp.commands import bench
from lasp.commands.serve import SERVICES, service_parser
from lasp.shared.settings import BUS, SETTINGS

PINS = json.loads((Path(__file__).parent / "data" / "service_options.json").read_text())

# one valid value per variable of the table, each unlike its default
VALUES = {
    "LASP_RUN": "r9", "LASP_METRICS_PORT": "9101", "LASP_METRICS_ADDR": "127.0.0.2",
    "LASP_LOG_LEVEL": "DEBUG", "LASP_UPSTREAM_TIMEOUT": "7", "LASP_DATA": "/d",
    "LASP_SPLIT": "val", "LASP_RATE": "0.5", "LASP_WAIT_FOR": "a,b",
    "LASP_REPLAYER_NICE": "3", "LASP_REPLAYER_RT_PRIORITY": "4", "LASP_OUT": "/o",
    "LASP_GRACE_MS": "70", "LASP_LIVE_EVERY": "2", "LASP_DETECTOR_LABEL": "lab",
    "LASP_METHOD": "kalman", "LASP_WORKER": "w7", "LASP_DETECTOR": "replay",
    "LASP_RESULTS": "/r.json", "LASP_CHECKPOINT": "/c.pt", "LASP_CPUS": "0.5",
    "LASP_PROFILE": "none", "LASP_THREADS": "3", "LASP_CFS_PERIOD_US": "20000",
    "LASP_PRECISION": "bf16", "LASP_PIN_COMPUTE": "0", "LASP_ISOLATION": "thread",
    "LASP_CLOCK": "sim", "LASP_SIM_LATENCY": "measured", "LASP_SIM_FACTOR": "2",
    "LASP_SIM_TIMEOUT": "9", "LASP_SEED": "5",
}


@pytest.fixture(autouse=True)
def _no_lasp_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    for key in list(os.environ):
        if key.startswith("LASP_"):
            monkeypatch.delenv(key)


def _parser(name: str) -> argparse.ArgumentParser:
    if name == "bench":
        sub = argparse.ArgumentParser().add_subparsers()
        bench.register(sub)
        return sub.choices["bench"]
    return service_parser(name)[0]


def _parsed(name: str) -> dict[str, Any]:
    ns = vars(_parser(name).parse_args([]))
    return {k: v for k, v in ns.items() if k != "func"}


def _options(name: str) -> dict[str, dict[str, Any]]:
    parsed = _parsed(name)
    out = {}
    for a in _parser(name)._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        out[a.dest] = {
            "flags": list(a.option_strings), "default": parsed.get(a.dest, a.default),
            "type": getattr(a.type, "__name__", None) if a.type else None,
            "choices": list(a.choices) if a.choices else None,
            "action": type(a).__name__, "nargs": a.nargs}
    return out


NAMES = [*SERVICES, "bench"]


@pytest.mark.parametrize("name", NAMES)
def test_every_flag_default_type_and_choice_is_as_recorded(name: str) -> None:
    have, want = _options(name), PINS[name]["options"]
    assert sorted(have) == sorted(want)
    for dest in want:
        assert have[dest] == want[dest], dest


@pytest.mark.parametrize("name", NAMES)
def test_each_variable_moves_the_defaults_it_moved(name: str,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    assert set(VALUES) == set(SETTINGS)  # a new variable needs a value here
    base = _parsed(name)
    moved: dict[str, dict[str, Any]] = {}
    for env, value in VALUES.items():
        with monkeypatch.context() as m:
            m.setenv(env, value)
            now = _parsed(name)
        changed = {k: v for k, v in now.items() if v != base[k]}
        if changed:
            moved[env] = changed
    assert moved == PINS[name]["env"]


# -- one declaration per option (shared/settings.py) ------------------------------------

SERVICES_DIR = Path(__file__).resolve().parents[1] / "services"


def test_no_service_declares_a_flag_of_its_own() -> None:
    for path in SERVICES_DIR.glob("*.py"):
        assert "add_argument" not in path.read_text(), path.name
        assert "argparse" not in path.read_text(), path.name  # run() takes its typed Config


def _fields(cls: type) -> set[str]:
    """The field names of a config dataclass, nested dataclass fields' included."""
    import dataclasses

    out: set[str] = set()
    for f in dataclasses.fields(cls):
        nested = f.default_factory
        out |= _fields(nested) if dataclasses.is_dataclass(nested) else {f.name}
    return out


@pytest.mark.parametrize("name", list(SERVICES))
def test_every_option_reaches_the_services_typed_config(name: str) -> None:
    """No option is parsed and then dropped: each names a field of the service's Config
    (the node options a field of its NodeConfig), and a value given on the command line
    is the value the service runs with."""
    from lasp.commands.serve import parse_service
    from lasp.shared.settings import COMMAND_LINES

    _, module = parse_service(name, [])
    own = [s for s in COMMAND_LINES[name] if s not in BUS]
    assert {s.dest for s in own} <= _fields(module.Config)
    for s in own:
        if s.flag == "--pin-compute":
            argv, want = ["--no-pin-compute"], False
        elif s.kind == "append":
            argv, want = [s.flag, "tcp/127.0.0.1:1"], ["tcp/127.0.0.1:1"]
        else:
            raw = VALUES.get(s.env or "", "7")
            argv, want = [s.flag, raw], s.check(raw) if s.check else raw
        given, _ = parse_service(name, argv)
        assert _lookup(given, s.dest) == want, s.flag


BUS_CASES = [  # flag and value -> the BusConfig field it sets
    (["--zenoh-mode", "client"], "mode", "client"),
    (["--zenoh-listen", "tcp/127.0.0.1:1"], "listen", ("tcp/127.0.0.1:1",)),
    (["--zenoh-connect", "tcp/127.0.0.1:2"], "connect", ("tcp/127.0.0.1:2",)),
    (["--no-multicast"], "multicast_scouting", False),
    (["--no-shm"], "shared_memory", False),
    (["--lease-ms", "700"], "lease_ms", 700),
    (["--zenoh-tls-ca", "/s/ca.pem"], "tls_ca", "/s/ca.pem"),
    (["--zenoh-tls-cert", "/s/c.pem", "--zenoh-tls-key", "/s/c.key", "--zenoh-tls-ca", "/s/a"],
     "tls_cert", "/s/c.pem"),
    (["--zenoh-tls-key", "/s/c.key", "--zenoh-tls-cert", "/s/c.pem", "--zenoh-tls-ca", "/s/a"],
     "tls_key", "/s/c.key"),
]


@pytest.mark.parametrize("name", list(SERVICES))
def test_every_zenoh_flag_reaches_the_nodes_bus_config(name: str) -> None:
    from lasp.commands.serve import parse_service

    assert {argv[0] for argv, _, _ in BUS_CASES} == {s.flag for s in BUS}
    for argv, attr, want in BUS_CASES:
        config, _ = parse_service(name, argv)
        assert getattr(config.node.bus, attr) == want, argv


def _lookup(config: Any, dest: str) -> Any:
    import dataclasses

    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if f.name == dest:
            return value
        if dataclasses.is_dataclass(value) and dest in _fields(type(value)):
            return _lookup(value, dest)
    raise KeyError(dest)


@pytest.mark.parametrize("name", list(SERVICES))
def test_a_configs_defaults_are_its_command_lines(name: str) -> None:
    """A service built in code (tests, a fake node) runs with what `lasp serve` defaults to."""
    from lasp.commands.serve import parse_service

    config, module = parse_service(name, [])
    assert module.Config() == config


def test_one_flag_one_check() -> None:
    """The launcher's pre-flight maps flags to checks: a flag shared by services is one
    option (the same check and choices wherever it appears)."""
    from lasp.shared.settings import COMMAND_LINES

    seen: dict[str, tuple[Any, Any]] = {}
    for settings in COMMAND_LINES.values():
        for s in settings:
            assert seen.setdefault(s.flag, (s.check, s.choices)) == (s.check, s.choices), s.flag


def test_lasp_bench_passes_on_the_services_own_options() -> None:
    """`lasp bench --cpus/--profile/--rate/--grace-ms/--precision` are the services' settings:
    a value a service refuses, bench refuses too."""
    parser = _parser("bench")
    detector = _parser("detector")
    for flag, bad in (("--cpus", "-1"), ("--profile", "nosuch"), ("--rate", "11"),
                      ("--precision", "fp8"), ("--grace-ms", "-2")):
        for p in (parser, detector if flag != "--grace-ms" else _parser("scorer")):
            with pytest.raises(SystemExit):
                p.parse_args([flag, bad])
    assert bench.PASSED_ON["LASP_PRECISION"].choices == ("fp32", "bf16")
