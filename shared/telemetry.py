"""Prometheus metrics for a service: one registry, one ``/metrics`` port, named with units.

Every service builds one :class:`Telemetry`; its metrics live in a private
``CollectorRegistry`` (not the global one), so several services — or tests —
can share a process. Every exported sample carries ``service="<name>"``, added
at scrape time, so dashboards can tell the compensators apart without each
call site repeating the label.

Naming rules, enforced: names start with ``lasp_``; counters end in ``_total``;
histograms end in ``_seconds`` (latencies in seconds, the base unit, buckets
from 1 ms to 2 s); gauges must not end in ``_total`` and should name their unit
(``_seconds``, ``_bytes``, ``_ratio``, ``_hz``) unless they are plain counts
(``lasp_boxes``), so nobody has to guess whether an "age" is in ms.

    tm = Telemetry("compensator-kalman", port=9103)
    answer = tm.histogram("lasp_answer_latency_seconds", "Tick receipt to answer")
    answer.observe(0.0021)
    tm.close()
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, start_http_server
from prometheus_client.exposition import generate_latest
from prometheus_client.metrics_core import Metric

from .settings import default
from .topics import check_name

log = logging.getLogger(__name__)

# 1 ms .. 2 s, roughly x1.5 per step: detector latencies (tens to hundreds of ms)
# and transport/answer latencies (ms) both resolve well.
LATENCY_BUCKETS: tuple[float, ...] = (
    0.001, 0.0015, 0.002, 0.003, 0.005, 0.0075, 0.01, 0.015, 0.02, 0.03, 0.05, 0.075,
    0.1, 0.15, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0,
)

__all__ = ["LATENCY_BUCKETS", "Telemetry"]


class _WithService:
    """A registry view that adds ``service=...`` to every sample at collect time."""

    def __init__(self, inner: Any, service: str) -> None:
        self._inner = inner
        self._service = service

    def collect(self) -> Iterable[Metric]:
        for m in self._inner.collect():
            out = Metric(m.name, m.documentation, m.type, m.unit)
            out.samples = [
                s._replace(labels={"service": self._service, **s.labels}) for s in m.samples
            ]
            yield out

    def restricted_registry(self, names: Iterable[str]) -> _WithService:
        return _WithService(self._inner.restricted_registry(names), self._service)


class Telemetry:
    """A service's metrics registry and, if ``port`` is truthy, its HTTP exporter.

    ``port`` None or 0 disables the exporter (metrics are still counted and can
    be read with :meth:`text` / :meth:`value`). :attr:`port` is the bound port or
    None. ``addr`` defaults to the LASP_METRICS_ADDR setting (every interface, as a
    container needs; `lasp bench` runs bind 127.0.0.1). Metric getters are idempotent:
    asking twice for a name returns the same metric (and fails if the kind or labels
    differ).
    """

    def __init__(self, service: str, port: int | None = None, *, addr: str | None = None
                 ) -> None:
        addr = addr or default("LASP_METRICS_ADDR") or "0.0.0.0"
        self.service = check_name(service, "service")
        self.registry = CollectorRegistry()
        self._view = _WithService(self.registry, self.service)
        self._metrics: dict[str, tuple[type, tuple[str, ...], Any]] = {}
        self._server: Any = None
        self.port: int | None = None
        if port:
            self._server, _thread = start_http_server(port, addr=addr, registry=self._view)
            self.port = int(self._server.server_port)
            log.info("%s: metrics on http://%s:%d/metrics", self.service, addr, self.port)

    # -- metric getters ------------------------------------------------------------------

    def _get(self, cls: type, name: str, doc: str, labels: Sequence[str], **kw: Any) -> Any:
        if not name.startswith("lasp_"):
            raise ValueError(f"metric {name!r} must start with 'lasp_'")
        labels = tuple(labels)
        if "service" in labels:
            raise ValueError("the 'service' label is added by Telemetry; do not declare it")
        known = self._metrics.get(name)
        if known:
            if known[:2] != (cls, labels):
                raise ValueError(f"metric {name!r} already exists as {known[0].__name__}{known[1]}")
            return known[2]
        metric = cls(name, doc, labelnames=labels, registry=self.registry, **kw)
        self._metrics[name] = (cls, labels, metric)
        return metric

    def counter(self, name: str, doc: str, labels: Sequence[str] = ()) -> Counter:
        """A monotonically increasing count; ``name`` ends in ``_total``."""
        if not name.endswith("_total"):
            raise ValueError(f"counter {name!r} must end in '_total'")
        return self._get(Counter, name, doc, labels)

    def gauge(self, name: str, doc: str, labels: Sequence[str] = ()) -> Gauge:
        """A value that goes up and down (seconds, bytes, ratios or plain counts)."""
        if name.endswith(("_total", "_count", "_sum", "_bucket")):
            raise ValueError(f"gauge {name!r} ends in a counter/histogram suffix")
        return self._get(Gauge, name, doc, labels)

    def histogram(
        self, name: str, doc: str, labels: Sequence[str] = (),
        buckets: Sequence[float] = LATENCY_BUCKETS,
    ) -> Histogram:
        """A latency distribution in seconds; ``name`` ends in ``_seconds``."""
        if not name.endswith("_seconds"):
            raise ValueError(f"histogram {name!r} must end in '_seconds' (observe seconds)")
        return self._get(Histogram, name, doc, labels, buckets=tuple(buckets))

    # -- reading -------------------------------------------------------------------------

    def text(self) -> str:
        """The exposition text a scrape would get (with the service label)."""
        return generate_latest(self._view).decode()

    def value(self, name: str, **labels: str) -> float | None:
        """One sample's current value (e.g. ``value("lasp_x_total", topic="frames")``)."""
        return self.registry.get_sample_value(name, labels or None)

    # -- lifecycle -----------------------------------------------------------------------

    def close(self) -> None:
        """Stop the exporter (idempotent)."""
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None

    def __enter__(self) -> Telemetry:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
