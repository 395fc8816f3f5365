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
import dataclasses
from collections.abc import Callable, Iterable, Mapping
from typing import TYPE_CHECKING, Any, TypeVar

from lasp.shared.settings import BUS, COMMAND_LINES, SETTINGS, Setting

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


def add_setting(parser: Any, setting: Setting | str, **extra: Any) -> None:
    """The flag of `setting` (or of the variable so named, shared/settings.py): its default
    from the environment or the table, its range check as the type, its choices and help;
    `extra` overrides argparse keywords (`lasp bench` passes its values on unset)."""
    if isinstance(setting, str):
        setting = SETTINGS[setting]
    if setting.flag is None:
        raise KeyError(f"{setting.env} has no command-line flag in shared/settings.py")
    env = f" (env {setting.env})" if setting.env else ""
    kwargs: dict[str, Any] = {"help": f"{setting.help}{env}", "dest": setting.dest}
    if setting.metavar is not None:
        kwargs["metavar"] = setting.metavar
    if setting.kind == "switch":
        kwargs |= {"action": argparse.BooleanOptionalAction, "default": setting.value()}
    elif setting.kind == "flag":
        kwargs |= {"action": "store_true", "default": setting.value()}
    else:
        # a string default goes through the type as a given value would: a bad variable
        # is one argparse error too
        kwargs["default"] = setting.raw() or setting.unset
        if setting.kind == "append":
            kwargs["action"] = "append"
        if setting.check is not None:
            kwargs["type"] = checked(setting.check)
        if setting.choices is not None:
            kwargs["choices"] = setting.choices
    parser.add_argument(setting.flag, **(kwargs | extra))


def add_passed_on(parser: Any, setting: Setting, extra_help: str = "", **extra: Any) -> None:
    """A launcher's flag that hands `setting` to the services as its variable: the
    service's own flag, check, choices and help, unset by default (the topology's then)."""
    topology = setting.compose if setting.compose is not None else setting.default
    unset = f"unset: the topology's, {topology}" if topology else "unset: the topology's"
    add_setting(parser, setting, default=None,
                help=f"{setting.help}{extra_help} (passed on as {setting.env}; {unset})",
                **extra)


def add_settings(parser: argparse.ArgumentParser, settings: Iterable[Setting]) -> None:
    """One flag per setting (:func:`add_setting`), each in its --help section."""
    groups: dict[str, Any] = {}
    for setting in settings:
        where: Any = parser
        if setting.group is not None:
            if setting.group not in groups:
                groups[setting.group] = parser.add_argument_group(setting.group)
            where = groups[setting.group]
        add_setting(where, setting)


def service_parser(name: str, **kwargs: Any) -> argparse.ArgumentParser:
    """The command line of service `name`: its settings (shared/settings.COMMAND_LINES, the
    zenoh flags included)."""
    parser = argparse.ArgumentParser(**kwargs)
    add_settings(parser, COMMAND_LINES[name])
    return parser


def service_config(cls: type[T], ns: argparse.Namespace | Mapping[str, Any],
                   bus: BusConfig | None = None) -> T:
    """The typed config `cls` of a service from its parsed options: each field the option of
    its name, a `node` field the :class:`NodeConfig` of the node options and zenoh flags,
    another dataclass field (a default_factory) built the same way from the same options."""
    values = vars(ns) if isinstance(ns, argparse.Namespace) else dict(ns)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if f.name == "node":
            kwargs["node"] = node_config(argparse.Namespace(**values), bus)
        elif f.name in values:
            kwargs[f.name] = values[f.name]
        elif dataclasses.is_dataclass(f.default_factory):
            kwargs[f.name] = service_config(f.default_factory, values)
    return cls(**kwargs)


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """``--zenoh-mode/--zenoh-listen/--zenoh-connect/--no-multicast/--no-shm/--lease-ms`` and
    ``--zenoh-tls-ca/-cert/-key`` (shared/settings.BUS), for a command that joins the bus
    but is no service."""
    add_settings(parser, BUS)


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
    for name in ("tls_ca", "tls_cert", "tls_key"):  # --zenoh-tls-ca/-cert/-key
        if getattr(ns, f"zenoh_{name}", None):
            kw[name] = getattr(ns, f"zenoh_{name}")
    return BusConfig.from_env(env, **kw)


def node_config(ns: argparse.Namespace, bus: BusConfig | None = None) -> NodeConfig:
    """The :class:`NodeConfig` of the node options (shared/settings.NODE) and the zenoh flags
    (``bus``: another session than the flags describe)."""
    from lasp.shared.node import NodeConfig

    return NodeConfig(run=ns.run, bus=bus or bus_config(ns), metrics_port=ns.metrics_port,
                      log_level=ns.log_level, upstream_timeout=ns.upstream_timeout,
                      clock=getattr(ns, "clock", None) or SETTINGS["LASP_CLOCK"].initial)
