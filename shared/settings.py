"""Every `LASP_*` setting a service reads, with its one default, in one table.

Services take their option defaults from here (`default("LASP_RATE")`); docker
compose writes the same defaults as `${LASP_RATE:-1.0}`, or the topology's own
choice stated in the `compose` column (a test holds the file to this table);
`lasp bench` passes its options on as these variables. The transport's own
`LASP_ZENOH_*` variables are read by `BusConfig.from_env`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from .cpu_budget import check_period
from .options import cpu_share, grace_ms, latency_profile, playback_rate, thread_count, wait_seconds


@dataclass(frozen=True)
class Setting:
    env: str
    default: str  # "" = unset (the option has no default value)
    help: str
    compose: str | None = None  # the topology's own choice where it differs (docker-compose.yml)
    # the services' command-line flag and range check (shared/options.py) where the value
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
