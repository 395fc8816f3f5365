"""The command line side of the library's typed configuration: argparse in, dataclasses out.

The common library (lasp.shared) takes :class:`BusConfig`, :class:`NodeConfig` and
its own config dataclasses and never an argparse namespace; its range checks
(shared/settings.py) raise ValueError. Here each check becomes an argparse type
(:func:`checked`), so a bad value is one `argument --x: why` line and exit 2, and
the options every service has are declared once. The bus and node imports wait for
the functions that need them: `lasp --help` loads no Zenoh (lasp/commands).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, TypeVar

from lasp.shared.settings import SETTINGS, default

if TYPE_CHECKING:
    from lasp.shared.bus import BusConfig
    from lasp.shared.node import NodeConfig

T = TypeVar("T")


def checked(check: Callable[[str], T]) -> Callable[[str], T]:
    """`check` as an argparse type: its ValueError's words become argparse's error."""

    def parse(value: str) -> T:
        try:
            return check(value)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = check.__name__  # argparse names the type by it
    return parse


def add_setting(parser: Any, env: str, **extra: Any) -> None:
    """The flag of setting `env` (shared/settings.py): its default from the environment or
    the table, its range check as the type, its help; `extra` adds argparse keywords."""
    setting = SETTINGS[env]
    if setting.flag is None:
        raise KeyError(f"{env} has no command-line flag in shared/settings.py")
    kwargs: dict[str, Any] = {"default": default(env), "help": f"{setting.help} (env {env})"}
    if setting.check is not None:
        kwargs["type"] = checked(setting.check)
    parser.add_argument(setting.flag, **(kwargs | extra))


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """``--zenoh-mode/--zenoh-listen/--zenoh-connect/--no-multicast/--no-shm/--lease-ms``."""
    from lasp.shared.bus.config import MODES

    g = parser.add_argument_group("zenoh (defaults from LASP_ZENOH_* variables)")
    g.add_argument("--zenoh-mode", choices=MODES)
    g.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT")
    g.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT")
    g.add_argument("--no-multicast", action="store_true", help="disable multicast scouting")
    g.add_argument("--no-shm", action="store_true", help="disable shared memory")
    g.add_argument("--lease-ms", type=int, help="link lease (liveliness timeout), ms")


def bus_config(ns: argparse.Namespace, env: Mapping[str, str] | None = None) -> BusConfig:
    """The environment's ``LASP_ZENOH_*`` first, then the flags of :func:`add_bus_arguments`."""
    from lasp.shared.bus import BusConfig

    kw: dict[str, Any] = {}
    if ns.zenoh_mode:
        kw["mode"] = ns.zenoh_mode
    if ns.zenoh_listen:
        kw["listen"] = tuple(ns.zenoh_listen)
    if ns.zenoh_connect:
        kw["connect"] = tuple(ns.zenoh_connect)
    if ns.no_multicast:
        kw["multicast_scouting"] = False
    if ns.no_shm:
        kw["shared_memory"] = False
    if ns.lease_ms:
        kw["lease_ms"] = ns.lease_ms
    return BusConfig.from_env(env, **kw)


def add_node_arguments(parser: argparse.ArgumentParser) -> None:
    """The options every service has (defaults from shared/settings.py and the environment)."""
    parser.add_argument("--run", default=default("LASP_RUN"),
                        help="run id: the key space lasp/<run>/... (env LASP_RUN)")
    parser.add_argument("--metrics-port", type=int, default=int(default("LASP_METRICS_PORT")),
                        help="Prometheus /metrics port, 0 = off (env LASP_METRICS_PORT)")
    parser.add_argument("--log-level", default=default("LASP_LOG_LEVEL"))
    add_setting(parser, "LASP_UPSTREAM_TIMEOUT")
    add_bus_arguments(parser)


def node_config(ns: argparse.Namespace, bus: BusConfig | None = None) -> NodeConfig:
    """The :class:`NodeConfig` of :func:`add_node_arguments`' options (``bus``: another
    session than the flags describe)."""
    from lasp.shared.node import NodeConfig

    return NodeConfig(run=ns.run, bus=bus or bus_config(ns), metrics_port=ns.metrics_port,
                      log_level=ns.log_level, upstream_timeout=ns.upstream_timeout)
