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
from typing import Annotated

from fastapi import APIRouter, Depends, FastAPI, HTTPException, Query, Request, Response
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel
from sqlalchemy import text
from starlette.concurrency import run_in_threadpool

from calib.core.errors import Conflict, InputError, NotFound, TooLarge
from calib.core.fileio import dumps
from calib.io.reading import OPTIONS, ReadingOptions

from . import dashboard, history, tokens
from .jobs import JobRunner, check_calibration_options
from .registry import JOB_STATES, Calibration, Registry, Token, check_instrument, found
from .store import CaptureStore

API = "/api/v1"
OCTET_STREAM = "application/octet-stream"
STATUS_OF_ERROR = ((NotFound, 404), (Conflict, 409), (TooLarge, 413), (InputError, 422))


class RecordJSON(JSONResponse):
    """JSON as the command line writes it (:func:`calib.core.fileio.dumps`: no NaN, numpy scalars cast)."""

    def render(self, content) -> bytes:
        return dumps(content).encode()


class CaptureRecord(BaseModel):
    id: str
    sha256: str
    instrument: str
    samples: int
    fs: float
    reference_delay_s: float
    format: str
    size_bytes: int
    reading: dict
    created_at: str


class InstrumentRecord(BaseModel):
    id: str
    created_at: str
    captures: int


class TokenRecord(BaseModel):
    id: str
    name: str
    role: str
    created_at: str
    revoked_at: str | None


class NewToken(TokenRecord):
    token: str
    """The token itself, ``<id>.<secret>``: shown in this answer only."""


class TokenRequest(BaseModel):
    name: str
    role: str


class Health(BaseModel):
    status: str
    version: str


class CalibrationRequest(BaseModel):
    """One capture (``capture``), or several of one instrument calibrated jointly (``captures``, ``joint``)."""

    capture: str | None = None
    captures: list[str] | None = None
    joint: bool = False
    method: str = "sweep"
    options: dict = {}


class MeasurementRequest(BaseModel):
    capture: str
    calibration: str


class JobAccepted(BaseModel):
    job: str


class JobRecord(BaseModel):
    id: str
    kind: str
    state: str
    progress: float
    result: str | None
    error: str | None
    attempts: int
    instrument: str | None
    created_at: str
    updated_at: str


def capture_parameters() -> list[dict]:
    """The upload's query parameters but ``instrument`` in OpenAPI's words, from the table they are parsed by
    (:data:`calib.io.reading.OPTIONS`): each named as the command line's flag without its dashes."""
    kinds = {float: "number", int: "integer", str: "string"}
    out = []
    for option in OPTIONS:
        schema: dict = {"type": kinds[option.kind]}
        if option.choices:
            schema["enum"] = list(option.choices)
        out.append({"name": option.flag, "in": "query", "required": False, "schema": schema,
                    "description": option.help})
    return out


def create_app(data_dir, database_url: str | None = None, max_upload_mb: float = 1024, *,
               workers: int | None = None, scheduler: str | None = None, drain_s: float = 60.0) -> FastAPI:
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
    """
    from calib.core.version import installed_version

    __version__ = installed_version()

    if not max_upload_mb > 0:
        raise InputError(f"--max-upload-mb must be > 0, got {max_upload_mb}")
    max_bytes = int(max_upload_mb * 2**20)
    registry = Registry(data_dir, database_url)
    store = CaptureStore(registry)
    runner = JobRunner(registry, store, workers=workers, scheduler=scheduler, drain_s=drain_s)

    bearer = HTTPBearer(auto_error=False, description="a token made by 'calib token create'")

    def caller(credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]) -> Token:
        if credentials is None:
            raise HTTPException(401, "no bearer token: send the header 'Authorization: Bearer TOKEN'",
                                headers={"WWW-Authenticate": "Bearer"})
        token = tokens.authenticate(registry, credentials.credentials)
        if token is None:
            raise HTTPException(401, "unknown or revoked token", headers={"WWW-Authenticate": "Bearer"})
        return token

    def require(role: str):
        def check(token: Annotated[Token, Depends(caller)]) -> Token:
            if not tokens.allows(token.role, role):
                raise HTTPException(403, f"a {token.role!r} token may not do this: it needs the role {role!r}"
                                         f"{' or above' if role != 'admin' else ''}")
            return token
        return Depends(check)

    @contextlib.asynccontextmanager
    async def lifespan(_app):
        runner.start()
        try:
            yield
        finally:
            await run_in_threadpool(runner.stop)        # drains the running jobs (SIGTERM)
            registry.close()

    app = FastAPI(title="fmcw-calib", version=__version__, lifespan=lifespan, default_response_class=RecordJSON,
                  description=__doc__.split("\n\n", 1)[1])

    @app.exception_handler(InputError)
    async def refused(_request, exc: InputError):
        status = next(code for kind, code in STATUS_OF_ERROR if isinstance(exc, kind))
        return RecordJSON({"detail": str(exc)}, status_code=status)

    @app.get("/healthz", response_model=Health)
    def healthz():
        with registry.engine.connect() as connection:
            connection.execute(text("SELECT 1"))
        return {"status": "ok", "version": __version__}

    dashboard_html, dashboard_headers = dashboard.page()

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def dashboard_page():
        return HTMLResponse(dashboard_html, headers=dashboard_headers)

    api = APIRouter(prefix=API, dependencies=[require("read")], default_response_class=RecordJSON)

    @api.post("/captures", status_code=201, response_model=CaptureRecord, dependencies=[require("calibrate")],
              responses={200: {"description": "the same bytes were stored already (the same capture)"},
                         409: {"description": "the same bytes are stored for another instrument or reading"},
                         413: {"description": "over the server's --max-upload-mb"},
                         415: {"description": "a body that is not application/octet-stream"},
                         422: {"description": "a capture that does not read, with the reader's message"}},
              openapi_extra={"requestBody": {"required": True, "content": {
                  OCTET_STREAM: {"schema": {"type": "string", "format": "binary"}}}},
                  "parameters": capture_parameters()},
              description="Store a capture file, sent as the body. Query parameters besides `instrument`: the "
                          "command line's mapping options, named as its flags without the dashes "
                          "(`format` is found from npz, HDF5 and MATLAB bytes; CSV and raw need it said).")
    async def upload_capture(request: Request, response: Response, instrument: Annotated[str, Query()]):
        check_instrument(instrument)
        options = ReadingOptions.from_query(request.query_params.multi_items())
        kind = request.headers.get("content-type", OCTET_STREAM).partition(";")[0].strip().lower()
        if kind != OCTET_STREAM:
            raise HTTPException(415, f"send the capture file's bytes as the body, Content-Type {OCTET_STREAM} "
                                     f"(not {kind or 'empty'})")
        declared = request.headers.get("content-length", "")
        if declared.isdigit() and int(declared) > max_bytes:
            raise TooLarge(f"the upload ({int(declared):,} bytes) is over the limit of {max_bytes:,} bytes "
                           "(the server's --max-upload-mb)")
        with store.receive(max_bytes=max_bytes) as upload:
            async for chunk in request.stream():
                upload.write(chunk)
            record, new = await run_in_threadpool(store.add, upload, instrument=instrument, options=options)
        response.status_code = 201 if new else 200
        return record

    @api.get("/captures", response_model=list[CaptureRecord])
    def list_captures(instrument: Annotated[str | None, Query()] = None):
        """The stored captures (of `instrument`, if given), newest first."""
        return store.listed(instrument)

    @api.get("/captures/{capture_id}", response_model=CaptureRecord)
    def get_capture(capture_id: str):
        return store.get(capture_id)

    @api.get("/instruments", response_model=list[InstrumentRecord])
    def list_instruments():
        """Every instrument a capture was uploaded for, with its number of captures."""
        return store.instruments()

    calibrating = [require("calibrate")]

    @api.post("/calibrations", status_code=202, response_model=JobAccepted, dependencies=calibrating)
    def start_calibration(request: CalibrationRequest):
        """Calibrate a stored capture (or several of one instrument jointly): a job; its result is a
        calibration record (`GET /calibrations/{id}`): every key of `calib calibrate --json`."""
        if request.joint:
            if request.capture is not None or not request.captures or len(request.captures) < 2:
                raise InputError("a joint calibration takes 'captures': two or more capture ids (and no 'capture')")
            if len(set(request.captures)) != len(request.captures):
                raise InputError("a joint calibration's captures must differ (one is given twice)")
            rows = [store.row(c) for c in request.captures]
            instruments = sorted({row.instrument for row in rows})
            if len(instruments) > 1:
                raise InputError(f"a joint calibration is of one instrument; these captures are of "
                                 f"{', '.join(instruments)}")
            options = check_calibration_options(request.method, request.options, joint=True)
            payload = {"captures": request.captures, "joint": True, "options": options}
            job = runner.submit("joint", payload, instrument=instruments[0])
        else:
            if request.capture is None or request.captures is not None:
                raise InputError("a calibration takes 'capture': a capture id (several: 'captures' with "
                                 "'joint': true)")
            row = store.row(request.capture)
            options = check_calibration_options(request.method, request.options)
            job = runner.submit("calibration", {"capture": row.id, "options": options}, instrument=row.instrument)
        return {"job": job["id"]}

    @api.get("/calibrations/{calibration_id}")
    def get_calibration(calibration_id: str):
        return history.get_calibration(registry, calibration_id)

    @api.post("/measurements", status_code=202, response_model=JobAccepted, dependencies=calibrating)
    def start_measurement(request: MeasurementRequest):
        """Measure a stored capture with a stored calibration of its instrument (no search): a job; its result
        is a measurement record (`GET /measurements/{id}`)."""
        row = store.row(request.capture)
        with registry.session() as session:
            calibration = found(session, Calibration, request.calibration, "calibration")
        if calibration.instrument != row.instrument:
            raise InputError(f"calibration {calibration.id} is of instrument {calibration.instrument!r}, the capture "
                             f"of {row.instrument!r}: a coefficient belongs to its instrument")
        job = runner.submit("measurement", {"capture": row.id, "calibration": calibration.id},
                            instrument=row.instrument)
        return {"job": job["id"]}

    @api.get("/measurements/{measurement_id}")
    def get_measurement(measurement_id: str):
        return history.get_measurement(registry, measurement_id)

    @api.get("/jobs/{job_id}", response_model=JobRecord)
    def get_job(job_id: str):
        return runner.record(job_id)

    @api.get("/jobs", response_model=list[JobRecord])
    def list_jobs(state: Annotated[str | None, Query()] = None, limit: Annotated[int, Query(ge=1, le=1000)] = 50):
        """The most recent jobs (of `state`, if given), newest first."""
        if state is not None and state not in JOB_STATES:
            raise InputError(f"state must be one of {', '.join(JOB_STATES)}, got {state[:40]!r}")
        return runner.recent(limit, state)

    @api.get("/instruments/{instrument}/calibrations")
    def instrument_calibrations(instrument: str):
        """The instrument's calibrations, newest first."""
        return history.calibrations_of(registry, instrument)

    @api.get("/instruments/{instrument}/drift")
    def instrument_drift(instrument: str):
        """The coefficient of the instrument's successful calibrations over time, with `alert` where one
        differs from the one before by more than 3 combined standard deviations."""
        return history.drift(registry, instrument)

    admin = [require("admin")]

    @api.get("/tokens", response_model=list[TokenRecord], dependencies=admin)
    def list_tokens():
        return tokens.listed(registry)

    @api.post("/tokens", status_code=201, response_model=NewToken, dependencies=admin)
    def create_token(request: TokenRequest):
        """A new token: the answer holds it, once (only its salted hash is kept)."""
        token, record = tokens.create(registry, request.name, request.role)
        return dict(record, token=token)

    @api.delete("/tokens/{token_id}", response_model=TokenRecord, dependencies=admin)
    def revoke_token(token_id: str):
        return tokens.revoke(registry, token_id)

    app.include_router(api)
    return app


__all__ = ["capture_parameters", "create_app"]
