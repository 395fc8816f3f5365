"""Latency profiles: the shipped ones load, draws follow them, bad files are named."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from lasp.shared.profiles import ProfileError, load_profile, profile_from_latencies

PAPER_FPS = {  # the LASP paper's Table II (and the TensorRT row of Table IV)
    "orin": 1.8, "orin_streampetr": 2.1, "orin_trt": 3.4, "gtx1060": 5.9,
    "gtx1060_streampetr": 6.4, "rtx3090": 24.3, "rtx3090_streampetr": 26.1,
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(PAPER_FPS))
def test_a_platform_profile_median_is_1000_over_its_paper_fps(name: str) -> None:
    p = load_profile(name)
    assert p.fps == PAPER_FPS[name]
    assert p.median_ms == pytest.approx(1000.0 / PAPER_FPS[name], abs=0.01)
    assert "assumed" in p.description.lower()  # the spread is ours, and says so


def test_orin_is_the_papers_556_ms() -> None:
    assert load_profile("orin").median_ms == pytest.approx(555.56, abs=0.01)


def test_a_profile_whose_fps_and_median_disagree_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"name": "b", "median_ms": 180.0, "fps": 1.8}))
    with pytest.raises(ProfileError, match=r"1000 / fps = 555\.6 ms, not 180"):
        load_profile(str(bad))


def test_a_scaled_profile_draws_the_same_quantiles_times_the_factor() -> None:
    p = load_profile("rtx3090")
    a = p.sample_ms(np.random.default_rng(3), 500)
    b = p.scaled(4.0).sample_ms(np.random.default_rng(3), 500)
    np.testing.assert_allclose(b, 4.0 * a)
    with pytest.raises(ProfileError, match="> 0"):
        p.scaled(0.0)


@pytest.mark.parametrize("name", sorted(PAPER_FPS))
def test_shipped_profiles_draw_around_their_median(name: str) -> None:
    p = load_profile(name)
    x = p.sample_ms(np.random.default_rng(0), 4000)
    assert np.median(x) == pytest.approx(p.median_ms, rel=0.05)
    assert x.min() >= p.min_ms and x.max() <= p.max_ms
    assert p.description


def test_orin_is_slowest_and_rtx3090_fastest() -> None:
    med = {n: load_profile(n).median_ms for n in ("orin", "gtx1060", "rtx3090")}
    assert med["orin"] > med["gtx1060"] > med["rtx3090"]


def test_recorded_profile_round_trip(tmp_path: Path) -> None:
    x = np.random.default_rng(1).lognormal(np.log(120), 0.2, 500)
    doc = profile_from_latencies("rec", x, "test")
    path = tmp_path / "rec.json"
    path.write_text(json.dumps(doc))
    p = load_profile(str(path))
    draws = p.sample_ms(np.random.default_rng(2), 4000)
    assert np.median(draws) == pytest.approx(np.median(x), rel=0.05)
    with pytest.raises(ProfileError, match="at least 5"):
        profile_from_latencies("x", np.array([1.0, 2.0]), "")


def test_bad_profiles_are_named(tmp_path: Path) -> None:
    with pytest.raises(ProfileError, match=r"no such latency profile.*orin"):
        load_profile("nope")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(ProfileError, match=r"bad\.json: malformed"):
        load_profile(str(bad))
    bad.write_text(json.dumps({"name": "b", "median_ms": -1}))
    with pytest.raises(ProfileError, match="median_ms > 0"):
        load_profile(str(bad))


@pytest.mark.parametrize("fps", [12.0, 1.5, 1.0])
def test_a_rate_spec_is_a_profile_of_median_1000_over_fps(fps: float) -> None:
    p = load_profile(f"fps:{fps:g}")
    assert p.median_ms == pytest.approx(1000.0 / fps)
    assert p.fps == fps and p.min_ms < p.median_ms < p.max_ms
    with pytest.raises(ProfileError, match="number of frames"):
        load_profile("fps:fast")
    with pytest.raises(ProfileError, match="> 0"):
        load_profile("fps:0")
