"""Prometheus helper: per-process registries, naming rules, the /metrics endpoint."""

from __future__ import annotations

import urllib.error
import urllib.request

import pytest
from helpers.zenoh import free_port

from lasp.shared.telemetry import LATENCY_BUCKETS, Telemetry


def scrape(url: str) -> str:
    with urllib.request.urlopen(url, timeout=5) as r:
        return r.read().decode()


def test_disabled_exporter_still_counts():
    for port in (None, 0):
        tm = Telemetry("svc", port=port)
        assert tm.port is None
        tm.counter("lasp_things_total", "Things").inc(2)
        assert tm.value("lasp_things_total") == 2
        tm.close()


def test_http_endpoint_serves_metrics_with_the_service_label():
    port = free_port()
    with Telemetry("comp-kalman", port=port, addr="127.0.0.1") as tm:
        assert tm.port == port
        tm.counter("lasp_messages_malformed_total", "Dropped", ["topic"]).labels("frames").inc()
        tm.histogram("lasp_answer_latency_seconds", "Tick to answer").observe(0.003)
        tm.gauge("lasp_detection_age_seconds", "Age of the detection in use").set(0.12)
        text = scrape(f"http://127.0.0.1:{tm.port}/metrics")
        assert 'lasp_messages_malformed_total{service="comp-kalman",topic="frames"} 1.0' in text
        assert 'lasp_answer_latency_seconds_bucket{le="0.005",service="comp-kalman"} 1.0' in text
        assert 'lasp_detection_age_seconds{service="comp-kalman"} 0.12' in text
        only = scrape(f"http://127.0.0.1:{tm.port}/metrics?name[]=lasp_detection_age_seconds")
        assert "lasp_detection_age_seconds" in only and "malformed" not in only
    with pytest.raises(urllib.error.URLError):
        scrape(f"http://127.0.0.1:{port}/metrics")  # closed


def test_registries_are_independent():
    a, b = Telemetry("a"), Telemetry("b")
    a.counter("lasp_x_total", "x").inc()
    b.counter("lasp_x_total", "x").inc(5)
    assert a.value("lasp_x_total") == 1 and b.value("lasp_x_total") == 5
    assert 'service="a"' in a.text() and 'service="b"' not in a.text()


def test_getters_are_idempotent_and_enforce_units():
    tm = Telemetry("svc")
    assert tm.counter("lasp_a_total", "a") is tm.counter("lasp_a_total", "a")
    with pytest.raises(ValueError, match="already exists"):
        tm.counter("lasp_a_total", "a", ["topic"])
    with pytest.raises(ValueError, match="_total"):
        tm.counter("lasp_frames", "no unit")
    with pytest.raises(ValueError, match="_seconds"):
        tm.histogram("lasp_latency_ms", "wrong unit")
    with pytest.raises(ValueError, match="lasp_"):
        tm.gauge("frames_in_flight", "no prefix")
    with pytest.raises(ValueError):
        tm.gauge("lasp_drops_total", "a counter in disguise")
    with pytest.raises(ValueError, match="service"):
        tm.counter("lasp_b_total", "b", ["service"])
    with pytest.raises(ValueError):
        Telemetry("bad name")


def test_latency_buckets_cover_1ms_to_2s():
    assert LATENCY_BUCKETS[0] == 0.001 and LATENCY_BUCKETS[-1] == 2.0
    assert list(LATENCY_BUCKETS) == sorted(LATENCY_BUCKETS)
