"""A second Docker engine on this machine, in a network namespace of its own: the second
node of a two-node swarm without a second machine (tests/test_swarm_two_nodes.py, and
docs/deploy.md "Docker Swarm (two nodes)").

`EdgeLink` makes the namespace and joins it to this host's own namespace by a veth pair
(the host end 10.204.0.1/30, the namespace end .2): the one link between the two "hosts",
which tc can rate-limit (:class:`~lasp.launch.netns.LinkShape`) as
tests/test_multihost.py does. Only routes to the pair's own /30 and to the swarm manager's
address exist in the namespace, so nothing else is reached from it.

`NetnsEngine` runs a `dockerd` there with a root of its own: its `--data-root`,
`--exec-root`, socket (`-H unix://ROOT/docker.sock`), `--pidfile`, `--config-file` (the
host's /etc/docker/daemon.json is not read) and `--cgroup-parent`, so nothing is shared
with the host's engine but the kernel, the images it is given (`docker save | docker -H
... load`) and the files its containers bind-mount. `ip netns exec` gives the process a
private mount namespace with the namespace's own /sys, which has no cgroup hierarchies
(dockerd then fails: "Devices cgroup isn't mounted"), so the start script mounts the ones
the host has (the same hierarchies, so the engine's limits are the kernel's), hides
/run/containerd and /run/docker (dockerd would take a containerd found there for its own),
names the node in a UTS namespace of its own, and execs dockerd, which starts its own
containerd under the exec root.

`down()` undoes it all, also after a failure: the node leaves the swarm, dockerd is
stopped (its containers with it), what is left in the namespace or the engine's cgroups
is killed, the namespace (and with it both ends of the veth) deleted, the cgroups and the
root removed. Needs root, iproute2's `ip`/`tc` and Docker's `dockerd`/`docker`.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path

from lasp.launch.netns import LinkShape, NetnsError, check_tool, netns_unavailable, run_tool

from .stack import SwarmError, docker

HOST_ADDR, NODE_ADDR, PREFIX_LEN = "10.204.0.1", "10.204.0.2", 30
CGROUP_ROOT = "/sys/fs/cgroup"
_MOUNT_FLAGS = {"rw", "ro", "relatime", "noatime", "nosuid", "nodev", "noexec", "seclabel"}
_HIDDEN = ("/run/containerd", "/run/docker")  # the host engine's: never found by this one
STATE_FILE = "node.json"  # in the engine's root: what `attach` needs to take the node down


class EngineError(RuntimeError):
    """The namespaced engine could not be set up (the message says which step and why)."""


def engine_unavailable() -> str | None:
    """Why a namespaced engine cannot run here, or None (probed: namespaces, veth, tbf,
    the Docker binaries, the VXLAN links an overlay network needs)."""
    reason = netns_unavailable()
    if reason:
        return reason
    for tool, package in (("dockerd", "docker.io"), ("docker", "docker.io"),
                          ("unshare", "util-linux")):
        if shutil.which(tool) is None:
            return f"no {tool} command (install Debian's {package})"
    probe = f"laspvx{os.getpid()}"
    check_tool(["ip", "netns", "add", probe])
    try:
        r = run_tool(["ip", "-n", probe, "link", "add", "lvx", "type", "vxlan", "id", "42",
                  "dstport", "4789"])
        if r.returncode != 0:
            return f"no VXLAN links here (an overlay network needs them): {r.stderr.strip()}"
    finally:
        run_tool(["ip", "netns", "del", probe])
    return None


class EdgeLink:
    """Network namespace `ns`, joined by a veth pair to this host's namespace (or to the
    namespace `host_ns`, where a manager engine of its own runs); a context manager that
    deletes it (the pair goes with it)."""

    def __init__(self, tag: str, host_addr: str = HOST_ADDR, node_addr: str = NODE_ADDR,
                 host_ns: str | None = None) -> None:
        self.ns = f"laspedge{tag}"
        self.host_dev, self.node_dev = f"lph{tag}"[:15], f"lpn{tag}"[:15]
        self.host_addr, self.node_addr = host_addr, node_addr
        self.host_ns = host_ns
        self._up = False

    def prefix(self) -> list[str]:
        """Prepend to an argv to run it in the namespace."""
        return ["ip", "netns", "exec", self.ns]

    def _host(self, argv: list[str]) -> list[str]:
        """`argv` run on the host side of the link."""
        return argv if self.host_ns is None else ["ip", "netns", "exec", self.host_ns, *argv]

    def up(self) -> EdgeLink:
        try:
            check_tool(["ip", "netns", "add", self.ns])
            self._up = True
            check_tool(self._host(["ip", "link", "add", self.host_dev, "type", "veth", "peer",
                               "name", self.node_dev, "netns", self.ns]))
            check_tool(self._host(["ip", "addr", "add", f"{self.host_addr}/{PREFIX_LEN}", "dev",
                               self.host_dev]))
            check_tool(self._host(["ip", "link", "set", self.host_dev, "up"]))
            check_tool(["ip", "-n", self.ns, "addr", "add", f"{self.node_addr}/{PREFIX_LEN}",
                    "dev", self.node_dev])
            check_tool(["ip", "-n", self.ns, "link", "set", self.node_dev, "up"])
            check_tool(["ip", "-n", self.ns, "link", "set", "lo", "up"])
        except (NetnsError, OSError, subprocess.TimeoutExpired):
            self.down()
            raise
        return self

    def route_to(self, address: str) -> None:
        """Reach `address` (one of this host's own, e.g. the swarm manager's) over the veth."""
        if address != self.host_addr:
            check_tool(["ip", "-n", self.ns, "route", "replace", f"{address}/32", "via",
                    self.host_addr, "dev", self.node_dev])

    def shape(self, link: LinkShape) -> None:
        """Constrain both directions of the link with `link` (replacing what was there)."""
        self.unshape()
        for argv in link.tc_commands(self.host_dev):
            check_tool(self._host(argv))
        for argv in link.tc_commands(self.node_dev):
            check_tool([*self.prefix(), *argv])

    def unshape(self) -> None:
        run_tool(self._host(["tc", "qdisc", "del", "dev", self.host_dev, "root"]))
        run_tool([*self.prefix(), "tc", "qdisc", "del", "dev", self.node_dev, "root"])

    def qdiscs(self) -> dict[str, str]:
        """`tc -s qdisc show` of each end ("host", "node"): what is in force, its counters."""
        show = ["tc", "-s", "qdisc", "show", "dev"]
        return {"host": run_tool(self._host([*show, self.host_dev])).stdout,
                "node": run_tool([*self.prefix(), *show, self.node_dev]).stdout}

    def pids(self) -> list[int]:
        out = run_tool(["ip", "netns", "pids", self.ns]).stdout
        return [int(x) for x in out.split()]

    def down(self, timeout: float = 15.0) -> None:
        """Delete the namespace (its veth end, hence the pair, goes with it), and wait until
        the kernel has freed the host's end (it does so a moment later)."""
        if self._up:
            r = run_tool(["ip", "netns", "del", self.ns])
            if r.returncode != 0 and "No such file" not in r.stderr:
                raise NetnsError(f"could not delete namespace {self.ns}: {r.stderr.strip()}")
        self._up = False
        deadline = time.monotonic() + timeout
        while run_tool(self._host(["ip", "link", "show", self.host_dev])).returncode == 0:
            if time.monotonic() > deadline:
                raise NetnsError(f"{self.host_dev} still exists {timeout:g} s after its "
                                 f"namespace {self.ns} was deleted")
            time.sleep(0.2)

    def __enter__(self) -> EdgeLink:
        return self.up()

    def __exit__(self, *exc: object) -> None:
        self.down()


def _cgroup_mounts() -> list[tuple[str, str, str]]:
    """(fstype, mount point, options) of this host's cgroup file systems, parents first."""
    out = []
    with open("/proc/self/mounts", encoding="utf-8") as f:
        for line in f:
            _, mnt, fstype, opts = line.split()[:4]
            if not (mnt == CGROUP_ROOT or mnt.startswith(CGROUP_ROOT + "/")):
                continue
            if fstype in ("cgroup", "cgroup2") or (mnt == CGROUP_ROOT and fstype == "tmpfs"):
                kept = [o for o in opts.split(",") if o not in _MOUNT_FLAGS]
                out.append((fstype, mnt, ",".join(kept)))
    return sorted(out, key=lambda m: m[1].count("/"))


def start_script(hostname: str) -> str:
    """The shell lines run in the namespace before `exec dockerd "$@"`: this host's cgroup
    hierarchies mounted on the namespace's /sys, the host engine's run folders hidden."""
    lines = ["set -e", f"hostname {hostname}"]
    for fstype, mnt, opts in _cgroup_mounts():
        o = f" -o {opts}" if opts and fstype != "cgroup2" else ""
        o = " -o mode=755" if fstype == "tmpfs" else o
        lines.append(f"mkdir -p {mnt} && mount -t {fstype}{o} {fstype} {mnt}")
    if os.path.isdir(CGROUP_ROOT):
        for entry in sorted(os.listdir(CGROUP_ROOT)):  # cpu -> cpu,cpuacct and the like
            path = os.path.join(CGROUP_ROOT, entry)
            if os.path.islink(path):
                lines.append(f"ln -sfn {os.readlink(path)} {path}")
    for path in _HIDDEN:
        if os.path.isdir(path):
            lines.append(f"mount -t tmpfs -o mode=700 tmpfs {path}")
    lines.append('exec dockerd "$@"')
    return "\n".join(lines)


class NetnsEngine:
    """A dockerd in `link`'s namespace with everything of its own under `root`."""

    def __init__(self, link: EdgeLink, root: Path, hostname: str | None = None) -> None:
        self.link, self.root = link, root
        self.hostname = hostname or f"{os.uname().nodename}-{link.ns}"[:63]
        self.cgroup_parent = f"/{link.ns}"
        self.socket = root / "docker.sock"
        self.url = f"unix://{self.socket}"
        self.log = root / "dockerd.log"
        self.proc: subprocess.Popen | None = None  # started here
        self.pid: int | None = None  # dockerd's (also one started by another process)
        self.node_id: str | None = None
        if len(str(self.socket)) > 100:  # sun_path holds 108 bytes
            raise EngineError(f"{self.socket}: too long for a unix socket (use a shorter root)")

    def docker(self, *args: str, timeout: float = 120.0, check: bool = True) -> str:
        """`docker -H <this engine> ARGS`; its stdout (SwarmError when it fails)."""
        return docker("-H", self.url, *args, timeout=timeout, check=check)

    def start(self, timeout: float = 90.0) -> NetnsEngine:
        """Start dockerd and wait until it answers (EngineError with its log's end if not)."""
        for d in ("data", "exec"):
            (self.root / d).mkdir(parents=True, exist_ok=True)
        (self.root / "daemon.json").write_text("{}\n")
        args = ["--data-root", str(self.root / "data"), "--exec-root", str(self.root / "exec"),
                "-H", self.url, "--pidfile", str(self.root / "dockerd.pid"),
                "--config-file", str(self.root / "daemon.json"),
                "--cgroup-parent", self.cgroup_parent]
        argv = [*self.link.prefix(), "unshare", "--uts", "sh", "-c",
                start_script(self.hostname), "dockerd", *args]
        with open(self.log, "ab") as log:
            self.proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, start_new_session=True)
        self.pid = self.proc.pid  # ip netns exec, unshare and sh exec: dockerd's own pid
        deadline = time.monotonic() + timeout
        while True:
            if self.proc.poll() is not None:
                raise EngineError(f"dockerd in namespace {self.link.ns} exited with code "
                                  f"{self.proc.returncode}: {self.log_tail()}")
            if self.docker("info", "--format", "{{.ServerVersion}}", timeout=10,
                           check=False).strip():
                return self
            if time.monotonic() > deadline:
                raise EngineError(f"dockerd in namespace {self.link.ns} did not answer in "
                                  f"{timeout:g} s: {self.log_tail()}")
            time.sleep(0.5)

    def log_tail(self, lines: int = 6) -> str:
        try:
            return " | ".join(self.log.read_text(errors="replace").strip().splitlines()[-lines:])
        except OSError:
            return "(no log)"

    def load(self, images: Sequence[str], timeout: float = 600.0) -> float:
        """Copy `images` from the host's engine (`docker save | docker -H ... load`); the
        seconds it took."""
        t0 = time.monotonic()
        save = subprocess.Popen(["docker", "save", *images], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE)
        try:
            res = subprocess.run(["docker", "-H", self.url, "load", "-q"], stdin=save.stdout,
                                 capture_output=True, text=True, timeout=timeout)
        finally:
            if save.stdout is not None:
                save.stdout.close()
            save_err = save.communicate(timeout=60)[1].decode(errors="replace")
        if save.returncode != 0 or res.returncode != 0:
            raise EngineError(f"docker save {' '.join(images)} | docker load: "
                              f"{(save_err or res.stderr).strip()}")
        return time.monotonic() - t0

    def join(self, manager: str, token: str, port: int = 2377) -> str:
        """Join the swarm of the manager at `manager` as a worker, advertising the veth
        address; the new node's ID."""
        self.link.route_to(manager)
        self.docker("swarm", "join", "--token", token, "--advertise-addr",
                    self.link.node_addr, "--listen-addr", f"{self.link.node_addr}:{port}",
                    f"{manager}:{port}", timeout=120)
        self.node_id = self.docker("info", "--format", "{{.Swarm.NodeID}}").strip()
        return self.node_id

    def running(self) -> bool:
        """Whether this engine's dockerd runs (a pid reused by another process does not)."""
        if self.proc is not None:
            return self.proc.poll() is None
        if self.pid is None:
            return False
        try:
            stat = Path(f"/proc/{self.pid}/stat").read_text()
            cmdline = Path(f"/proc/{self.pid}/cmdline").read_bytes().decode(errors="replace")
        except OSError:
            return False
        return stat.rsplit(")", 1)[-1].split()[0] != "Z" and str(self.root) in cmdline

    def stop(self, timeout: float = 60.0) -> None:
        """Leave the swarm, stop dockerd (SIGTERM: its containers stop with it; SIGKILL
        after `timeout`), kill what is left in the namespace and the engine's cgroups."""
        if self.running() and self.pid is not None:
            self.docker("swarm", "leave", "--force", timeout=60, check=False)
            os.kill(self.pid, signal.SIGTERM)
            deadline = time.monotonic() + timeout
            while self.running():
                if time.monotonic() > deadline:
                    os.kill(self.pid, signal.SIGKILL)
                    deadline += 10.0
                time.sleep(0.2)
        if self.proc is not None:
            self.proc.wait(10)
        for _ in range(50):  # containerd, shims and containers the engine left behind
            left = set(self.link.pids()) | set(self._cgroup_pids())
            if not left:
                break
            for pid in left:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            time.sleep(0.1)
        self._remove_cgroups()
        self.proc = self.pid = None

    def _cgroup_dirs(self) -> list[Path]:
        """Every cgroup folder of the engine's --cgroup-parent, deepest first."""
        found: list[Path] = []
        for _, mnt, _ in _cgroup_mounts():
            top = Path(mnt) / self.cgroup_parent.lstrip("/")
            if top.is_dir():
                found.extend(p for p in top.rglob("*") if p.is_dir())
                found.append(top)
        return sorted(found, key=lambda p: len(p.parts), reverse=True)

    def _cgroup_pids(self) -> list[int]:
        pids: list[int] = []
        for d in self._cgroup_dirs():
            with contextlib.suppress(OSError):
                pids.extend(int(x) for x in (d / "cgroup.procs").read_text().split())
        return pids

    def _remove_cgroups(self) -> None:
        for d in self._cgroup_dirs():
            with contextlib.suppress(OSError):
                d.rmdir()


class TwoNodeSwarm:
    """This host's engine as the swarm manager and a namespaced engine as a worker labelled
    for the edge: a context manager that undoes all of it (a swarm it made is left, one it
    found is kept, less the worker's node).

    The manager must advertise an address the worker reaches: a swarm made here advertises
    the veth's host end; one found must advertise one of this host's addresses other than
    loopback (EngineError otherwise)."""

    def __init__(self, root: Path, images: Sequence[str], tag: str | None = None,
                 labels: Sequence[str] = ()) -> None:
        self.tag = tag or f"{os.getpid() % 100000}"
        self.link = EdgeLink(self.tag)
        self.engine = NetnsEngine(self.link, root)
        self.images, self.labels = list(images), list(labels)
        self.created_swarm = False
        self.load_s: float | None = None

    def up(self) -> TwoNodeSwarm:
        try:
            state = docker("info", "--format", "{{.Swarm.LocalNodeState}}").strip()
            manager = docker("info", "--format", "{{.Swarm.NodeAddr}}").strip()
            if state == "active" and (manager.startswith("127.") or not manager):
                raise EngineError(f"this engine's swarm advertises {manager or 'no address'}, "
                                  "which a second node cannot reach: `docker swarm init "
                                  "--advertise-addr <an address of this host>`")
            if state not in ("active", "inactive"):
                raise EngineError(f"this engine is in swarm state {state!r}")
            self.link.up()
            if state == "inactive":
                docker("swarm", "init", "--advertise-addr", self.link.host_addr)
                self.created_swarm = True
                manager = self.link.host_addr
            self.engine.start()
            self.load_s = self.engine.load(self.images)
            token = docker("swarm", "join-token", "-q", "worker").strip()
            node = self.engine.join(manager, token)
            for label in self.labels:
                docker("node", "update", "--label-add", label, node)
            self._wait_ready(node)
            self._save()
        except BaseException:
            self.down()
            raise
        return self

    def _save(self) -> None:
        state = {"tag": self.tag, "images": self.images, "pid": self.engine.pid,
                 "node_id": self.engine.node_id, "created_swarm": self.created_swarm}
        (self.engine.root / STATE_FILE).write_text(json.dumps(state) + "\n")

    @classmethod
    def attach(cls, root: Path) -> TwoNodeSwarm:
        """The node another process brought up with its root at `root` (to take it down)."""
        try:
            state = json.loads((root / STATE_FILE).read_text())
        except (OSError, ValueError) as exc:
            raise EngineError(f"no namespaced node at {root}: {exc}") from None
        two = cls(root, state["images"], tag=state["tag"])
        two.link._up = True
        two.engine.pid, two.engine.node_id = state["pid"], state["node_id"]
        two.created_swarm = bool(state["created_swarm"])
        return two

    def _wait_ready(self, node: str, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while True:
            status = docker("node", "inspect", "--format", "{{.Status.State}}", node,
                            check=False).strip()
            if status == "ready":
                return
            if time.monotonic() > deadline:
                raise EngineError(f"worker node {node} is {status or 'unknown'} after "
                                  f"{timeout:g} s: {self.engine.log_tail()}")
            time.sleep(0.5)

    def down(self) -> None:
        """Everything `up` made, in reverse, each step tried even when one before failed."""
        errors: list[str] = []

        def step(what: str, fn, *args: object) -> None:
            try:
                fn(*args)
            except (SwarmError, EngineError, NetnsError, OSError,
                    subprocess.TimeoutExpired) as exc:
                errors.append(f"{what}: {exc}")

        step("stopping the worker's engine", self.engine.stop)
        node = self.engine.node_id
        if node and not self.created_swarm:
            step("removing the worker's node", docker, "node", "rm", "--force", node)
        if self.created_swarm:
            step("leaving the swarm made for it", docker, "swarm", "leave", "--force")
            self.created_swarm = False
        step("deleting the namespace", self.link.down)
        if self.engine.root.exists():
            step("removing the engine's root", shutil.rmtree, self.engine.root)
        if errors:
            raise EngineError("; ".join(errors))

    def __enter__(self) -> TwoNodeSwarm:
        return self.up()

    def __exit__(self, *exc: object) -> None:
        self.down()
