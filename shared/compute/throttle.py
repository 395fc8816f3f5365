"""Limiting a worker to a CPU share, as compose's `cpus:` does.

Preferred: the kernel's CFS bandwidth control. The process makes its own cgroup
(cgroup v2 `cpu.max`, or v1 `cpu.cfs_period_us` + `cpu.cfs_quota_us`) with
quota = share x period — possible as root, or where the cgroup tree is
delegated. The period is short (default 10 ms, not the kernel's 100 ms). The
kernel takes periods of 1 ms .. 1 s and quotas of at least 1 ms; a share too
small for its period's 1 ms quota gets a longer period (stated in `describe()`;
the arithmetic is :mod:`lasp.shared.compute.cpu_budget`'s).
The quota is a cap; under contention the cgroup competes by its weight, and a
cgroup weighs as much as one task however many threads it runs, so its weight is
set to that of ceil(share) tasks (`cpu.shares` / `cpu.weight`, best effort): two
compute threads at share 2 are not squeezed into one task's worth by a busy host.

Where the quota goes:

* **per thread** (`limit_cpu(..., per_thread=True)`, the detector worker's
  choice): only the compute thread(s) are under the quota. A
  :class:`~lasp.shared.compute.thread.ComputeThread` enters the quota cgroup by
  its own TID before it runs anything, so every thread it creates afterwards —
  torch's OpenMP pool, which libgomp keeps per thread that opens a parallel region
  and creates on the first one — is created inside and inherits it. All torch work
  (the plugin's construction included) must run on that thread. The receiving
  threads (Zenoh's, the inbox pumps) and the main thread stay outside: a spent
  quota slows the detector like slower hardware and does not freeze the receiver.
  cgroup v1 moves a thread by its `tasks` file; v2 needs a threaded subtree (the
  process in a threaded domain `lasp-<name>-<pid>`, the quota in its threaded
  child `quota`, threads moved by `cgroup.threads`). `describe()` says e.g.
  `cfs-v1-thread:0.5 period 10 ms`. Caveat, measured in bench/bench_throttle.py:
  the threads share CPython's GIL, and a compute thread throttled while it holds
  the GIL holds up every Python thread (the receiver's callbacks included) until
  its quota refills, up to period x (1 - share). Plugins that spend their time in
  GIL-free native kernels (torch ops release it) are barely affected; Python-heavy
  plugins are.
* **whole process** (the fallback where per-thread placement is refused, and
  the default of `limit_cpu`): every thread, the receiving thread included, is
  frozen when the quota is spent, for up to period x (1 - s / threads), e.g.
  5 ms at 1 CPU on two busy threads with a 10 ms period, against 50 ms with
  100 ms. `describe()` says e.g. `cfs-v1:0.5 period 10 ms`.

Where the process cannot make a cgroup but already sits under a quota set from
outside (a container's `cpu_quota`/`cpu_period`: its cgroup is read-only inside), that
quota is the throttle (`cgroup-inherited:1 period 10 ms`) if it is the share asked
for; another share is refused (:class:`ShareMismatch`), since the run would otherwise
report a share it did not get. It covers the whole container, the receiving threads too.

Fallback, stated in every report: a duty cycle — after each frame the worker
idles (compute time) x (1/share - 1), which gives the same average throughput
but not the kernel's preemption inside a frame.

What the worker got is measured apart from the limit, in :mod:`lasp.shared.compute.cpu_meter`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from .cpu_budget import DEFAULT_PERIOD_US, cfs_budget, default_threads
from .cpu_meter import ThreadsCpuClock

log = logging.getLogger(__name__)

V1_TASK_WEIGHT = 1024  # cpu.shares of one nice-0 task (v1); cpu.weight 100 on v2
V2_TASK_WEIGHT = 100
CGROUP_ROOT = Path("/sys/fs/cgroup")
PROC_SELF = Path("/proc/self")


def inherited_budget(root: Path | None = None) -> tuple[int, int] | None:
    """(period, quota) µs of the CFS quota this process already sits under (e.g. a
    container's `cpu_quota`), or None. Read from its own cpu cgroup up to the mount."""
    base = root or CGROUP_ROOT
    mounts = [(True, base)] if (base / "cgroup.controllers").is_file() else []
    mounts += [(False, m) for m in (base / "cpu", base / "cpu,cpuacct")
               if (m / "cpu.cfs_quota_us").is_file()]
    for v2, mount in mounts:
        here = _own_cgroup(mount, v2)
        for cg in (here, *here.parents):
            if v2:
                text = _read(cg / "cpu.max")
            else:
                text = f"{_read(cg / 'cpu.cfs_quota_us')} {_read(cg / 'cpu.cfs_period_us')}"
            quota, period = [*text.split(), "max", "0"][:2]
            if quota.isdigit() and period.isdigit() and int(quota) > 0 and int(period) > 0:
                return int(period), int(quota)
            if cg == mount:
                break
    return None


class ShareMismatch(ValueError):
    """The process sits under a quota other than the share it was asked to run at."""


def _read(path: Path) -> str:
    try:
        return path.read_text().strip()
    except OSError:
        return ""


@dataclass
class Throttle:
    share: float | None  # CPUs (e.g. 0.5), None = unlimited
    # "none", "cfs-v2", "cfs-v1" (whole process), "cfs-v2-thread", "cfs-v1-thread"
    # (the threads that `enter`), "cgroup-inherited" (a quota set from outside, e.g. a
    # container's, on everything in it) or "duty-cycle"
    mechanism: str
    path: Path | None = None  # the quota cgroup
    period_us: int | None = None  # the CFS period (kernel mechanisms only)
    quota_us: int | None = None
    root: Path | None = None  # the mount of the cgroup hierarchy `path` is in
    origin: Path | None = None  # the cgroup the process came from (it returns there)
    outer: Path | None = None  # v2 per-thread: the threaded domain holding the process
    _cpu: ThreadsCpuClock = field(default_factory=ThreadsCpuClock, repr=False, compare=False)

    @property
    def per_thread(self) -> bool:
        """Only the threads that :meth:`enter` are under the quota (not the whole process)."""
        return self.mechanism.endswith("-thread")

    @property
    def _threads_file(self) -> str:
        return "cgroup.threads" if self.mechanism.startswith("cfs-v2") else "tasks"

    def describe(self) -> str:
        """E.g. `cfs-v1-thread:0.5 period 10 ms`, `cfs-v1:1 period 10 ms`, `duty-cycle:0.5`."""
        if self.share is None:
            return "none"
        if self.period_us is None:
            return f"{self.mechanism}:{self.share:g}"
        return f"{self.mechanism}:{self.share:g} period {self.period_us / 1000:g} ms"

    def enter(self, tid: int | None = None) -> None:
        """Put a thread of this process (default: the calling one) under the quota.

        Per-thread placement only (a no-op otherwise: there the whole process is
        under it, or nothing is). Threads the entered thread creates afterwards
        inherit the cgroup; threads it created before do not. Raises OSError if the
        kernel refuses.
        """
        if not self.per_thread or self.path is None:
            return
        tid = threading.get_native_id() if tid is None else tid
        (self.path / self._threads_file).write_text(str(tid))

    def members(self) -> set[int]:
        """TIDs of this process in the quota cgroup, as the cgroup lists them."""
        if self.path is None:
            return set()
        try:
            listed = {int(t) for t in (self.path / self._threads_file).read_text().split()}
        except (OSError, ValueError):
            return set()
        return {t for t in listed if (PROC_SELF / "task" / str(t)).exists()}

    def placement(self) -> dict[int, bool]:
        """Every thread of this process -> whether the kernel has it in the quota cgroup.

        Read from /proc/self/task/<tid>/cgroup, independently of :meth:`members`.
        """
        out: dict[int, bool] = {}
        for task in (PROC_SELF / "task").iterdir():
            try:
                text = (task / "cgroup").read_text()
            except OSError:
                continue  # exited meanwhile
            where = _cpu_cgroup(text, v2=self.mechanism.startswith("cfs-v2"), root=self.root)
            out[int(task.name)] = where is not None and where == self.path
        return out

    def cpu_time(self) -> float:
        """CPU seconds of the threads under the quota: the whole process unless per thread.

        Per thread: the sum over the quota cgroup's threads of their CPU time
        (/proc/self/task/<tid>/schedstat), threads that exited counted as last seen.
        """
        if not self.per_thread or self.path is None:
            return time.process_time()
        return self._cpu.seconds(self.members())

    @contextlib.contextmanager
    def lifted(self) -> Iterator[None]:
        """No quota inside the block (e.g. while the plugin loads: start-up is not measured).

        Placement is unchanged, so threads created meanwhile by an entered thread
        are still inside the cgroup when the quota comes back.
        """
        if self.path is None or self.quota_us is None or self.period_us is None:
            yield
            return
        if self.mechanism.startswith("cfs-v2"):
            knob, off, on = "cpu.max", f"max {self.period_us}", f"{self.quota_us} {self.period_us}"
        else:
            knob, off, on = "cpu.cfs_quota_us", "-1", str(self.quota_us)
        (self.path / knob).write_text(off)
        try:
            yield
        finally:
            (self.path / knob).write_text(on)

    def after_compute(self, compute_s: float) -> float:
        """The duty-cycle fallback's idle time after a frame (0 for the kernel mechanisms)."""
        if self.mechanism != "duty-cycle" or not self.share or self.share >= 1:
            return 0.0
        idle = compute_s * (1.0 / self.share - 1.0)
        time.sleep(idle)
        return idle

    def release(self) -> None:
        """Move back to the cgroup the process came from and remove ours."""
        if self.path is None:
            return
        origin = self.origin or (self.outer or self.path).parent
        with contextlib.suppress(OSError):
            if self.per_thread:
                back = self.outer or origin  # v2: the threads first go back to the domain
                for tid in self.members():
                    with contextlib.suppress(OSError):  # exited meanwhile
                        (back / self._threads_file).write_text(str(tid))
            if not self.per_thread or self.outer is not None:
                (origin / "cgroup.procs").write_text(str(os.getpid()))
        for d in (self.path, self.outer):
            if d is not None:
                with contextlib.suppress(OSError):
                    d.rmdir()
        self.path = self.outer = None


def limit_cpu(
    share: float | None, name: str, period_us: int = DEFAULT_PERIOD_US, per_thread: bool = False
) -> Throttle:
    """Put this process (or, `per_thread`, the threads that enter) under a quota of `share` CPUs.

    `period_us` is the CFS period (checked by :func:`~lasp.shared.compute.cpu_budget.check_period`);
    a share whose quota would be under the kernel's 1 ms minimum gets the shortest
    period that allows it. With `per_thread` nothing is under the quota until a thread
    calls :meth:`Throttle.enter` (a :class:`~lasp.shared.compute.thread.ComputeThread`
    does); where the kernel refuses per-thread placement, the whole process goes under
    it (stated in `describe()`).
    """
    budget = cfs_budget(share, period_us)
    if budget is None:
        return Throttle(None, "none")
    asked, (period_us, quota) = period_us, budget
    if period_us != asked:
        log.info("CPU share %g needs a %d us period for a 1 ms quota (asked %d us)",
                 share, period_us, asked)
    cg = f"lasp-{name}-{os.getpid()}"
    attempts: list[tuple[str, Callable[[], Throttle]]] = []
    v2 = CGROUP_ROOT / "cgroup.controllers"
    has_v2 = v2.is_file() and "cpu" in v2.read_text().split()
    v1 = next(
        (m for m in (CGROUP_ROOT / "cpu", CGROUP_ROOT / "cpu,cpuacct")
         if (m / "cpu.cfs_quota_us").is_file()),
        None,
    )

    def make(mechanism: str) -> Throttle:
        return Throttle(share, mechanism, period_us=period_us, quota_us=quota)

    if per_thread and has_v2:
        attempts.append(("cfs-v2-thread", lambda: _v2_threaded(make("cfs-v2-thread"), cg)))
    if per_thread and v1 is not None:
        attempts.append(("cfs-v1-thread", lambda: _v1(make("cfs-v1-thread"), v1, cg)))
    if has_v2:
        attempts.append(("cfs-v2", lambda: _v2_process(make("cfs-v2"), cg)))
    if v1 is not None:
        attempts.append(("cfs-v1", lambda: _v1(make("cfs-v1"), v1, cg)))
    for mechanism, setup in attempts:
        try:
            th = setup()
        except OSError as exc:
            log.info("%s throttle not possible here (%s)", mechanism, exc)
            continue
        log.info("CPU limited to %.2f by %s (%s)", share, th.describe(), th.path)
        if per_thread and not th.per_thread:
            log.warning(
                "per-thread CPU quota refused here: the whole process is under it (%s)",
                th.describe(),
            )
        return th
    outer = inherited_budget()
    if outer is not None:  # e.g. a container: docker applied the quota, read-only inside
        period_us, quota = outer
        if abs(quota / period_us - share) > 0.005:
            raise ShareMismatch(
                f"asked for {share:g} CPUs, but this process is under a CFS quota of "
                f"{quota / period_us:g} CPUs ({quota}/{period_us} us) that it cannot change; "
                f"for containers, `lasp compose cpus {share:g}` writes the override file "
                f"that gives the detector that share")
        th = Throttle(share, "cgroup-inherited", period_us=period_us, quota_us=quota)
        log.info("CPU limited to %.2f by the quota it runs under (%s)", share, th.describe())
        return th
    log.warning("no CFS quota available: CPU share %.2f emulated by a duty cycle", share)
    return Throttle(share, "duty-cycle")


def _v1(th: Throttle, mount: Path, cg: str) -> Throttle:
    assert th.period_us is not None and th.quota_us is not None
    path = mount / cg
    th.root, th.origin = mount, _own_cgroup(mount, v2=False)
    path.mkdir(exist_ok=True)
    try:
        # the period first: a new cgroup's quota is -1, so any period is accepted
        (path / "cpu.cfs_period_us").write_text(str(th.period_us))
        (path / "cpu.cfs_quota_us").write_text(str(th.quota_us))
        _weigh(path / "cpu.shares", V1_TASK_WEIGHT, th.share)
        th.path = path
        if th.per_thread:
            _probe(th)
        else:
            (path / "cgroup.procs").write_text(str(os.getpid()))
    except OSError:
        th.path = None
        with contextlib.suppress(OSError):
            path.rmdir()
        raise
    return th


def _v2_process(th: Throttle, cg: str) -> Throttle:
    path = CGROUP_ROOT / cg
    th.root, th.origin = CGROUP_ROOT, _own_cgroup(CGROUP_ROOT, v2=True)
    path.mkdir(exist_ok=True)
    try:
        (path / "cpu.max").write_text(f"{th.quota_us} {th.period_us}")
        _weigh(path / "cpu.weight", V2_TASK_WEIGHT, th.share)
        (path / "cgroup.procs").write_text(str(os.getpid()))
    except OSError:
        with contextlib.suppress(OSError):
            path.rmdir()
        raise
    th.path = path
    return th


def _v2_threaded(th: Throttle, cg: str) -> Throttle:
    """The process in a threaded domain `cg`, the quota on its threaded child `quota`."""
    outer = CGROUP_ROOT / cg
    inner = outer / "quota"
    th.root, th.origin = CGROUP_ROOT, _own_cgroup(CGROUP_ROOT, v2=True)
    made: list[Path] = []
    moved = False
    try:
        outer.mkdir()
        made.append(outer)
        (outer / "cgroup.subtree_control").write_text("+cpu")  # while it is empty
        inner.mkdir()
        made.append(inner)
        (inner / "cgroup.type").write_text("threaded")  # `outer` becomes a threaded domain
        (inner / "cpu.max").write_text(f"{th.quota_us} {th.period_us}")
        _weigh(inner / "cpu.weight", V2_TASK_WEIGHT, th.share)
        (outer / "cgroup.procs").write_text(str(os.getpid()))
        moved = True
        th.path, th.outer = inner, outer
        _probe(th)
    except OSError:
        th.path = th.outer = None
        if moved and th.origin is not None:
            with contextlib.suppress(OSError):
                (th.origin / "cgroup.procs").write_text(str(os.getpid()))
        for d in reversed(made):
            with contextlib.suppress(OSError):
                d.rmdir()
        raise
    return th


def _weigh(knob: Path, task_weight: int, share: float | None) -> None:
    """The cgroup's weight: that of ceil(share) tasks (best effort: the quota is what counts)."""
    n = default_threads(share) or 1
    try:
        knob.write_text(str(min(task_weight * n, 10_000 if task_weight < 1024 else 262_144)))
    except OSError as exc:
        log.info("cannot weigh %s as %d tasks (%s)", knob, n, exc)


def _probe(th: Throttle) -> None:
    """Place a short-lived thread under the quota (it leaves by exiting); raises if refused."""
    errors: list[OSError] = []

    def run() -> None:
        try:
            th.enter()
        except OSError as exc:
            errors.append(exc)

    t = threading.Thread(target=run, name="lasp-throttle-probe", daemon=True)
    t.start()
    t.join()
    if errors:
        raise errors[0]


def _cpu_cgroup(text: str, v2: bool, root: Path | None) -> Path | None:
    """The cgroup (a path under `root`) holding the cpu controller, from a /proc/.../cgroup text."""
    for line in text.splitlines():
        hid, controllers, rel = [*line.split(":", 2), "", ""][:3]
        if (v2 and hid == "0" and controllers == "") or (
            not v2 and "cpu" in controllers.split(",")
        ):
            base = root or CGROUP_ROOT
            return base / rel.lstrip("/") if rel.strip("/") else base
    return None


def _own_cgroup(root: Path, v2: bool) -> Path:
    """Where this process is now in the hierarchy mounted at `root` (`root` if unknown)."""
    try:
        where = _cpu_cgroup((PROC_SELF / "cgroup").read_text(), v2=v2, root=root)
    except OSError:
        where = None
    return where if where is not None and where.is_dir() else root
