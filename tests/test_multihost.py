"""Services on separate hosts: the detector worker in one network namespace, the rest in
another, a veth pair between them, the link constrained with tc.

The test hosts are built here (lasp.launch.netns: 10.203.0.1/30 and 10.203.0.2/30,
nothing routed beyond them; Zenoh scouting off, so only those addresses and loopback
are ever dialled). Each run is the compose topology (`run_bench` with a placement),
every service started with `ip netns exec` and shared memory off, so frames really
cross the link. Needs root; skipped with the reason where namespaces are not permitted.
"""

from __future__ import annotations

import re
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path

import pytest
from helpers.reports import assert_every_tick_answered, compensator_rows
from helpers.world import make_world
from helpers.zenoh import free_port, wait_for

from lasp.launch.compose import REPO, derive_compose
from lasp.launch.launcher import BenchConfig, BenchResult, run_bench
from lasp.launch.netns import (
    LinkShape,
    Placement,
    TwoHosts,
    netem_unavailable,
    netns_unavailable,
)

pytestmark = pytest.mark.slow

RATE_MBIT = 8.0
OFFSET = re.compile(r"clock offset to the replayer (-?\d+) us \(delay (\d+) us\)")
FRAMES = 72  # the val scene: 6 s at 12 Hz


@pytest.fixture(scope="module")
def hosts():
    reason = netns_unavailable()
    if reason:
        pytest.skip(f"no test hosts: {reason}")
    with TwoHosts() as h:
        yield h
    for ns in h.ns.values():  # the namespaces (and their veth ends and qdiscs) are gone
        assert ns not in subprocess.run(["ip", "netns", "list"], capture_output=True,
                                        text=True).stdout  # fmt: skip


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """320x180 cameras: a 6-camera frame is ~70 KB of JPEG, ~70 ms on an 8 Mbit/s link."""
    return make_world(
        tmp_path_factory.mktemp("multihost-world"),
        scenes=2,
        duration=6.0,
        width=320,
        height=180,
        split_val=0.5,
    )


@pytest.fixture(scope="module")
def compose(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The repo's topology with two compensators (2 cores run ten processes otherwise)."""
    import yaml

    doc, _ = derive_compose(["zero-hold", "constant-velocity"])
    path = tmp_path_factory.mktemp("multihost-compose") / "compose.yml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _netns_pids(ns: str) -> set[int]:
    out = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout
    return {int(x) for x in out.split()}


def _run(hosts: TwoHosts, world: Path, compose: Path, runs: Path, run: str,
         env: dict[str, str] | None = None, during: Callable[[], None] | None = None) -> tuple:
    """One run, detector on host a; checks from outside that each service ran where placed
    (`during` runs once they are all placed)."""
    cfg = BenchConfig(
        data=world,
        runs=runs,
        run=run,
        compose=compose,
        project_dir=REPO,
        timeout_s=150,
        env={"LASP_PROFILE": "rtx3090", "LASP_SPLIT": "val", "LASP_DETECTOR": "replay",
             **(env or {})},
        placement=Placement(hosts, {"detector": "a"}, default="b"),
    )
    box: dict = {}
    th = threading.Thread(target=lambda: box.setdefault("r", run_bench(cfg)), daemon=True)
    th.start()
    pids_file = runs / run / "pids.json"
    seen: dict[str, set[int]] = {}

    def placed() -> bool:
        import json

        try:
            pids = json.loads(pids_file.read_text())
        except (OSError, ValueError):
            return False
        if "replayer" not in pids:
            return False
        seen["a"], seen["b"] = _netns_pids(hosts.ns["a"]), _netns_pids(hosts.ns["b"])
        seen["pids"] = pids
        return pids["detector"] in seen["a"] and pids["replayer"] in seen["b"]

    assert wait_for(placed, 60, 0.2), f"services not found in their namespaces: {seen}"
    pids = seen["pids"]
    assert pids["router"] in seen["b"] and pids["scorer"] in seen["b"]
    assert pids["detector"] not in seen["b"]
    if during is not None:
        during()
    qdiscs_during = hosts.qdiscs()
    th.join(200)
    assert not th.is_alive(), "the run did not end"
    result: BenchResult = box["r"]
    assert result.error is None, result.error
    assert result.report is not None, f"no report; logs in {result.run_dir / 'logs'}"
    assert all(c == 0 for c in result.exit_codes.values()), result.exit_codes
    return result, qdiscs_during, hosts.qdiscs()


def _sent_bytes(tc_show: str) -> int:
    m = re.search(r"Sent (\d+) bytes", tc_show)
    return int(m.group(1)) if m else 0


def test_detector_on_its_own_host_behind_a_rate_limited_link(
    hosts: TwoHosts, world: Path, compose: Path, tmp_path: Path
) -> None:
    runs = tmp_path / "runs"
    hosts.unshape()
    free, _, _ = _run(hosts, world, compose, runs, "veth")
    hosts.shape(LinkShape(rate_mbit=RATE_MBIT, burst_kbit=32, queue_ms=400))
    try:
        slow, during, after = _run(hosts, world, compose, runs, "tbf")
    finally:
        hosts.unshape()
    assert "tbf" in during["b"] and "rate 8Mbit" in during["b"]
    fw, sw = free.report["workers"]["detector-0"], slow.report["workers"]["detector-0"]
    for r in (free.report, slow.report):
        assert r["queries"] == FRAMES
        assert set(compensator_rows(r["methods"])) == {"zero-hold", "constant-velocity"}
        assert_every_tick_answered(r)
    # the frames crossed the link (not shared memory): host b's end sent them all
    per_frame = _sent_bytes(after["b"]) / sw["frames_published"]
    assert per_frame > 40_000, after["b"]
    # ... and a frame needs size / rate on the wire: the worker sees them that much later
    wire_ms = per_frame * 8 / (RATE_MBIT * 1e6) * 1e3
    f50, s50 = fw["frame_transport_ms"]["p50"], sw["frame_transport_ms"]["p50"]
    print(
        f"\nframe transport p50: {f50:.1f} ms unconstrained veth, {s50:.1f} ms at "
        f"{RATE_MBIT:g} Mbit/s ({per_frame / 1e3:.0f} KB/frame = {wire_ms:.0f} ms on the wire);"
        f" p95 {fw['frame_transport_ms']['p95']:.1f} / {sw['frame_transport_ms']['p95']:.1f} ms;"
        f" clock offset {fw['clock_offset_us']} / {sw['clock_offset_us']} us;"
        f" detection age p50 (zero-hold) "
        f"{free.report['methods']['zero-hold']['detection_age_ms']['p50']:.0f} / "
        f"{slow.report['methods']['zero-hold']['detection_age_ms']['p50']:.0f} ms"
    )
    # the free link costs a frame far less than the shaped link's wire time alone (a
    # figure of the run, not of the host: load delays both runs' receivers alike)
    assert f50 < 0.5 * wire_ms
    assert s50 > f50 + 0.5 * wire_ms
    assert s50 > 0.5 * wire_ms
    # the link delay shows downstream too: answers are built from older frames
    assert (
        slow.report["methods"]["zero-hold"]["detection_age_ms"]["p50"]
        > free.report["methods"]["zero-hold"]["detection_age_ms"]["p50"]
    )
    # the clock probe crossed the namespaces: the worker's offset is recorded, and since
    # both hosts read one kernel clock it is only the probe's asymmetry, at most half its
    # round trip (the delay the detector logged with it), whatever the host's load
    for run, w in ((free, fw), (slow, sw)):
        log = (run.run_dir / "logs" / "detector.log").read_text()
        probes = {int(o): int(d) for o, d in OFFSET.findall(log)}
        assert w["clock_offset_us"] in probes, (w["clock_offset_us"], probes)
        assert abs(w["clock_offset_us"]) <= probes[w["clock_offset_us"]] / 2 + 100


def test_netem_delay_between_hosts(
    hosts: TwoHosts, world: Path, compose: Path, tmp_path: Path
) -> None:
    reason = netem_unavailable()
    if reason:
        pytest.skip(f"netem delay not tested: {reason} (the rate-limit test covers the link)")
    hosts.shape(LinkShape(delay_ms=40.0))
    try:
        slow, during, _ = _run(hosts, world, compose, tmp_path / "runs", "netem")
    finally:
        hosts.unshape()
    assert "netem" in during["b"]
    w = slow.report["workers"]["detector-0"]
    # one-way 40 ms each way: frames arrive >= 40 ms late; the NTP probe sees a symmetric
    # path, so the offset stays small
    assert w["frame_transport_ms"]["p50"] > 30.0
    assert abs(w["clock_offset_us"]) < 10_000


_STRANGER = """
import sys
from lasp.shared.bus import Bus, BusConfig, BusError
user, password = sys.argv[2] or None, sys.argv[3] or None
cfg = BusConfig(mode="client", connect=(sys.argv[1],), multicast_scouting=False,
                shared_memory=False, user=user, password=password)
try:
    Bus(cfg, "auth").close()
    print("joined")
except BusError:
    print("refused")
"""


def test_an_authenticated_run_across_hosts_refuses_strangers(
    hosts: TwoHosts, world: Path, compose: Path, tmp_path: Path
) -> None:
    """Zenoh's user-password authentication on (docs/deploy.md): every service of the run
    presents the run's credentials and the router admits only those; a session from the
    detector's host with a wrong password, or with none, is refused while the run goes on."""
    users = tmp_path / "zenoh_users.txt"
    users.write_text("lasp:multi-host-secret\n")
    port = free_port()
    env = {"LASP_ZENOH_USER": "lasp", "LASP_ZENOH_PASSWORD": "multi-host-secret",
           "LASP_ZENOH_AUTH_FILE": str(users), "LASP_ROUTER_PORT": str(port)}
    endpoint = f"tcp/{hosts.address('b')}:{port}"
    tried: dict[str, str] = {}

    def strangers() -> None:
        for label, user, password in (("wrong password", "lasp", "guess"),
                                      ("no credentials", "", ""),
                                      ("the run's own", "lasp", "multi-host-secret")):
            res = subprocess.run([*hosts.prefix("a"), sys.executable, "-c", _STRANGER,
                                  endpoint, user, password],
                                 capture_output=True, text=True, timeout=60)
            tried[label] = res.stdout.strip() or res.stderr.strip()[-200:]

    hosts.unshape()
    result, _, _ = _run(hosts, world, compose, tmp_path / "runs", "auth", env, strangers)
    assert tried == {"wrong password": "refused", "no credentials": "refused",
                     "the run's own": "joined"}
    r = result.report
    assert r["queries"] == FRAMES
    assert_every_tick_answered(r)
    assert "multi-host-secret" not in (result.run_dir / "logs" / "router.log").read_text()
