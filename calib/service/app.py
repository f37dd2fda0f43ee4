"""The calibration service's HTTP API (FastAPI): captures, instruments and tokens, under ``/api/v1``.

A thin shell on the library: a route checks its caller's token, validates, and hands over to
:mod:`calib.service.store` (the same reader and mapping options as the command line) and :mod:`calib.service.tokens`;
its JSON is the store's record, written by :func:`calib.core.fileio.dumps` (no NaN, numpy scalars cast). Bad
input is refused with the library's own message, ``{"detail": "..."}``: 422 (404 for a name the registry
does not hold, 409 for bytes stored already otherwise, 413 for an upload over the limit).

Every route under ``/api/v1`` needs ``Authorization: Bearer TOKEN``: none, unknown or revoked is 401, a role
below the route's 403 (``read`` may GET; ``calibrate`` may also upload; ``admin`` may also manage tokens).
``GET /healthz``, ``/openapi.json`` and the dashboard, ``GET /`` (:mod:`calib.service.dashboard`: a page that asks for a
token, then reads this API), need none.
"""

import contextlib
import errno
import logging
import os
import secrets
from collections.abc import AsyncIterator
from typing import Any, cast

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from starlette.concurrency import run_in_threadpool

from calib.core.errors import Conflict, Forbidden, InputError, NoSpace, NotFound, Overloaded, TooLarge
from calib.core.fileio import dumps
from calib.io.layout import MAX_SAMPLES, check_limit

from . import dashboard, docs
from .decoding import MEMORY_MB, Decoder
from .jobs import LEASE_S, QUEUE_PER_TOKEN, JobRunner
from .limits import IDLE_S, BodyLimit, HostCheck, clip
from .observe import Metrics, RequestLog
from .registry import Registry
from .routes import calibrations, captures, health, instruments, jobs, measurements, tokens
from .routes import dashboard as dashboard_routes
from .store import CaptureStore

API = "/api/v1"
STATUS_OF_ERROR = ((NotFound, 404), (Forbidden, 403), (Conflict, 409), (TooLarge, 413), (Overloaded, 429),
                   (NoSpace, 507), (InputError, 422))
log = logging.getLogger(__name__)
API_ROUTERS = (captures, instruments, calibrations, measurements, jobs, tokens)
"""The modules of the routes under :data:`API` (each one's ``router``), in the order the schema lists them."""


class RecordJSON(JSONResponse):
    """JSON as the command line writes it (:func:`calib.core.fileio.dumps`: no NaN, numpy scalars cast)."""

    def render(self, content: Any) -> bytes:
        """``content`` as the body: :func:`calib.core.fileio.dumps`, UTF-8."""
        return dumps(content).encode()


def operation_id(route: APIRoute) -> str:
    """A route's OpenAPI operation id: its function's name (``upload_capture``), which is unique in the app."""
    return route.name


def said(request: Request, text: str) -> str:
    """What an answer may say of ``text``: no path of the server's (:meth:`CaptureStore.scrub`), clipped."""
    return clip(request.app.state.store.scrub(text))


async def refused(request: Request, exc: Exception) -> RecordJSON:
    """The library's refusal as its status (:data:`STATUS_OF_ERROR`) and ``{"detail": message}``.

    Registered for :class:`calib.core.errors.InputError` (so ``exc`` is one, or of a subclass); typed
    ``Exception``, as Starlette's ``add_exception_handler`` takes a handler of any exception.
    """
    status = next(code for kind, code in STATUS_OF_ERROR if isinstance(exc, kind))
    headers = {"Retry-After": str(int(exc.retry_after_s))} if isinstance(exc, Overloaded) else None
    return RecordJSON({"detail": said(request, str(exc))}, status_code=status, headers=headers)


async def unexpected(request: Request, exc: Exception) -> RecordJSON:
    """Whatever else went wrong, as JSON with a reason, never a bare 500: a full disk is 507 (nothing was
    stored), no memory 503; anything else 500 with the request's id, its traceback in the server's log.

    Registered for ``Exception`` (Starlette then calls it from its outermost middleware)."""
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return RecordJSON({"detail": "the server's disk is full: nothing was stored; try again once space is "
                                     "freed"}, status_code=507)
    if isinstance(exc, MemoryError):
        return RecordJSON({"detail": "the server is out of memory: nothing was stored; try again later"},
                          status_code=503, headers={"Retry-After": "30"})
    reference = secrets.token_hex(4)
    log.error("internal error %s on %s %s", reference, request.method, request.url.path, exc_info=exc)
    return RecordJSON({"detail": f"internal error {reference}: {type(exc).__name__} (the server's log has its "
                                 "traceback under this reference)"}, status_code=500)


async def invalid(_request: Request, exc: Exception) -> RecordJSON:
    """FastAPI's refusal of a request that does not fit the route (a parameter missing or of the wrong type) in
    the one error shape: 422 and ``{"detail": message}``, each problem as ``where: what`` on one line.

    Registered for :class:`fastapi.exceptions.RequestValidationError`, which ``exc`` therefore is.
    """
    validation = cast(RequestValidationError, exc)     # registered for it alone (the handler's type is Starlette's)
    problems = ["{}: {}".format(" ".join(map(str, error.get("loc", ()))), error.get("msg", "invalid"))
                for error in validation.errors()]
    return RecordJSON({"detail": "; ".join(problems) or "invalid request"}, status_code=422)


def check_root_path(root_path: str) -> str:
    """``--root-path``: empty, or a path that starts with ``/`` and does not end with one."""
    if root_path and (not root_path.startswith("/") or root_path.endswith("/") or not root_path.isprintable()
                      or any(c in root_path for c in "?#\\ ")):
        raise InputError(f"--root-path must be a path like /calib (a leading '/', no trailing one), got "
                         f"{root_path[:60]!r}")
    return root_path


def create_app(data_dir: str | os.PathLike[str], database_url: str | None = None, max_upload_mb: float = 1024, *,
               workers: int | None = None, scheduler: str | None = None, drain_s: float = 60.0,
               max_samples: int = MAX_SAMPLES, decode_memory_mb: float = MEMORY_MB,
               queue_per_token: int = QUEUE_PER_TOKEN, body_idle_s: float = IDLE_S, root_path: str = "",
               allowed_hosts: tuple[str, ...] | None = None, lease_s: float = LEASE_S) -> FastAPI:
    """The service's application on the registry of ``data_dir`` (migrated on opening).

    Parameters
    ----------
    data_dir : path
        Where the SQLite registry (by default) and the captures live; made if missing.
    database_url : str, optional
        An SQLAlchemy URL instead of ``sqlite:///DIR/registry.sqlite``.
    max_upload_mb : float
        The largest upload accepted (MiB); larger ones are refused with 413, before or while reading them.
    workers, scheduler, drain_s : optional
        Where the jobs run (:class:`calib.service.jobs.JobRunner`): spawned worker processes (default the core
        count) or a Dask scheduler's workers; how long a graceful stop waits for running jobs.
    max_samples, decode_memory_mb : optional
        The longest channel an upload may hold, refused from its headers before decoding; the memory its decoding
        may take in its worker process (:class:`calib.service.decoding.Decoder`).
    queue_per_token : int
        The most jobs one token may have queued or running (one more: 429).
    body_idle_s : float
        How long a body may pause between two chunks (:class:`calib.service.limits.BodyLimit`; then 408).
    root_path : str
        The path a proxy serves the API under (``/calib``): the schema, ``/docs`` and the dashboard use it.
    lease_s : float
        How long this server's hold on a running job lasts unless renewed (:class:`calib.service.jobs.JobRunner`).
    allowed_hosts : tuple of str, optional
        The ``Host`` headers answered (others get 400: a DNS-rebinding page cannot reach a loopback server);
        ``None``: any.
    """
    from calib.core.version import installed_version

    if not max_upload_mb > 0:
        raise InputError(f"--max-upload-mb must be > 0, got {max_upload_mb}")
    if not 0 < body_idle_s < 3600:
        raise InputError(f"--body-idle-s must lie in 0 to 3600 s, got {body_idle_s}")
    version = installed_version()
    registry = Registry(data_dir, database_url)
    store = CaptureStore(registry, max_samples=check_limit(max_samples), decoder=Decoder(memory_mb=decode_memory_mb))
    runner = JobRunner(registry, store, workers=workers, scheduler=scheduler, drain_s=drain_s,
                       queue_per_token=queue_per_token, lease_s=lease_s)

    @contextlib.asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        runner.start()
        try:
            yield
        finally:
            await run_in_threadpool(runner.stop)        # drains the running jobs (SIGTERM)
            await run_in_threadpool(store.decoder.close)
            registry.close()

    root_path = check_root_path(root_path)
    app = FastAPI(title="fmcw-calib", version=version, lifespan=lifespan, default_response_class=RecordJSON,
                  description=__doc__.split("\n\n", 1)[1], generate_unique_id_function=operation_id,
                  root_path=root_path, docs_url=None, redoc_url=None)
    app.state.registry, app.state.store, app.state.runner = registry, store, runner
    app.state.version, app.state.max_upload_bytes = version, int(max_upload_mb * 2**20)
    app.state.dashboard = dashboard.page(root_path)
    app.state.metrics = runner.metrics = Metrics(runner.counts)
    app.add_exception_handler(InputError, refused)
    app.add_exception_handler(RequestValidationError, invalid)
    app.add_exception_handler(Exception, unexpected)
    app.add_middleware(BodyLimit, upload_bytes=app.state.max_upload_bytes, uploads=(("POST", f"{API}/captures"),),
                       idle_s=body_idle_s)
    if allowed_hosts is not None:
        app.add_middleware(HostCheck, allowed=tuple(allowed_hosts))
    app.add_middleware(RequestLog, metrics=app.state.metrics)
    app.include_router(health.router)
    docs.mount(app)
    app.include_router(dashboard_routes.router)
    for module in API_ROUTERS:
        app.include_router(module.router, prefix=API)
    return app


__all__ = ["API", "RecordJSON", "create_app"]
