"""CPU throttling by the kernel's CFS quota (or the stated fallback), measured in a child."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

# What other load on the host took from the spinning thread, from the kernel's own
# accounting: its run-queue wait (schedstat: runnable, not on a CPU) less the time its
# cgroup was throttled (cpu.stat), which the kernel counts as waiting too. Load can only
# lower the share of wall time the thread gets (so the quota is its ceiling, loaded or
# not), and can only raise its share of the time others left it (contention takes the
# place of throttled time within a period; so the quota is that share's floor).
_CONTENTION = """
    def run_delay_s():
        try:
            with open("/proc/thread-self/schedstat") as f:
                return int(f.read().split()[1]) / 1e9
        except (OSError, ValueError, IndexError):
            return float("nan")

    def throttled_s(th):
        if th.path is None:  # the duty-cycle fallback sleeps instead
            return 0.0
        stat = dict(line.split() for line in (th.path / "cpu.stat").read_text().splitlines())
        if "throttled_usec" in stat:
            return int(stat["throttled_usec"]) / 1e6
        return int(stat["throttled_time"]) / 1e9

    def contention_s(th):
        return run_delay_s() - throttled_s(th)
"""

_CHILD = textwrap.dedent("""
    import json, time
    from lasp.shared.compute.cpu_meter import ShareMeter
    from lasp.shared.compute.throttle import limit_cpu
""") + textwrap.dedent(_CONTENTION) + textwrap.dedent("""
    th = limit_cpu({share}, "test")
    meter = ShareMeter()
    waited = 0.0
    for _ in range(6):
        with meter.measure():
            w = contention_s(th)
            c = time.process_time()
            while time.process_time() - c < 0.1:
                pass
            th.after_compute(0.1)
            waited += contention_s(th) - w
    th.release()
    print(json.dumps({{"mechanism": th.mechanism, "share": meter.share,
                       "contention": waited / meter.wall}}))
""")

TOL = 0.12  # a quiet host's spread (a few CFS periods of 10 ms over 0.6 s of compute)


def assert_share_is_the_quota(out: dict, share: float) -> None:
    """At most the quota of wall time; at least the quota of the time that other load
    left the thread (wall less the contention measured)."""
    contention = out["contention"]
    assert contention == contention, "no schedstat: the host's load cannot be told"  # not NaN
    assert out["share"] <= share + TOL, out
    assert out["share"] / (1.0 - max(contention, 0.0)) >= share - TOL, out


@pytest.mark.parametrize("share", [0.5, 0.25])
def test_achieved_share_matches_the_quota(share: float) -> None:
    res = subprocess.run([sys.executable, "-c", _CHILD.format(share=share)], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["mechanism"] in ("cfs-v2", "cfs-v1", "duty-cycle")
    assert_share_is_the_quota(out, share)


def test_no_share_means_no_throttle() -> None:
    from lasp.shared.compute.throttle import limit_cpu

    th = limit_cpu(None, "x")
    assert th.mechanism == "none" and th.describe() == "none" and th.after_compute(1.0) == 0.0


# -- the CFS period and the compute threads (issue 10) -----------------------------------------

_PERIOD_CHILD = textwrap.dedent("""
    import json
    from lasp.shared.compute.throttle import limit_cpu
    out = []
    for share, period in {cases}:
        th = limit_cpu(share, "test-period", *([] if period is None else [period]))
        knobs = {{}}
        if th.path is not None:
            for knob in ("cpu.max", "cpu.cfs_period_us", "cpu.cfs_quota_us"):
                if (th.path / knob).is_file():
                    knobs[knob] = (th.path / knob).read_text().strip()
        out.append({{"mechanism": th.mechanism, "period_us": th.period_us,
                     "describe": th.describe(), "knobs": knobs}})
        th.release()
    print(json.dumps(out))
""")


def _written(case: dict) -> tuple[int, int]:
    """(quota, period) as the kernel reads them back from our cgroup."""
    k = case["knobs"]
    if "cpu.max" in k:
        quota, period = k["cpu.max"].split()
        return int(quota), int(period)
    return int(k["cpu.cfs_quota_us"]), int(k["cpu.cfs_period_us"])


def test_the_period_is_written_to_the_cgroup() -> None:
    cases = [(1.0, None), (0.5, 20_000), (0.25, 100_000), (0.05, None)]
    res = subprocess.run(
        [sys.executable, "-c", _PERIOD_CHILD.format(cases=cases)],
        capture_output=True, text=True, timeout=60,
    )
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    if out[0]["mechanism"] == "duty-cycle":
        pytest.skip("no writable cgroup here (the duty-cycle fallback has no period)")
    assert out[0]["mechanism"] in ("cfs-v2", "cfs-v1")
    # default: 10 ms, quota = share x period
    assert _written(out[0]) == (10_000, 10_000)
    assert out[0]["period_us"] == 10_000
    assert out[0]["describe"] == f"{out[0]['mechanism']}:1 period 10 ms"
    assert _written(out[1]) == (10_000, 20_000)
    assert out[1]["describe"].endswith(":0.5 period 20 ms")
    assert _written(out[2]) == (25_000, 100_000)  # the old default, still selectable
    # 0.05 x 10 ms is under the kernel's 1 ms minimum quota: the period grows to 20 ms
    assert _written(out[3]) == (1_000, 20_000)
    assert out[3]["period_us"] == 20_000


@pytest.mark.parametrize(
    "bad", [0, -10_000, 999, 1_000_001, 10**9, "abc", "", 1500.5, float("inf"), float("nan")]
)
def test_bad_periods_are_refused(bad: object) -> None:
    from lasp.shared.compute.cpu_budget import check_period
    from lasp.shared.compute.throttle import limit_cpu

    with pytest.raises(ValueError, match="CFS period"):
        check_period(bad)
    with pytest.raises(ValueError, match="CFS period"):
        limit_cpu(0.5, "x", bad)  # refused before any cgroup is made


def test_good_periods_pass() -> None:
    from lasp.shared.compute.cpu_budget import DEFAULT_PERIOD_US, check_period

    assert DEFAULT_PERIOD_US == 10_000
    assert [check_period(p) for p in (1000, "10000", 1_000_000, 5000.0)] == [
        1000, 10_000, 1_000_000, 5000
    ]


@pytest.mark.parametrize(
    ("share", "threads"), [(0.25, 1), (0.5, 1), (1.0, 1), (1.5, 2), (2.0, 2), (3.2, 4)]
)
def test_default_threads_is_ceil_of_the_share(share: float, threads: int) -> None:
    from lasp.shared.compute.cpu_budget import default_threads

    assert default_threads(share) == threads


def test_no_share_means_no_thread_default() -> None:
    from lasp.shared.compute.cpu_budget import default_threads

    assert default_threads(None) is None and default_threads(0) is None


def _worker_args(argv: list[str], env: dict[str, str] | None = None):
    from lasp.commands.serve import parse_service

    with pytest.MonkeyPatch.context() as mp:
        for k in ("LASP_CPUS", "LASP_THREADS", "LASP_CFS_PERIOD_US", "LASP_PRECISION"):
            mp.delenv(k, raising=False)
        for k, v in (env or {}).items():
            mp.setenv(k, v)
        return parse_service("detector", argv)[0].worker


def test_worker_period_option_and_env(capsys: pytest.CaptureFixture[str]) -> None:
    assert _worker_args([]).cfs_period_us == 10_000
    assert _worker_args([], {"LASP_CFS_PERIOD_US": "20000"}).cfs_period_us == 20_000
    assert _worker_args(["--cfs-period-us", "100000"]).cfs_period_us == 100_000
    for argv, env in ((["--cfs-period-us", "0"], None), ([], {"LASP_CFS_PERIOD_US": "5s"})):
        with pytest.raises(SystemExit):
            _worker_args(argv, env)
        assert "CFS period" in capsys.readouterr().err


def test_worker_passes_threads_to_plugins_that_take_them() -> None:
    from lasp.shared.detectors.worker import plugin_options as _plugin_options

    ck = ["--detector", "lasp", "--checkpoint", "m.pt"]
    assert _plugin_options(_worker_args([*ck, "--cpus", "1.5"]))["threads"] == 2
    assert _plugin_options(_worker_args(ck, {"LASP_CPUS": "0.25"}))["threads"] == 1
    assert _plugin_options(_worker_args([*ck, "--cpus", "2"]))["threads"] == 2
    # the user's choice wins; no share and no choice leaves the plugin's own default
    assert _plugin_options(_worker_args([*ck, "--cpus", "0.5", "--threads", "2"]))["threads"] == 2
    assert _plugin_options(_worker_args(ck, {"LASP_THREADS": "3"}))["threads"] == 3
    assert "threads" not in _plugin_options(_worker_args(ck))
    # a plugin without a threads option gets none, and asking for it is an error
    rp = ["--detector", "replay", "--results", "r.json"]
    assert _plugin_options(_worker_args([*rp, "--cpus", "2"])) == {"results": "r.json"}
    with pytest.raises(ValueError, match="no threads option"):
        _plugin_options(_worker_args([*rp, "--threads", "2"]))
    with pytest.raises(SystemExit):
        _worker_args(["--threads", "0"])


_BUILD_CHILD = textwrap.dedent("""
    import json, sys
    import torch
    from lasp.commands.serve import parse_service
    from lasp.shared.detectors.worker import build_detector
    det, threads = build_detector(parse_service("detector", sys.argv[1:])[0].worker)
    print(json.dumps({"plugin": det.threads, "reported": threads,
                      "torch": torch.get_num_threads()}))
""")


def test_worker_builds_the_lasp_plugin_on_ceil_share_threads() -> None:
    """The real plugin on the shipped checkpoint, as `lasp serve detector --cpus 0.5` builds it."""
    from pathlib import Path

    ck = Path(__file__).resolve().parents[1] / "deploy" / "models" / "lasp_small.pt"
    for cpus, want in (("0.5", 1), ("1.5", 2)):
        res = subprocess.run(
            [sys.executable, "-c", _BUILD_CHILD, "--detector", "lasp", "--checkpoint", str(ck),
             "--cpus", cpus],
            capture_output=True, text=True, timeout=120,
        )
        assert res.returncode == 0, res.stderr
        out = json.loads(res.stdout.strip().splitlines()[-1])
        assert out == {"plugin": want, "reported": want, "torch": want}, (cpus, out)


# -- per-thread placement: only the compute thread (and what it creates) under the quota -----

_PLACEMENT_CHILD = textwrap.dedent("""
    import json, os, socket, threading
    import torch
    from lasp.shared.compute.thread import ComputeThread
    from lasp.shared.compute.throttle import limit_cpu
    from lasp.shared.bus import Bus, BusConfig

    def tids():
        return {int(t) for t in os.listdir("/proc/self/task")}

    def parallel_work():
        torch.set_num_threads(2)
        a = torch.randn(512, 512)
        for _ in range(5):
            a @ a  # MKL on the OpenMP pool
            torch.randn(2_000_000).exp_().sum()  # ATen's parallel_for on the OpenMP pool
        return torch.get_num_threads()

    # the main thread makes its own torch pool first (as a model loaded there would):
    # libgomp keeps one pool per thread, so the compute thread's pool is another one
    main_before = tids()
    parallel_work()
    main_pool = tids() - main_before
    th = limit_cpu(1.5, "test-placement", per_thread=True)
    if not th.per_thread:
        th.release()
        print(json.dumps({"mechanism": th.mechanism}))
        raise SystemExit(0)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    before_bus = tids()
    bus = Bus(BusConfig(listen=(f"tcp/127.0.0.1:{port}",), multicast_scouting=False), "t")
    bus.on(bus.topics.ticks, lambda t: None)  # a subscription: its pump thread
    receivers = tids() - before_bus
    pumps = [t.native_id for t in threading.enumerate() if t.name.startswith("lasp-sub")]
    worker = ComputeThread(th)
    before = tids()
    with th.lifted():
        threads = worker.call(parallel_work)
    made = tids() - before  # the compute thread and the pool it created
    placed = th.placement()
    members = th.members()
    comm = {t: open(f"/proc/self/task/{t}/comm").read().strip() for t in placed}
    worker.close()
    bus.close()
    path = str(th.path)
    th.release()
    print(json.dumps({
        "mechanism": th.mechanism, "describe": th.describe(), "threads": threads,
        "compute": worker.tid, "main": threading.get_native_id(), "main_pool": sorted(main_pool),
        "receivers": sorted(receivers), "pumps": pumps, "made": sorted(made),
        "placed": {str(k): v for k, v in placed.items()}, "members": sorted(members),
        "comm": {str(k): v for k, v in comm.items()}, "path": path,
        "gone": not os.path.exists(path),
    }))
""")


def test_per_thread_quota_holds_the_compute_thread_and_torchs_pool_not_the_receivers() -> None:
    res = subprocess.run([sys.executable, "-c", _PLACEMENT_CHILD], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    if out["mechanism"] in ("duty-cycle", "cfs-v1", "cfs-v2"):
        pytest.skip(f"no per-thread CPU quota here ({out['mechanism']})")
    assert out["describe"] == f"{out['mechanism']}:1.5 period 10 ms"
    assert out["mechanism"] in ("cfs-v1-thread", "cfs-v2-thread")
    placed = {int(k): v for k, v in out["placed"].items()}
    inside = {t for t, v in placed.items() if v}
    # the compute thread and every thread created while it ran torch (its OpenMP pool)
    assert out["threads"] == 2
    assert out["compute"] in out["made"]
    assert len(out["made"]) >= 2, out  # the compute thread plus at least one pool thread
    assert set(out["made"]) <= inside, out
    assert set(out["members"]) == inside  # the cgroup's own list agrees with /proc
    assert all(out["comm"][str(t)] == "lasp-compute" for t in out["made"])
    # ...and nothing else: the main thread, its own torch pool, Zenoh's threads, the pump
    assert out["receivers"] and out["pumps"] and out["main_pool"], out
    outside = {out["main"], *out["main_pool"], *out["receivers"], *out["pumps"]}
    assert not outside & inside, out
    assert out["gone"]  # released: the cgroup is removed


_SHARE_THREAD_CHILD = textwrap.dedent("""
    import json, time
    from lasp.shared.compute.thread import ComputeThread
    from lasp.shared.compute.cpu_meter import ShareMeter
    from lasp.shared.compute.throttle import limit_cpu
""") + textwrap.dedent(_CONTENTION) + textwrap.dedent("""
    th = limit_cpu({share}, "test-thread-share", per_thread=True)
    worker = ComputeThread(th)

    def spin():
        meter = ShareMeter(th.cpu_time)
        waited = 0.0
        for _ in range(6):
            with meter.measure():
                w = contention_s(th)
                c = time.thread_time()
                while time.thread_time() - c < 0.1:
                    pass
                th.after_compute(0.1)
                waited += contention_s(th) - w
        return meter.share, waited / meter.wall

    share, waited = worker.call(spin)
    worker.close()
    th.release()
    print(json.dumps({{"mechanism": th.mechanism, "share": share, "contention": waited}}))
""")


@pytest.mark.parametrize("share", [0.5, 0.25])
def test_the_compute_thread_gets_the_quota(share: float) -> None:
    res = subprocess.run([sys.executable, "-c", _SHARE_THREAD_CHILD.format(share=share)],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["mechanism"] in ("cfs-v2-thread", "cfs-v1-thread", "cfs-v2", "cfs-v1", "duty-cycle")
    assert_share_is_the_quota(out, share)


_FALLBACK_CHILD = textwrap.dedent("""
    import json
    from lasp.shared.compute import throttle as T
    from lasp.shared.compute.thread import ComputeThread

    def refuse(self, tid=None):
        if self.per_thread:
            raise PermissionError(1, "threads may not move here")

    T.Throttle.enter = refuse
    th = T.limit_cpu(0.5, "test-fallback", per_thread=True)
    worker = ComputeThread(th)
    procs = (th.path / "cgroup.procs").read_text().split() if th.path else []
    import os
    out = {"mechanism": th.mechanism, "describe": th.describe(),
           "process_inside": str(os.getpid()) in procs, "ran": worker.call(lambda: 42)}
    worker.close()
    th.release()
    print(json.dumps(out))
""")


def test_refused_per_thread_placement_falls_back_to_the_whole_process() -> None:
    res = subprocess.run([sys.executable, "-c", _FALLBACK_CHILD], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    if out["mechanism"] == "duty-cycle":
        pytest.skip("no writable cgroup here")
    assert out["mechanism"] in ("cfs-v1", "cfs-v2"), out
    assert out["describe"] == f"{out['mechanism']}:0.5 period 10 ms"
    assert out["process_inside"] and out["ran"] == 42


def test_no_cgroup_means_the_duty_cycle_and_the_compute_thread_still_runs(
    tmp_path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from lasp.shared.compute import throttle as T
    from lasp.shared.compute.thread import ComputeThread

    monkeypatch.setattr(T, "CGROUP_ROOT", tmp_path)  # no cgroup hierarchy at all
    th = T.limit_cpu(0.5, "x", per_thread=True)
    assert th.mechanism == "duty-cycle" and th.describe() == "duty-cycle:0.5"
    with ComputeThread(th) as worker, th.lifted():
        assert worker.call(lambda a, b=0: a + b, 40, b=2) == 42
        with pytest.raises(ZeroDivisionError):  # the plugin's exception, raised in the caller
            worker.call(lambda: 1 / 0)
    assert th.members() == set() and not any(th.placement().values())
    assert th.cpu_time() == pytest.approx(__import__("time").process_time(), abs=0.5)


def _read_only_v1(tmp_path, monkeypatch: pytest.MonkeyPatch, quota: int, period: int):
    """A container's view: a v1 cpu hierarchy with a quota set from outside that the
    process may read but not change (every attempt to make a cgroup is refused)."""
    from lasp.shared.compute import throttle as T

    cpu = tmp_path / "cpu"
    cpu.mkdir()
    (cpu / "cpu.cfs_quota_us").write_text(f"{quota}\n")
    (cpu / "cpu.cfs_period_us").write_text(f"{period}\n")
    monkeypatch.setattr(T, "CGROUP_ROOT", tmp_path)

    def refused(*args: object) -> None:
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(T, "_v1", refused)
    return T


def test_a_quota_set_from_outside_is_read_from_the_own_cgroup_up(
    tmp_path, monkeypatch: pytest.MonkeyPatch
) -> None:
    T = _read_only_v1(tmp_path, monkeypatch, 5_000, 10_000)
    assert T.inherited_budget(tmp_path) == (10_000, 5_000)
    (tmp_path / "cpu" / "cpu.cfs_quota_us").write_text("-1\n")  # no limit
    assert T.inherited_budget(tmp_path) is None
    v2 = tmp_path / "v2"
    v2.mkdir()
    (v2 / "cgroup.controllers").write_text("cpu\n")
    (v2 / "cpu.max").write_text("max 100000\n")
    assert T.inherited_budget(v2) is None
    (v2 / "cpu.max").write_text("20000 10000\n")
    assert T.inherited_budget(v2) == (10_000, 20_000)


def test_a_container_quota_is_the_throttle_if_it_is_the_share_asked_for(
    tmp_path, monkeypatch: pytest.MonkeyPatch
) -> None:
    T = _read_only_v1(tmp_path, monkeypatch, 5_000, 10_000)
    th = T.limit_cpu(0.5, "x", per_thread=True)
    assert th.mechanism == "cgroup-inherited" and th.path is None
    assert th.describe() == "cgroup-inherited:0.5 period 10 ms"
    assert th.after_compute(0.2) == 0.0  # the kernel throttles: no duty-cycle idling
    with pytest.raises(T.ShareMismatch, match="lasp compose cpus 1"):
        T.limit_cpu(1.0, "x", per_thread=True)  # a run must not report a share it lacks


def test_a_refused_enter_fails_every_call(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    from lasp.shared.compute import throttle as T
    from lasp.shared.compute.thread import ComputeThread

    th = T.Throttle(0.5, "cfs-v1-thread", tmp_path / "gone", 10_000, 5_000)
    with ComputeThread(th) as worker, pytest.raises(OSError, match="cannot enter the CPU quota"):
        worker.call(lambda: 42)  # never runs outside the quota it was meant for


def test_cgroup_v2_threaded_subtree_is_written_in_order(
    tmp_path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """v2 per-thread placement on a stand-in tree (a real v2 kernel is not needed to read it)."""
    import os

    from lasp.shared.compute import throttle as T

    (tmp_path / "cgroup.controllers").write_text("cpuset cpu io memory pids\n")
    monkeypatch.setattr(T, "CGROUP_ROOT", tmp_path)
    monkeypatch.setattr(T, "_own_cgroup", lambda root, v2: root)
    th = T.limit_cpu(0.5, "x", 20_000, per_thread=True)
    outer = tmp_path / f"lasp-x-{os.getpid()}"
    assert th.mechanism == "cfs-v2-thread" and th.describe() == "cfs-v2-thread:0.5 period 20 ms"
    assert th.path == outer / "quota" and th.outer == outer
    assert (outer / "cgroup.subtree_control").read_text() == "+cpu"
    assert (outer / "quota" / "cgroup.type").read_text() == "threaded"
    assert (outer / "quota" / "cpu.max").read_text() == "10000 20000"
    assert (outer / "quota" / "cpu.weight").read_text() == "100"  # ceil(0.5) = 1 task
    assert (outer / "cgroup.procs").read_text() == str(os.getpid())  # the process: the domain
    with th.lifted():
        assert (outer / "quota" / "cpu.max").read_text() == "max 20000"
    assert (outer / "quota" / "cpu.max").read_text() == "10000 20000"
    th.enter(12345)
    assert (outer / "quota" / "cgroup.threads").read_text() == "12345"  # threads: the child
    th.release()
    assert (tmp_path / "cgroup.procs").read_text() == str(os.getpid())  # back where it was
    assert th.path is None


def test_the_cgroup_weighs_ceil_share_tasks(tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    from lasp.shared.compute import throttle as T

    mount = tmp_path / "cpu"
    mount.mkdir()
    (mount / "cpu.cfs_quota_us").write_text("-1")
    monkeypatch.setattr(T, "CGROUP_ROOT", tmp_path)
    monkeypatch.setattr(T, "_own_cgroup", lambda root, v2: root)
    th = T.limit_cpu(1.5, "w", per_thread=True)
    assert th.mechanism == "cfs-v1-thread"
    assert (th.path / "cpu.shares").read_text() == "2048"
    assert (th.path / "cpu.cfs_quota_us").read_text() == "15000"
    th.release()


_WORKER_CHILD = textwrap.dedent("""
    import json, sys, time
    import cv2
    import numpy as np
    from lasp.commands.serve import parse_service
    from lasp.shared.detectors.base import CameraInput, FrameInput
    from lasp.shared.detectors.worker import start_plugin
    cfg = parse_service("detector", sys.argv[1:])[0].worker
    runner = start_plugin(cfg)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (90, 160, 3), dtype=np.uint8)
    jpeg = cv2.imencode(".jpg", img)[1].tobytes()
    k = np.array([[128.0, 0, 80], [0, 128.0, 45], [0, 0, 1]])
    cams = tuple(CameraInput(f"CAM_{i}", jpeg, k, np.eye(4), np.eye(4)) for i in range(6))
    for i in range(2):
        boxes, compute_s = runner.detect(FrameInput("s", i, i * 100_000, "", cams))
    out = {"threads": runner.threads, "compute_s": compute_s, "boxes": len(boxes),
           "throttle": runner.throttle_description, "cpu_s": runner.cpu_time(),
           "torch_here": "torch" in sys.modules}
    if cfg.isolation == "thread":
        placed = runner.throttle.placement()
        out |= {"mechanism": runner.throttle.mechanism, "compute": runner.thread.tid,
                "inside": sorted(t for t, v in placed.items() if v),
                "outside": sorted(t for t, v in placed.items() if not v)}
    else:
        pid = runner.child.pid
        out |= {"mechanism": runner.child.info.mechanism, "child": pid,
                "child_cgroup": open(f"/proc/{pid}/cgroup").read(),
                "own_cgroup": open("/proc/self/cgroup").read()}
    runner.close()
    print(json.dumps(out))
""")


def _run_worker_child(isolation: str) -> dict:
    from pathlib import Path

    ck = Path(__file__).resolve().parents[1] / "deploy" / "models" / "lasp_small.pt"
    res = subprocess.run(
        [sys.executable, "-c", _WORKER_CHILD, "--detector", "lasp", "--checkpoint", str(ck),
         "--cpus", "1.5", "--isolation", isolation],
        capture_output=True, text=True, timeout=240,
    )
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_the_worker_runs_the_lasp_plugin_inside_the_quota() -> None:
    """`lasp serve detector --cpus 1.5 --isolation thread`: built and run on the compute thread."""
    out = _run_worker_child("thread")
    if not out["mechanism"].endswith("-thread"):
        pytest.skip(f"no per-thread CPU quota here ({out['mechanism']})")
    assert out["threads"] == 2 and out["compute_s"] > 0
    assert out["compute"] in out["inside"] and len(out["inside"]) >= 2, out  # + torch's pool
    assert out["outside"], out  # the main thread at least


def test_the_default_worker_runs_the_plugin_in_a_child_under_the_quota() -> None:
    """`--isolation process` (the default): the child, whole, is in the quota; we are not."""
    out = _run_worker_child("process")
    assert out["threads"] == 2 and out["compute_s"] > 0 and out["cpu_s"] > 0
    assert not out["torch_here"]  # the model lives in the child only
    assert "(child process, CPUs " in out["throttle"]
    if out["mechanism"] in ("none", "duty-cycle"):
        pytest.skip(f"no CFS quota here ({out['mechanism']})")
    assert out["mechanism"] in ("cfs-v1", "cfs-v2"), out
    assert f"lasp-detector-0-{out['child']}" in out["child_cgroup"], out
    assert "lasp-detector-0-" not in out["own_cgroup"], out
