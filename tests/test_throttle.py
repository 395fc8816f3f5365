"""CPU throttling by the kernel's CFS quota (or the stated fallback), measured in a child."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

_CHILD = textwrap.dedent("""
    import json, time
    from lasp.shared.throttle import ShareMeter, limit_cpu
    th = limit_cpu({share}, "test")
    meter = ShareMeter()
    for _ in range(6):
        with meter.measure():
            c = time.process_time()
            while time.process_time() - c < 0.1:
                pass
            th.after_compute(0.1)
    th.release()
    print(json.dumps({{"mechanism": th.mechanism, "share": meter.share}}))
""")


@pytest.mark.parametrize("share", [0.5, 0.25])
def test_achieved_share_matches_the_quota(share: float) -> None:
    res = subprocess.run([sys.executable, "-c", _CHILD.format(share=share)], capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["mechanism"] in ("cfs-v2", "cfs-v1", "duty-cycle")
    assert out["share"] == pytest.approx(share, abs=0.12), out


def test_no_share_means_no_throttle() -> None:
    from lasp.shared.throttle import limit_cpu

    th = limit_cpu(None, "x")
    assert th.mechanism == "none" and th.describe() == "none" and th.after_compute(1.0) == 0.0


# -- the CFS period and the compute threads (issue 10) -----------------------------------------

_PERIOD_CHILD = textwrap.dedent("""
    import json
    from lasp.shared.throttle import limit_cpu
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
    from lasp.shared.throttle import check_period, limit_cpu

    with pytest.raises(ValueError, match="CFS period"):
        check_period(bad)
    with pytest.raises(ValueError, match="CFS period"):
        limit_cpu(0.5, "x", bad)  # refused before any cgroup is made


def test_good_periods_pass() -> None:
    from lasp.shared.throttle import DEFAULT_PERIOD_US, check_period

    assert DEFAULT_PERIOD_US == 10_000
    assert [check_period(p) for p in (1000, "10000", 1_000_000, 5000.0)] == [
        1000, 10_000, 1_000_000, 5000
    ]


@pytest.mark.parametrize(
    ("share", "threads"), [(0.25, 1), (0.5, 1), (1.0, 1), (1.5, 2), (2.0, 2), (3.2, 4)]
)
def test_default_threads_is_ceil_of_the_share(share: float, threads: int) -> None:
    from lasp.shared.throttle import default_threads

    assert default_threads(share) == threads


def test_no_share_means_no_thread_default() -> None:
    from lasp.shared.throttle import default_threads

    assert default_threads(None) is None and default_threads(0) is None


def _worker_args(argv: list[str], env: dict[str, str] | None = None):
    import argparse

    from lasp.services import detector

    p = argparse.ArgumentParser()
    with pytest.MonkeyPatch.context() as mp:
        for k in ("LASP_CPUS", "LASP_THREADS", "LASP_CFS_PERIOD_US"):
            mp.delenv(k, raising=False)
        for k, v in (env or {}).items():
            mp.setenv(k, v)
        detector.add_arguments(p)
        return p.parse_args(argv)


def test_worker_period_option_and_env(capsys: pytest.CaptureFixture[str]) -> None:
    assert _worker_args([]).cfs_period_us == 10_000
    assert _worker_args([], {"LASP_CFS_PERIOD_US": "20000"}).cfs_period_us == 20_000
    assert _worker_args(["--cfs-period-us", "100000"]).cfs_period_us == 100_000
    for argv, env in ((["--cfs-period-us", "0"], None), ([], {"LASP_CFS_PERIOD_US": "5s"})):
        with pytest.raises(SystemExit):
            _worker_args(argv, env)
        assert "CFS period" in capsys.readouterr().err


def test_worker_passes_threads_to_plugins_that_take_them() -> None:
    from lasp.services.detector import _plugin_options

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
    import argparse, json, sys
    import torch
    from lasp.services import detector
    p = argparse.ArgumentParser()
    detector.add_arguments(p)
    det, threads = detector.build_detector(p.parse_args(sys.argv[1:]))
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
