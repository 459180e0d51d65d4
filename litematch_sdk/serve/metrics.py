"""Prometheus metrics of one server (its own registry) and the ASGI middleware that records them.

Exposed at ``GET /metrics`` in the Prometheus text format: requests by route and status,
errors by status, requests in progress, the pool's queue depth, running jobs and capacity,
and histograms of request and inference latency.
"""
from __future__ import annotations

import time

from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .pool import InferencePool

#: Latency buckets in seconds: a small CPU image takes ~0.1 s, a large one tens of seconds.
BUCKETS = (0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 25.0, 60.0, 120.0)
CONTENT_TYPE = CONTENT_TYPE_LATEST


class Metrics:
    """The server's counters, gauges and histograms, in a registry of their own."""

    def __init__(self, pool: InferencePool, routes: set[str]):
        self.registry = CollectorRegistry()
        self.routes = routes
        r = self.registry
        self.requests = Counter("litematch_requests", "HTTP requests by route and status",
                                ["route", "status"], registry=r)
        self.errors = Counter("litematch_errors", "HTTP responses with status >= 400, by status",
                              ["status"], registry=r)
        self.latency = Histogram("litematch_request_duration_seconds", "HTTP request latency by route",
                                 ["route"], buckets=BUCKETS, registry=r)
        self.inference = Histogram("litematch_inference_seconds", "Model time of one prediction, by model",
                                   ["model"], buckets=BUCKETS, registry=r)
        self.in_progress = Gauge("litematch_requests_in_progress", "HTTP requests being handled", registry=r)
        for name, doc, key in (("litematch_queue_depth", "Admitted inference jobs waiting for a worker", "waiting"),
                               ("litematch_inference_running", "Inference jobs running now", "running"),
                               ("litematch_inference_capacity", "Jobs admitted at most (workers + queue)",
                                "capacity")):
            Gauge(name, doc, registry=r).set_function(lambda key=key: pool.stats()[key])

    def route(self, path: str) -> str:
        """The route label: the path for known routes, "other" for the rest (bounded cardinality)."""
        if path.startswith("/static/"):
            return "/static"
        return path if path in self.routes else "other"

    def render(self) -> bytes:
        return generate_latest(self.registry)


class MetricsMiddleware:
    """Count and time every HTTP request, including those refused before the app ran."""

    def __init__(self, app: ASGIApp, metrics: Metrics):
        self.app, self.metrics = app, metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        m, route, status = self.metrics, self.metrics.route(scope["path"]), {"code": 500}
        t0 = time.perf_counter()

        async def record_status(message: Message) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
            await send(message)

        m.in_progress.inc()
        try:
            await self.app(scope, receive, record_status)
        finally:
            m.in_progress.dec()
            code = str(status["code"])
            m.requests.labels(route, code).inc()
            if status["code"] >= 400:
                m.errors.labels(code).inc()
            m.latency.labels(route).observe(time.perf_counter() - t0)
