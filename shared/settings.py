"""Every `LASP_*` setting a service reads, with its one default, in one table.

Services take their option defaults from here (`default("LASP_RATE")`); docker
compose writes the same defaults as `${LASP_RATE:-1.0}`, or the topology's own
choice stated in the `compose` column (a test holds the file to this table);
`lasp bench` passes its options on as these variables. The transport's own
`LASP_ZENOH_*` variables are read by `BusConfig.from_env`.

Before the table, the range checks of the values a run is configured with, one
function per value. Each takes the value as given (a string from a command line or a
variable) and returns it parsed, or raises ValueError saying why not, in one line.
The CLI uses them as argparse types (lasp/arguments.py), so a bad value is refused
where it is parsed, before anything starts; the launcher's pre-flight
(lasp/experiment/preflight.py) applies the same functions to the values a topology
hands its services, so a compose file, an `--env` or a grid cannot slip past them.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from .compute.cpu_budget import check_period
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


@dataclass(frozen=True)
class Setting:
    env: str
    default: str  # "" = unset (the option has no default value)
    help: str
    compose: str | None = None  # the topology's own choice where it differs (docker-compose.yml)
    # the services' command-line flag and range check (the checks above) where the value
    # has one: argparse (lasp/arguments.add_setting) and the launcher's pre-flight
    # (lasp/experiment/preflight.py) both take them from here
    flag: str | None = None
    check: Callable[[str], Any] | None = None


GRACE_MS = 50.0  # an answer counts for its query if it arrived by w(t_q) + grace
DETECTOR = "lasp"  # the shipped model; `replay` plays a results file
PROFILE = "orin"  # the latency profile the benchmark is quoted on; "none" turns padding off
WORKER = "detector-0"  # the detector worker's name (compensators follow any worker)

SETTINGS: dict[str, Setting] = {
    s.env: s
    for s in (
        Setting("LASP_RUN", "bench", "run id: the key space lasp/<run>/..."),
        Setting("LASP_METRICS_PORT", "0", "Prometheus /metrics port, 0 = off"),
        Setting("LASP_METRICS_ADDR", "0.0.0.0", "address the /metrics port binds (lasp bench: "
                "127.0.0.1; compose: every interface of the container, for Prometheus)"),
        Setting("LASP_LOG_LEVEL", "INFO", "log level"),
        Setting("LASP_UPSTREAM_TIMEOUT", "5", "seconds the replayer may be gone (its "
                "liveliness token) before a service ends its run; rides out a router restart",
                flag="--upstream-timeout", check=wait_seconds),
        Setting("LASP_DATA", "", "dataroot (nuScenes layout)"),
        Setting("LASP_SPLIT", "", "scenes of this split in splits.json (default: all)",
                compose="val"),
        Setting("LASP_RATE", "1.0", "playback speed: 2 plays twice as fast as real time (the "
                "detector pads to profile latency / rate of wall time: profile latencies are "
                "data time)", flag="--rate", check=playback_rate),
        Setting("LASP_WAIT_FOR", "", "comma-separated services the replayer awaits"),
        Setting("LASP_REPLAYER_NICE", "-10", "scheduling niceness of the replayer"),
        Setting("LASP_REPLAYER_RT_PRIORITY", "10", "SCHED_FIFO priority of the replayer's "
                "timer thread (0 = off)"),
        Setting("LASP_OUT", "runs/latest", "the scorer's run folder"),
        Setting("LASP_GRACE_MS", f"{GRACE_MS:g}",
                "grace after w(t_q) an answer may arrive by (ms)", flag="--grace-ms",
                check=grace_ms),
        Setting("LASP_LIVE_EVERY", "5", "seconds between the scorer's live scores, 0 = off"),
        Setting("LASP_DETECTOR_LABEL", "", "what produced the detections (report)"),
        Setting("LASP_METHOD", "", "compensation method of a compensator"),
        Setting("LASP_WORKER", "", f"detector worker name (detector: default {WORKER}; "
                "compensator: the worker to follow, default any)"),
        Setting("LASP_DETECTOR", DETECTOR, "detector plugin: lasp or replay"),
        Setting("LASP_RESULTS", "", "results file of the replay plugin",
                compose="/runs/inputs/noisy_gt.json"),
        Setting("LASP_CHECKPOINT", "", "model checkpoint of the lasp plugin (default: shipped)",
                compose="/models/lasp_small.pt"),
        Setting("LASP_CPUS", "0", "CPU share of the detector worker (e.g. 0.5); 0 or "
                "unlimited = no limit", compose="1.0", flag="--cpus", check=cpu_share),
        Setting("LASP_PROFILE", PROFILE, "latency profile name or file, e.g. orin; none = no "
                "padding", flag="--profile", check=latency_profile),
        Setting("LASP_THREADS", "", "compute threads of the detector plugin; default "
                "ceil(--cpus) under a share, else the plugin's own", flag="--threads",
                check=thread_count),
        Setting("LASP_CFS_PERIOD_US", "10000", "CFS period of the CPU quota, 1000..1000000 us",
                flag="--cfs-period-us", check=check_period),
        Setting("LASP_PRECISION", "fp32", "inference precision: fp32 or bf16"),
        Setting("LASP_PIN_COMPUTE", "1", "1: the detector's compute child runs on the last "
                "ceil(LASP_CPUS) CPUs only (0: anywhere)"),
        Setting("LASP_ISOLATION", "process", "where the detector plugin runs under its quota: "
                "process (a child, its own GIL) or thread"),
    )
}


def default(env: str, environ: Mapping[str, str] | None = None) -> str | None:
    """The value of setting `env`: the environment's if set and non-empty, else its default.

    None when neither gives one. An unknown name is a programming error (KeyError).
    """
    setting = SETTINGS[env]
    value = (os.environ if environ is None else environ).get(env, "")
    return value or setting.default or None
