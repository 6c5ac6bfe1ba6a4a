"""Prometheus metrics (``prometheus-client``), in a registry of their own.

- ``magbias_http_requests_total{method, route, status}``
- ``magbias_http_request_duration_seconds{method, route, status}`` (histogram)
- ``magbias_passes_ingested_total``, ``magbias_samples_ingested_total`` (new passes only; an
  idempotent re-upload counts nothing)
- ``magbias_bias_alerts_total{spacecraft_id}`` (estimates flagged by the bias change alert) and
  ``magbias_jobs{state}`` (jobs per state), read from the database at scrape time

``route`` is the route template (``/api/v1/spacecraft/{spacecraft_id}``), never the raw path,
so that the label set stays bounded; unmatched paths are ``unmatched``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client import exposition as _exposition
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector
from sqlalchemy.orm import Session, sessionmaker

from app.db.queue import counts_by_status
from app.services.estimates import alert_counts

_log = logging.getLogger("magbias.api")

REGISTRY = CollectorRegistry(auto_describe=True)
CONTENT_TYPE = _exposition.CONTENT_TYPE_LATEST

HTTP_REQUESTS = Counter(
    "magbias_http_requests",
    "HTTP requests answered, by method, route template and status.",
    ("method", "route", "status"),
    registry=REGISTRY,
)
HTTP_DURATION = Histogram(
    "magbias_http_request_duration_seconds",
    "HTTP request latency in seconds, by method, route template and status.",
    ("method", "route", "status"),
    buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0),
    registry=REGISTRY,
)
PASSES_INGESTED = Counter(
    "magbias_passes_ingested", "Telemetry passes stored (new content only).", registry=REGISTRY
)
SAMPLES_INGESTED = Counter(
    "magbias_samples_ingested", "Magnetometer samples stored (new passes only).", registry=REGISTRY
)


class DatabaseCollector(Collector):
    """Read at scrape time from the database, so that estimates stored by worker processes
    count too: ``magbias_bias_alerts_total{spacecraft_id}`` and ``magbias_jobs{state}``."""

    def __init__(self) -> None:
        self.factories: list[sessionmaker[Session]] = []

    @contextmanager
    def watch(self, factory: sessionmaker[Session]) -> Iterator[None]:
        """Read from ``factory``'s database while the block runs (the newest one wins)."""
        self.factories.append(factory)
        try:
            yield
        finally:
            self.factories.remove(factory)

    def _families(self) -> tuple[CounterMetricFamily, GaugeMetricFamily]:
        return (
            CounterMetricFamily(
                "magbias_bias_alerts",
                "Estimates flagged because the bias changed by more than "
                "MAGBIAS_BIAS_ALERT_SIGMA combined sigmas, by spacecraft.",
                labels=["spacecraft_id"],
            ),
            GaugeMetricFamily("magbias_jobs", "Background jobs by state.", labels=["state"]),
        )

    def describe(self) -> Iterator[Metric]:
        yield from self._families()

    def collect(self) -> Iterator[Metric]:
        if not self.factories:
            return
        alerts, jobs = self._families()
        try:
            with self.factories[-1]() as s:
                for sc_id, n in alert_counts(s):
                    alerts.add_metric([str(sc_id)], n)
                for state, n in counts_by_status(s).items():
                    jobs.add_metric([state], n)
        except Exception as exc:  # a scrape must not fail because the database is down
            _log.warning("job metrics unavailable: %s", exc)
            return
        yield alerts
        yield jobs


DATABASE = DatabaseCollector()
REGISTRY.register(DATABASE)


def observe_request(method: str, route: str, status: int, duration_s: float) -> None:
    labels = (method, route, str(status))
    HTTP_REQUESTS.labels(*labels).inc()
    HTTP_DURATION.labels(*labels).observe(duration_s)


def record_ingest(samples: int) -> None:
    PASSES_INGESTED.inc()
    SAMPLES_INGESTED.inc(samples)


def render() -> bytes:
    """The Prometheus text exposition of every metric."""
    return generate_latest(REGISTRY)
