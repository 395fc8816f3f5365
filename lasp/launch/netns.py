"""Test hosts on one machine: two Linux network namespaces joined by a veth pair.

`TwoHosts` builds host `a` (10.203.0.1/30) and host `b` (10.203.0.2/30), each with its
own loopback, and nothing else: no route leaves the pair, so whatever runs inside can
only reach the other namespace and itself. `shape()` constrains the link with tc on
both ends (a symmetric link): `rate_mbit` with the tbf rate limiter, `delay_ms` with
netem — which some kernels (this project's CI machine among them) do not have; ask
`netem_unavailable()` first. Deleting a namespace deletes its end of the veth and its
qdiscs, so `down()` leaves nothing behind.

`Placement` tells `lasp bench` (lasp.launch.launcher) which services run on which host.
Everything here needs root and the `ip`/`tc` commands (Debian's iproute2).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field, replace
from itertools import count

from .compose import LocalService

ADDRESSES = {"a": "10.203.0.1", "b": "10.203.0.2"}  # a private /30: the only addresses used
PREFIX_LEN = 30
_serial = count()


class NetnsError(RuntimeError):
    """A namespace, link or qdisc could not be set up (the message says which command)."""


def run_tool(argv: list[str], timeout: float = 15.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        argv, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL
    )


def check_tool(argv: list[str]) -> str:
    r = run_tool(argv)
    if r.returncode != 0:
        raise NetnsError(f"`{' '.join(argv)}` failed: {(r.stderr or r.stdout).strip()}")
    return r.stdout


_TBF_PROBE = "tc qdisc add dev lpa root tbf rate 8mbit burst 32kbit latency 400ms"
_NETEM_PROBE = "tc qdisc add dev lo root netem delay 1ms"


def netns_unavailable() -> str | None:
    """Why test hosts cannot be built here, or None if they can (probed, not guessed)."""
    if shutil.which("ip") is None or shutil.which("tc") is None:
        return "the ip and tc commands are missing (install Debian's iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root"
    probe = f"laspprobe{os.getpid()}"
    r = run_tool(["ip", "netns", "add", probe])
    if r.returncode != 0:
        return f"`ip netns add` is not permitted here: {r.stderr.strip()}"
    try:
        r = run_tool(["ip", "-n", probe, "link", "add", "lpa", "type", "veth", "peer", "name",
                      "lpb"])
        if r.returncode != 0:
            return f"no veth pairs here: {r.stderr.strip()}"
        r = run_tool(["ip", "netns", "exec", probe, *_TBF_PROBE.split()])
        if r.returncode != 0:
            return f"no tbf qdisc here: {r.stderr.strip()}"
    finally:
        run_tool(["ip", "netns", "del", probe])
    return None


def netem_unavailable() -> str | None:
    """Why a netem delay cannot be set here (e.g. the kernel lacks sch_netem), or None."""
    reason = netns_unavailable()
    if reason:
        return reason
    probe = f"laspnetem{os.getpid()}"
    check_tool(["ip", "netns", "add", probe])
    try:
        r = run_tool(["ip", "netns", "exec", probe, *_NETEM_PROBE.split()])
        if r.returncode != 0:
            return f"this kernel has no netem qdisc (sch_netem): tc said {r.stderr.strip()!r}"
    finally:
        run_tool(["ip", "netns", "del", probe])
    return None


@dataclass(frozen=True)
class LinkShape:
    """A constraint on the link between the hosts, applied to both directions."""

    rate_mbit: float | None = None  # tbf rate limit
    delay_ms: float | None = None  # netem one-way delay (needs sch_netem)
    burst_kbit: float = 32.0  # tbf bucket
    queue_ms: float = 400.0  # tbf `latency`: the longest a packet may wait before it is dropped

    def __post_init__(self) -> None:
        if self.rate_mbit is not None and not self.rate_mbit > 0:
            raise ValueError(f"rate_mbit must be > 0, got {self.rate_mbit}")
        if self.delay_ms is not None and not self.delay_ms >= 0:
            raise ValueError(f"delay_ms must be >= 0, got {self.delay_ms}")

    @property
    def empty(self) -> bool:
        return self.rate_mbit is None and not self.delay_ms

    def describe(self) -> str:
        parts = []
        if self.rate_mbit is not None:
            parts.append(f"tbf {self.rate_mbit:g} Mbit/s")
        if self.delay_ms:
            parts.append(f"netem {self.delay_ms:g} ms")
        return " + ".join(parts) or "unconstrained veth"

    def tc_commands(self, dev: str) -> list[list[str]]:
        """The `tc` argument lists that put this shape on `dev` (run inside its namespace)."""
        tbf = []
        if self.rate_mbit is not None:
            tbf = ["tbf", "rate", f"{self.rate_mbit:g}mbit", "burst", f"{self.burst_kbit:g}kbit",
                   "latency", f"{self.queue_ms:g}ms"]  # fmt: skip
        if self.delay_ms and self.rate_mbit is not None:
            return [
                [
                    "tc",
                    "qdisc",
                    "add",
                    "dev",
                    dev,
                    "root",
                    "handle",
                    "1:",
                    "netem",
                    "delay",
                    f"{self.delay_ms:g}ms",
                ],
                ["tc", "qdisc", "add", "dev", dev, "parent", "1:1", "handle", "10:", *tbf],
            ]
        if self.delay_ms:
            return [
                ["tc", "qdisc", "add", "dev", dev, "root", "netem", "delay", f"{self.delay_ms:g}ms"]
            ]
        if self.rate_mbit is not None:
            return [["tc", "qdisc", "add", "dev", dev, "root", *tbf]]
        return []


class TwoHosts:
    """Hosts `a` and `b` (namespaces) on one veth pair; a context manager that cleans up."""

    def __init__(self, tag: str | None = None) -> None:
        tag = tag or f"{os.getpid() % 100000}x{next(_serial)}"
        self.ns = {h: f"lasp{tag}{h}" for h in ADDRESSES}
        self.dev = {h: f"lv{tag}{h}"[:15] for h in ADDRESSES}
        self.shape_now = LinkShape()
        self._up = False

    def address(self, host: str) -> str:
        return ADDRESSES[host]

    def prefix(self, host: str) -> list[str]:
        """Prepend to an argv to run it on `host`."""
        return ["ip", "netns", "exec", self.ns[host]]

    def up(self) -> TwoHosts:
        try:
            for h in ADDRESSES:
                check_tool(["ip", "netns", "add", self.ns[h]])
                self._up = True
            a, b = self.dev["a"], self.dev["b"]
            check_tool(
                [
                    "ip",
                    "-n",
                    self.ns["a"],
                    "link",
                    "add",
                    a,
                    "type",
                    "veth",
                    "peer",
                    "name",
                    b,
                    "netns",
                    self.ns["b"],
                ]
            )
            for h, addr in ADDRESSES.items():
                n = self.ns[h]
                check_tool(["ip", "-n", n, "addr", "add", f"{addr}/{PREFIX_LEN}", "dev",
                            self.dev[h]])
                check_tool(["ip", "-n", n, "link", "set", self.dev[h], "up"])
                check_tool(["ip", "-n", n, "link", "set", "lo", "up"])
        except (NetnsError, OSError, subprocess.TimeoutExpired):
            self.down()
            raise
        return self

    def shape(self, link: LinkShape) -> None:
        """Replace the link's constraint (both ends) with `link`."""
        self.unshape()
        for h in ADDRESSES:
            for argv in link.tc_commands(self.dev[h]):
                check_tool([*self.prefix(h), *argv])
        self.shape_now = link

    def unshape(self) -> None:
        for h in ADDRESSES:
            run_tool([*self.prefix(h), "tc", "qdisc", "del", "dev", self.dev[h], "root"])
        self.shape_now = LinkShape()

    def qdiscs(self) -> dict[str, str]:
        """`tc -s qdisc show` of each end (what is in force, with its counters)."""
        return {
            h: run_tool([*self.prefix(h), "tc", "-s", "qdisc", "show", "dev", self.dev[h]]).stdout
            for h in ADDRESSES
        }

    def can_connect(self, host: str, address: str, port: int) -> bool:
        """Whether a TCP connection from `host` to address:port succeeds now."""
        code = (
            "import socket,sys\n"
            f"try: socket.create_connection(({address!r}, {port}), 1).close()\n"
            "except OSError: sys.exit(1)"
        )
        try:
            return run_tool([*self.prefix(host), sys.executable, "-c", code], 10).returncode == 0
        except subprocess.TimeoutExpired:
            return False

    def down(self) -> None:
        """Delete both namespaces (their veth ends and qdiscs go with them)."""
        for n in self.ns.values():
            r = run_tool(["ip", "netns", "del", n])
            if r.returncode != 0 and "No such file" not in r.stderr and self._up:
                print(f"netns: could not delete {n}: {r.stderr.strip()}", file=sys.stderr)
        self._up = False

    def __enter__(self) -> TwoHosts:
        return self.up()

    def __exit__(self, *exc: object) -> None:
        self.down()


@dataclass
class Placement:
    """Which test host each service of a `lasp bench` topology runs on."""

    hosts: TwoHosts
    services: dict[str, str] = field(default_factory=dict)  # service name -> "a" | "b"
    default: str = "b"

    def host_of(self, service: str) -> str:
        return self.services.get(service, self.default)

    def address_of(self, service: str) -> str:
        return self.hosts.address(self.host_of(service))

    def place(self, svc: LocalService) -> LocalService:
        """The service as started on its host: `ip netns exec`, the router's address, no SHM;
        what the local plan bound to loopback (a listen endpoint, metrics) is bound to the
        host's own address instead, where the other host and the scraper reach it."""
        router, mine = self.address_of("router"), self.address_of(svc.name)
        env = dict(svc.env)
        if "LASP_ZENOH_CONNECT" in env:
            env["LASP_ZENOH_CONNECT"] = env["LASP_ZENOH_CONNECT"].replace("127.0.0.1", router)
        env["LASP_ZENOH_SHM"] = "false"
        env["LASP_METRICS_ADDR"] = mine
        argv = [a.replace("/127.0.0.1:", f"/{mine}:") for a in svc.argv]
        return replace(svc, argv=[*self.hosts.prefix(self.host_of(svc.name)), *argv], env=env)

    def can_connect(self, service: str, port: int) -> bool:
        """Whether `service`'s port answers, tried from its own host."""
        return self.hosts.can_connect(self.host_of(service), self.address_of(service), port)
