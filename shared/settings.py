"""Every option a service takes, each declared once: its `LASP_*` variable, flag, default, check.

The services' command lines are built from this table alone (`COMMAND_LINES`, through
lasp/arguments.py), and the values reach a service as its typed config, never as an
argparse namespace. Defaults come from the environment first (`default("LASP_RATE")`);
docker compose writes the same defaults as `${LASP_RATE:-1.0}`, or the topology's own
choice stated in the `compose` column (a test holds the file to this table);
`lasp bench` passes its options on as these variables, with the same flags and checks.
The transport's own `LASP_ZENOH_*` variables are read by `BusConfig.from_env`.

Before the table, the range checks of the values a run is configured with, one
function per value. Each takes the value as given (a string from a command line or a
variable) and returns it parsed, or raises ValueError saying why not, in one line.
The CLI uses them as argparse types (lasp/arguments.py), so a bad value is refused
where it is parsed, before anything starts; the launcher's pre-flight
(lasp/launch/preflight.py) applies the same functions to the values a topology
hands its services, so a compose file, an `--env` or a grid cannot slip past them.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

from .compute.cpu_budget import DEFAULT_PERIOD_US, check_period
from .profiles import NO_PROFILE, ProfileError, load_profile

# -- range checks of option values -------------------------------------------------------

MAX_RATE = 10.0  # playback faster than this is no streaming benchmark (and no host keeps up)
UNLIMITED = "unlimited"  # the CPU share word for no limit (0 means the same)


def _number(v: str | float, what: str) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be a number, got {v!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{what} must be finite, got {v!r}")
    return x


def cpu_share(v: str | float) -> float:
    """A CPU share (cores, e.g. 0.5); `unlimited` or 0 for no limit (returned as 0)."""
    if isinstance(v, str) and v.strip().lower() == UNLIMITED:
        return 0.0
    x = _number(v, "the CPU share")
    if x < 0:
        raise ValueError(
            f"the CPU share must be > 0 (cores), or {UNLIMITED} / 0 for no limit, got {v!r}")
    return x


def playback_rate(v: str | float) -> float:
    """A playback speed: 0 < rate <= MAX_RATE (1 = real time)."""
    x = _number(v, "the playback rate")
    if not 0 < x <= MAX_RATE:
        raise ValueError(
            f"the playback rate must be > 0 and <= {MAX_RATE:g} (1 = real time), got {v!r}")
    return x


def grace_ms(v: str | float) -> float:
    """A scoring grace in milliseconds, >= 0."""
    x = _number(v, "the grace")
    if x < 0:
        raise ValueError(f"the grace must be >= 0 ms, got {v!r}")
    return x


def seconds(v: str | float) -> float:
    """A duration in seconds, > 0."""
    x = _number(v, "the duration")
    if x <= 0:
        raise ValueError(f"the duration must be > 0 s, got {v!r}")
    return x


def wait_seconds(v: str | float) -> float:
    """A time to wait in seconds, >= 0 (0: not at all)."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        x = -1.0
    if not x >= 0:
        raise ValueError(f"must be a number of seconds >= 0, got {v!r}")
    return x


def thread_count(v: str | int) -> int:
    """A number of compute threads, >= 1."""
    try:
        n = int(v)
    except (TypeError, ValueError):
        n = 0
    if n < 1:
        raise ValueError(f"threads must be a whole number >= 1, got {v!r}")
    return n


def factor(v: str | float) -> float:
    """A positive multiplier (the simulated clock's measured-latency factor), > 0."""
    x = _number(v, "the factor")
    if x <= 0:
        raise ValueError(f"the factor must be > 0, got {v!r}")
    return x


def latency_profile(v: str) -> str:
    """A latency profile that loads (a name in deploy/profiles or a file), or `none`."""
    if v.strip().lower() in NO_PROFILE:
        return v
    try:
        load_profile(v)
    except ProfileError as exc:
        raise ValueError(str(exc)) from None
    return v


# -- the settings -----------------------------------------------------------------------

PRECISIONS = ("fp32", "bf16")  # inference precisions (shared/model/precision.py)
CLOCKS = ("wall", "sim")  # the run's clock: real time, or the simulated lockstep clock
SIM_LATENCIES = ("profile", "measured")  # a simulated detector's latency per frame
ISOLATIONS = ("process", "thread")  # where a detector plugin runs under its quota
ZENOH_MODES = ("peer", "client", "router")  # how a session joins (shared/bus/config.py)
# how a flag takes its value (Setting.kind): one value; --x / --no-x; repeated; bare (on)
KINDS = ("value", "switch", "append", "flag")


@dataclass(frozen=True)
class Setting:
    """One option, declared once: its variable and/or flag, default, range check and help.

    The services' parsers (lasp/arguments.py), `lasp bench` and the launcher's
    pre-flight (lasp/launch/preflight.py) all take an option from here, so a default or
    a check cannot differ between them.
    """

    env: str | None  # the LASP_* variable that sets it; None: a flag only
    default: str  # as a command line would write it; "" = unset (see `unset`)
    help: str
    compose: str | None = None  # the topology's own choice where it differs (docker-compose.yml)
    # the command-line flag and its range check (the checks above), where it has them
    flag: str | None = None
    check: Callable[[str], Any] | None = None
    choices: tuple[str, ...] | None = None
    # value | switch (--x / --no-x, off when the raw value is "0") | append | flag (bare: on)
    kind: str = "value"
    unset: Any = None  # the value when neither the environment nor the default gives one
    metavar: str | None = None  # the value's name on --help
    group: str | None = None  # the --help section it is listed under (None: the service's)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        if self.env is None and self.flag is None:
            raise ValueError("a setting needs a variable, a flag or both")

    @property
    def dest(self) -> str:
        """The name its value goes by: the flag's (`--grace-ms`: grace_ms), else the variable's."""
        name = self.flag or self.env or ""
        return name.removeprefix("LASP_").lstrip("-").replace("-", "_").lower()

    def raw(self, environ: Mapping[str, str] | None = None) -> str | None:
        """The value as written: the environment's if set and non-empty, else the default
        (None when neither gives one)."""
        value = (os.environ if environ is None else environ).get(self.env, "") if self.env else ""
        return value or self.default or None

    def value(self, environ: Mapping[str, str] | None = None) -> Any:
        """The value, parsed by the check (a switch: off only for "0")."""
        raw = self.raw(environ)
        if self.kind == "switch":
            return raw != "0"
        if self.kind == "flag":
            return raw is not None
        if raw is None:
            return self.unset
        return self.check(raw) if self.check is not None else raw

    @property
    def initial(self) -> Any:
        """The declared default, parsed (no environment): a config dataclass's default."""
        return self.value({})

    def but(self, **changes: Any) -> Setting:
        """This setting under another flag, default or help (one variable, two services
        that fall back differently, e.g. LASP_WORKER)."""
        return replace(self, **changes)


GRACE_MS = 50.0  # an answer counts for its query if it arrived by w(t_q) + grace
DETECTOR = "lasp"  # the shipped model; `replay` plays a results file
PROFILE = "orin"  # the latency profile the benchmark is quoted on; "none" turns padding off
WORKER = "detector-0"  # the detector worker's name (compensators follow any worker)

SETTINGS: dict[str, Setting] = {
    s.env: s
    for s in (
        Setting("LASP_RUN", "bench", "run id: the key space lasp/<run>/...", flag="--run"),
        Setting("LASP_METRICS_PORT", "0", "Prometheus /metrics port, 0 = off",
                flag="--metrics-port", check=int),
        Setting("LASP_METRICS_ADDR", "0.0.0.0", "address the /metrics port binds (lasp bench: "
                "127.0.0.1; compose: every interface of the container, for Prometheus)"),
        Setting("LASP_LOG_LEVEL", "INFO", "log level", flag="--log-level"),
        Setting("LASP_UPSTREAM_TIMEOUT", "5", "seconds the replayer may be gone (its "
                "liveliness token) before a service ends its run; rides out a router restart",
                flag="--upstream-timeout", check=wait_seconds),
        Setting("LASP_CLOCK", "wall", "the run's clock: wall (real time, the paper's setting) "
                "or sim (lockstep virtual time: reproducible to the byte, as fast as the "
                "services compute; docs/architecture.md#6-time)", flag="--clock",
                choices=CLOCKS),
        Setting("LASP_DATA", "", "dataroot (nuScenes layout)", flag="--data"),
        Setting("LASP_SPLIT", "", "scenes of this split in splits.json (default: all)",
                compose="val", flag="--split"),
        Setting("LASP_RATE", "1.0", f"playback speed, > 0 and <= {MAX_RATE:g}: 2 plays twice "
                "as fast as real time (the detector pads to profile latency / rate of wall "
                "time: profile latencies are data time)", flag="--rate", check=playback_rate),
        Setting("LASP_WAIT_FOR", "", "comma-separated services whose liveliness the replayer "
                "awaits before playing", flag="--wait-for", unset=""),
        Setting("LASP_REPLAYER_NICE", "-10", "scheduling niceness of the replayer (a sensor's "
                "driver runs ahead of the detector: a negative value needs root or "
                "CAP_SYS_NICE; refused values are kept as they are and logged)",
                flag="--nice", check=int),
        Setting("LASP_REPLAYER_RT_PRIORITY", "10", "SCHED_FIFO priority of the replayer's "
                "timer thread, 1..99, 0 = off (needs root or CAP_SYS_NICE; refused = normal "
                "scheduling, logged and reported)", flag="--realtime-priority", check=int),
        Setting("LASP_OUT", "runs/latest", "the scorer's run folder: run.log and the report",
                flag="--out"),
        Setting("LASP_GRACE_MS", f"{GRACE_MS:g}",
                "grace after w(t_q) an answer may arrive by (ms)", flag="--grace-ms",
                check=grace_ms),
        Setting("LASP_LIVE_EVERY", "5", "seconds between the scorer's live scores, 0 = off",
                flag="--live-every", check=float),
        Setting("LASP_DETECTOR_LABEL", "", "what produced the detections, written in the "
                "report", flag="--detector-label", unset=""),
        Setting("LASP_METHOD", "", "compensation method of a compensator: a name of "
                "shared/compensation/registry.py", flag="--method"),
        Setting("LASP_WORKER", "", f"detector worker name (detector: default {WORKER}; "
                "compensator: the worker to follow, default any)"),
        Setting("LASP_DETECTOR", DETECTOR, "detector plugin: lasp or replay", flag="--detector"),
        Setting("LASP_RESULTS", "", "results file of the replay plugin",
                compose="/runs/inputs/noisy_gt.json", flag="--results"),
        Setting("LASP_CHECKPOINT", "", "model checkpoint of the lasp plugin (default: shipped)",
                compose="/models/lasp_small.pt", flag="--checkpoint"),
        Setting("LASP_CPUS", "0", "CPU share of the detector worker (e.g. 0.5); 0 or "
                "unlimited = no limit", compose="1.0", flag="--cpus", check=cpu_share),
        Setting("LASP_PROFILE", PROFILE, "latency profile name or file, e.g. orin; none = no "
                "padding", flag="--profile", check=latency_profile),
        Setting("LASP_THREADS", "", "compute threads of the detector plugin; default "
                "ceil(--cpus) under a share, else the plugin's own", flag="--threads",
                check=thread_count),
        Setting("LASP_CFS_PERIOD_US", f"{DEFAULT_PERIOD_US}", "CFS period of the CPU quota, "
                "1000..1000000 us", flag="--cfs-period-us", check=check_period),
        Setting("LASP_PRECISION", "fp32", "inference precision of plugins that take one "
                "(lasp); bf16 is the accelerated setting", flag="--precision",
                choices=PRECISIONS),
        Setting("LASP_PIN_COMPUTE", "1", "keep the detector's compute child on the last "
                "ceil(LASP_CPUS) CPUs, leaving the first to receiving (0: anywhere)",
                flag="--pin-compute", kind="switch"),
        Setting("LASP_SIM_LATENCY", "profile", "a simulated detector's latency per frame: "
                "profile (a seeded draw from --profile, compute time ignored) or measured "
                "(its compute time times --sim-factor)", flag="--sim-latency",
                choices=SIM_LATENCIES),
        Setting("LASP_SIM_FACTOR", "1", "simulated clock, --sim-latency measured: the "
                "latency is the plugin's compute time times this", flag="--sim-factor",
                check=factor),
        Setting("LASP_SEED", "0", "seed of the detector's latency profile draws (runs of several "
                "seeds give independent latency sequences)", flag="--seed", check=int),
        Setting("LASP_SIM_TIMEOUT", "60", "simulated clock: wall seconds the replayer waits "
                "for a member's answer to a round before it drops it from the barrier",
                flag="--sim-timeout", check=seconds),
        Setting("LASP_ISOLATION", "process", "where the detector plugin runs under its quota: "
                "process (a child with its own GIL: the receiver never waits for it) or thread",
                flag="--isolation", choices=ISOLATIONS),
    )
}

# -- the options of one service only (no variable) --------------------------------------

VERSION = Setting(None, "", "table folder, e.g. v1.0-mini", flag="--version")
DRAIN = Setting(None, "1", "seconds to keep answering after end of stream", flag="--drain",
                check=float)
COMPENSATOR_NAME = Setting(None, "", "service name (default compensator-<method>)",
                           flag="--name")
FOLLOW = SETTINGS["LASP_WORKER"].but(flag="--worker", default="*",
                                     help="detector worker to follow (default: any)")
WORKER_NAME = SETTINGS["LASP_WORKER"].but(flag="--name", default=WORKER, help="worker name")
SEED = SETTINGS["LASP_SEED"]
SCENES = Setting(None, "", "comma-separated scene names", flag="--scenes")
START_OFFSET = Setting(None, "0", "seconds skipped per scene", flag="--start-offset",
                       check=float)
MAX_FRAMES = Setting(None, "0", "frames per scene, 0 = all", flag="--max-frames", check=int)
LOOP = Setting(None, "1", "play the scene list this many times", flag="--loop", check=int)
WAIT_TIMEOUT = Setting(None, "120", "seconds to wait for the --wait-for services",
                       flag="--wait-timeout", check=float)
LEAD = Setting(None, "1", "seconds between everyone being up and the first frame",
               flag="--lead", check=float)
SCENE_GAP = Setting(None, "0.5", "seconds between scenes", flag="--scene-gap", check=float)
FINISH_TIMEOUT = Setting(None, "30", "seconds to wait after end of stream for live services "
                         "to finish", flag="--finish-timeout", check=float)
LISTEN = Setting(None, "", "endpoint(s) to listen on (default tcp/0.0.0.0:7447)",
                 flag="--listen", kind="append")
ROUTER_NAME = Setting(None, "router", "service name, one per router of a run (default router: "
                      "shared/contract.py's ROUTER)", flag="--name")

# the zenoh flags of every service: each overrides its LASP_ZENOH_* variable, which
# BusConfig.from_env reads (so the flags have no default of their own here)
ZENOH = "zenoh (defaults from LASP_ZENOH_* variables)"
BUS = (
    Setting(None, "", "how the session joins: peer, client or router (LASP_ZENOH_MODE)",
            flag="--zenoh-mode", choices=ZENOH_MODES, group=ZENOH),
    Setting(None, "", "an endpoint to listen on, repeatable (LASP_ZENOH_LISTEN)",
            flag="--zenoh-listen", kind="append", metavar="ENDPOINT", group=ZENOH),
    Setting(None, "", "an endpoint to connect to, repeatable (LASP_ZENOH_CONNECT)",
            flag="--zenoh-connect", kind="append", metavar="ENDPOINT", group=ZENOH),
    Setting(None, "", "disable multicast scouting (LASP_ZENOH_MULTICAST)",
            flag="--no-multicast", kind="flag", group=ZENOH),
    Setting(None, "", "disable shared memory (LASP_ZENOH_SHM)", flag="--no-shm", kind="flag",
            group=ZENOH),
    Setting(None, "", "link lease (liveliness timeout), ms (LASP_ZENOH_LEASE_MS)",
            flag="--lease-ms", check=int, group=ZENOH),
    # mutual TLS on tls/ endpoints (shared/bus/tls.py, `lasp certs make`): files, never keys
    Setting(None, "", "CA certificate (PEM file) that tls/ links trust (LASP_ZENOH_TLS_CA)",
            flag="--zenoh-tls-ca", metavar="FILE", group=ZENOH),
    Setting(None, "", "this service's TLS certificate, signed by that CA: mutual TLS "
            "(LASP_ZENOH_TLS_CERT)", flag="--zenoh-tls-cert", metavar="FILE", group=ZENOH),
    Setting(None, "", "the key of that certificate (a PEM file: a secret's mount) "
            "(LASP_ZENOH_TLS_KEY)", flag="--zenoh-tls-key", metavar="FILE", group=ZENOH),
)

# -- each service's command line ----------------------------------------------------------

NODE = tuple(SETTINGS[e] for e in ("LASP_RUN", "LASP_METRICS_PORT", "LASP_LOG_LEVEL",
                                   "LASP_UPSTREAM_TIMEOUT", "LASP_CLOCK"))  # every service's


def _of(*names: str | Setting) -> tuple[Setting, ...]:
    return (*NODE, *(SETTINGS[n] if isinstance(n, str) else n for n in names), *BUS)


COMMAND_LINES: dict[str, tuple[Setting, ...]] = {
    "router": _of(LISTEN, ROUTER_NAME),
    "replayer": _of("LASP_DATA", VERSION, "LASP_SPLIT", SCENES, "LASP_RATE", START_OFFSET,
                    MAX_FRAMES, LOOP, "LASP_WAIT_FOR", WAIT_TIMEOUT, "LASP_REPLAYER_NICE",
                    "LASP_REPLAYER_RT_PRIORITY", LEAD, SCENE_GAP, "LASP_SIM_TIMEOUT"),
    "detector": _of(WORKER_NAME, "LASP_DETECTOR", "LASP_RESULTS", "LASP_CHECKPOINT",
                    "LASP_CPUS", "LASP_PROFILE", "LASP_THREADS", "LASP_CFS_PERIOD_US",
                    "LASP_PRECISION", "LASP_ISOLATION", "LASP_PIN_COMPUTE", SEED, "LASP_RATE",
                    "LASP_SIM_LATENCY", "LASP_SIM_FACTOR"),
    "compensator": _of("LASP_METHOD", FOLLOW, COMPENSATOR_NAME, DRAIN),
    "scorer": _of("LASP_DATA", VERSION, "LASP_OUT", "LASP_GRACE_MS", FINISH_TIMEOUT,
                  "LASP_LIVE_EVERY", "LASP_DETECTOR_LABEL"),
}


def options_of(service: str, environ: Mapping[str, str] | None = None) -> dict[str, Any]:
    """`service`'s options as its command line defaults them (environment, then table): the
    values a config is built from when nothing is passed (tests, a fake node)."""
    return {s.dest: s.value(environ) for s in COMMAND_LINES[service]}


def default(env: str, environ: Mapping[str, str] | None = None) -> str | None:
    """The value of setting `env`: the environment's if set and non-empty, else its default.

    None when neither gives one. An unknown name is a programming error (KeyError).
    """
    return SETTINGS[env].raw(environ)
