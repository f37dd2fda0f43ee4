"""What an operator watches: structured JSON logs and Prometheus metrics.

* :class:`JSONFormatter` writes every ``logging`` record as one JSON object a line (time, level, logger, message
  and the record's extra fields); :func:`configure_logging` puts it on the root logger (``calib serve
  --log-format json``, the default; ``text`` for a terminal).
* :class:`RequestLog`, an ASGI middleware, logs one line a request: its id (``X-Request-ID``, made if the client
  sent none, and returned), method, route, status, latency and the token's id (never its secret), and times it
  into the metrics.
* :class:`Metrics` holds the server's own Prometheus registry: request latency histograms by route, method and
  status; jobs by state and the queue's depth (read from the registry at each scrape); job durations; worker
  restarts. ``GET /metrics`` serves it in Prometheus' text format.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import re
import secrets
import time
from collections.abc import Callable
from typing import Any

from .limits import ASGIApp, Message, Receive, Scope, Send

REQUEST_ID = re.compile(r"[A-Za-z0-9._-]{1,64}")
"""A client's ``X-Request-ID`` that is kept as it is (anything else is replaced by one of the server's)."""
STANDARD = set(logging.LogRecord("", 0, "", 0, "", (), None).__dict__) | {"message", "asctime"}


class JSONFormatter(logging.Formatter):
    """One JSON object a record: ``time`` (UTC, ISO 8601), ``level``, ``logger``, ``message``, the extra fields
    given to the call (``log.info(..., extra={...})``) and ``exception`` with its traceback."""

    def format(self, record: logging.LogRecord) -> str:
        """The record as one JSON line."""
        out: dict[str, Any] = {"time": dt.datetime.fromtimestamp(record.created, dt.UTC).isoformat(),
                               "level": record.levelname, "logger": record.name, "message": record.getMessage()}
        out.update({k: v for k, v in record.__dict__.items() if k not in STANDARD and not k.startswith("_")})
        if record.exc_info:
            out["exception"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str)


def configure_logging(kind: str = "json", level: int = logging.INFO) -> None:
    """The root logger's handler on stderr: JSON lines (``kind="json"``) or plain text (``"text"``); uvicorn's
    own access log is left off (:class:`RequestLog` writes one line a request)."""
    handler = logging.StreamHandler()
    handler.setFormatter(JSONFormatter() if kind == "json" else logging.Formatter(
        "%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)
    for name in ("uvicorn", "uvicorn.error"):
        logging.getLogger(name).handlers[:] = []
        logging.getLogger(name).propagate = True
    logging.getLogger("uvicorn.access").disabled = True


class Metrics:
    """The server's Prometheus metrics, on a registry of its own (several apps in one process do not clash).

    ``gauges`` is called at each scrape for the jobs by state and the queue's depth."""

    def __init__(self, gauges: Callable[[], dict[str, int]] | None = None) -> None:
        from prometheus_client import CollectorRegistry, Counter, Histogram
        from prometheus_client.core import GaugeMetricFamily

        self.registry = CollectorRegistry()
        self.requests = Histogram("calib_request_seconds", "HTTP request latency", ["method", "route", "status"],
                                  registry=self.registry,
                                  buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60))
        self.job_seconds = Histogram("calib_job_seconds", "a job's run on a worker, by kind and outcome",
                                     ["kind", "state"], registry=self.registry,
                                     buckets=(0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 600, 1800))
        self.worker_restarts = Counter("calib_worker_restarts", "worker pools rebuilt after a worker died",
                                       registry=self.registry)
        self.uploads = Counter("calib_uploads", "capture uploads by outcome", ["outcome"], registry=self.registry)
        source = gauges

        class Jobs:
            def collect(self) -> Any:
                counts = source() if source is not None else {}
                family = GaugeMetricFamily("calib_jobs", "jobs in the registry by state", labels=["state"])
                for state, count in sorted(counts.items()):
                    family.add_metric([state], count)
                yield family
                yield GaugeMetricFamily("calib_queue_depth", "jobs queued, not yet taken",
                                        value=counts.get("queued", 0))

        self.registry.register(Jobs())

    def exposition(self) -> tuple[bytes, str]:
        """The metrics in Prometheus' text format, and its content type."""
        from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

        return generate_latest(self.registry), CONTENT_TYPE_LATEST


def template(scope: Scope) -> str:
    """The route a request matched, its parameters as ``{name}`` (``/api/v1/jobs/{job_id}``): a label of few
    values; ``unmatched`` for a path no route has."""
    if scope.get("route") is None:
        return "unmatched"
    path = str(scope.get("path", ""))
    for name, value in sorted(scope.get("path_params", {}).items(), key=lambda kv: -len(str(kv[1]))):
        text = str(value)
        if text:
            path = path.replace(f"/{text}", f"/{{{name}}}", 1)
    return path


class RequestLog:
    """The middleware: one log line and one latency sample per request, and its ``X-Request-ID``."""

    def __init__(self, app: ASGIApp, *, metrics: Metrics | None = None) -> None:
        self.app, self.metrics = app, metrics
        self.log = logging.getLogger("calib.service.requests")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """The ASGI application: the wrapped one, logged and timed."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        given = dict(scope.get("headers", ())).get(b"x-request-id", b"").decode("latin-1")
        request_id = given if REQUEST_ID.fullmatch(given) else secrets.token_hex(8)
        scope.setdefault("state", {})["request_id"] = request_id
        status = 500
        start = time.perf_counter()

        async def sent(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
                message = dict(message, headers=[*message.get("headers", []),
                                                 (b"x-request-id", request_id.encode())])
            await send(message)

        try:
            await self.app(scope, receive, sent)
        finally:
            latency = time.perf_counter() - start
            route = template(scope)
            if self.metrics is not None:
                self.metrics.requests.labels(scope.get("method", ""), route, str(status)).observe(latency)
            self.log.info("%s %s %d", scope.get("method", ""), route, status,
                          extra={"request_id": request_id, "method": scope.get("method", ""), "route": route,
                                 "status": status, "latency_s": round(latency, 6),
                                 "token": scope.get("state", {}).get("token_id")})


__all__ = ["JSONFormatter", "Metrics", "RequestLog", "configure_logging"]
