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
