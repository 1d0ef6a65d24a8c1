"""Prometheus metrics of the REST service (``GET /metrics``).

Each app has its own registry (so several apps in one process, as in the tests, do not
clash). Request metrics are labelled with the route's path template (``/v1/jobs/{job_id}``),
never the raw path, so the label set stays small; requests that match no route are
counted under ``route="unmatched"``. The job and frame figures are read from the store at
scrape time: they are the database's truth, whichever process wrote it.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator

from prometheus_client import CollectorRegistry, Counter, Histogram
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector
from sqlalchemy import func, select
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from physeme.jobs.states import FrameStatus, JobState
from physeme.store import FrameResult, Job

logger = logging.getLogger(__name__)

#: Latency buckets, seconds: loopback requests take a millisecond or two.
LATENCY_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)


class StoreCollector(Collector):
    """Jobs by state (gauge) and frames committed by status (counter), from the store."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.sessions = sessions

    def describe(self) -> list[Metric]:
        """Nothing up front: the registry must not scrape the database when it registers."""
        return []

    def collect(self) -> Iterator[Metric]:
        """Reads the figures; a database that cannot be read gives ``physeme_store_up 0``."""
        up = GaugeMetricFamily("physeme_store_up", "1 if the store answered this scrape.")
        try:
            with self.sessions() as session:
                jobs = {
                    JobState(state): int(count)
                    for state, count in session.execute(
                        select(Job.state, func.count()).group_by(Job.state)
                    )
                }
                frames = {
                    FrameStatus(status): int(count)
                    for status, count in session.execute(
                        select(FrameResult.status, func.count()).group_by(FrameResult.status)
                    )
                }
        except SQLAlchemyError as error:  # a scrape must answer even when the store cannot
            logger.warning("metrics: the store could not be read: %s", error)
            up.add_metric([], 0.0)
            yield up
            return
        up.add_metric([], 1.0)
        yield up
        by_state = GaugeMetricFamily("physeme_jobs", "Jobs by state.", labels=["state"])
        for state in JobState:
            by_state.add_metric([state.value], float(jobs.get(state, 0)))
        yield by_state
        committed = CounterMetricFamily(
            "physeme_frames_committed", "Frame results committed, by status.", labels=["status"]
        )
        for status in FrameStatus:
            committed.add_metric([status.value], float(frames.get(status, 0)))
        yield committed


class Metrics:
    """The registry of one app and its request metrics."""

    def __init__(self, sessions: sessionmaker[Session]) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        self.requests = Counter(
            "physeme_api_requests",
            "HTTP requests answered, by method, route template and status.",
            ["method", "route", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "physeme_api_request_duration_seconds",
            "Time to answer an HTTP request, by method, route template and status.",
            ["method", "route", "status"],
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.registry.register(StoreCollector(sessions))

    def observe(self, method: str, route: str, status: int, seconds: float) -> None:
        """Counts one answered request."""
        labels = (method, route, str(status))
        self.requests.labels(*labels).inc()
        self.latency.labels(*labels).observe(seconds)


class MetricsMiddleware:
    """Times every HTTP request and counts it by route template and status."""

    def __init__(self, app: ASGIApp, *, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500

        async def send_and_record(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            await self.app(scope, receive, send_and_record)
        finally:
            route = scope.get("route")
            template = getattr(route, "path", None) or "unmatched"
            self.metrics.observe(scope["method"], template, status, time.perf_counter() - start)
