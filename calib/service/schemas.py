"""The service's requests and answers as pydantic models: what ``/openapi.json`` says each route takes and gives.

Routes whose answer is a model's (``response_model``) are filtered to it; the calibration, measurement and drift
records are answered as the history keeps them and only documented here (``responses={200: {"model": ...}}``), so
their models name the main keys and allow the rest (``extra="allow"``). Every refusal is :class:`ErrorDetail`,
FastAPI's own validation of a route's parameters and body included (:func:`calib.service.app.invalid`).
"""

from collections.abc import Mapping
from typing import Annotated, Any

from fastapi import Path, Query
from pydantic import BaseModel, ConfigDict, Field

INSTRUMENT_PATTERN = r"^(?!.*\.\.)[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"
"""An instrument id in the schema (:func:`calib.service.registry.check_instrument` is the check)."""
RECORD_PATTERN = r"^[0-9a-f]{16}$"
CAPTURE_PATTERN = r"^[0-9a-f]{64}$"

InstrumentQuery = Annotated[str, Query(json_schema_extra={"pattern": INSTRUMENT_PATTERN},
                                       description="an instrument id: 1 to 64 letters, digits, '.', '_', '-'")]
InstrumentPath = Annotated[str, Path(json_schema_extra={"pattern": INSTRUMENT_PATTERN},
                                     description="an instrument id")]
RecordId = Annotated[str, Path(json_schema_extra={"pattern": RECORD_PATTERN}, description="16 hex digits")]
CaptureId = Annotated[str, Path(json_schema_extra={"pattern": CAPTURE_PATTERN},
                                description="the capture's sha256, 64 hex digits")]


class ErrorDetail(BaseModel):
    """A refusal: the library's (or the route's) one-line message."""

    detail: str


class CaptureRecord(BaseModel):
    """A stored capture: its id (the sha256 of its bytes), instrument, size, what was read from it and how."""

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
    """An instrument a capture was uploaded for, with its number of captures."""

    id: str
    created_at: str
    captures: int


class TokenRecord(BaseModel):
    """An API token as listed: never its secret."""

    id: str
    name: str
    role: str
    created_at: str
    revoked_at: str | None


class NewToken(TokenRecord):
    """A token just made: the record, and the token itself, shown in this answer only."""

    token: str
    """The token itself, ``<id>.<secret>``: shown in this answer only."""


class TokenRequest(BaseModel):
    """A token to make: who holds it and its role (read, calibrate or admin)."""

    name: str
    role: str


class Health(BaseModel):
    """The server and its registry answer, and the tool's version (``/readyz``: this server's instance id too)."""

    status: str
    version: str
    instance: str | None = Field(None, description="the name this server's leases carry (/readyz)")


class CalibrationRequest(BaseModel):
    """One capture (``capture``), or several of one instrument calibrated jointly (``captures``, ``joint``)."""

    capture: str | None = None
    captures: list[str] | None = None
    joint: bool = False
    method: str = "sweep"
    options: dict = {}


class MeasurementRequest(BaseModel):
    """A stored capture to measure with a stored calibration of its instrument."""

    capture: str
    calibration: str


class JobAccepted(BaseModel):
    """The job a request started: its id, to poll at GET /jobs/{id}."""

    job: str


class JobRecord(BaseModel):
    """A job: its kind, state (queued, running, succeeded, failed, cancelled), progress, result id or error,
    runs."""

    id: str = Field(pattern=r"^[0-9a-f]{16}$")
    kind: str
    state: str = Field(json_schema_extra={"enum": ["queued", "running", "succeeded", "failed", "cancelled"]})
    progress: float = Field(ge=0, le=1, description="the share done: the stages a worker has passed "
                                                    "(loading, the reference phase, the search)")
    result: str | None
    error: str | None
    attempts: int = Field(description="runs started")
    interruptions: int = Field(0, description="runs lost to a server's death or stop (never held against it)")
    failures: int = Field(0, description="runs whose worker process died (3 fail the job)")
    instrument: str | None
    created_at: str
    updated_at: str


class ResultRecord(BaseModel):
    """The keys a calibration's and a measurement's records share: the result's (``calib calibrate --json``),
    ``None`` where a value is not finite or does not apply, and the registry's (``id``, ``instrument``,
    ``capture``, ``created_at``). Keys not named here are kept as they are."""

    model_config = ConfigDict(extra="allow")

    id: str
    instrument: str
    capture: str | None = Field(description="the capture's id (`None` for a joint calibration: see `captures`)")
    created_at: str
    success: bool
    status: str = Field(description="converged, or why not (edge, chain_short, ...)")
    message: str
    method: str | None = None
    order: int | None = Field(None, description="coefficients in the model: 1 (k) or 2 (k, k2)")
    coefficient: float | None = Field(None, description="k, the dispersion coefficient")
    coefficient_std: float | None = None
    coefficient_std_stat: float | None = Field(None, description="the model's own part of the std")
    coefficient_std_sys: float | None = None
    coefficient2: float | None = None
    coefficient2_std: float | None = None
    distance_m: float | None = Field(None, description="the target's distance (m), compensated")
    distance_std_m: float | None = None
    distance_std_stat_m: float | None = None
    distance_std_sys_m: float | None = None
    uncompensated_distance_m: float | None = None
    fwhm_m: float | None = None
    uncompensated_fwhm_m: float | None = None
    reference_fwhm_m: float | None = None
    fiber_range_m: float | None = None
    criterion: str | None = None
    clock: str | None = None
    nfev: int | None = None
    elapsed_s: float | None = None
    targets: list[dict[str, Any]] | None = None


class CalibrationRecord(ResultRecord):
    """A calibration (``GET /calibrations/{id}``): every key of ``calib calibrate --json`` for its capture, or of
    a joint calibration (``captures``, ``single``) over several."""

    captures: list[dict[str, Any]] | None = Field(None, description="a joint calibration's captures, a record each")
    calibration_record: dict[str, Any] | None = Field(
        None, description="what `calib calibrate --save` writes (a successful calibration): what measurements apply")


class MeasurementRecord(ResultRecord):
    """A measurement (``GET /measurements/{id}``): every key of ``calib measure --json``, and the calibration
    it applied (``calibration``, its id)."""

    calibration: str


class DriftPoint(BaseModel):
    """One successful calibration in the drift series, and its change from the one before."""

    model_config = ConfigDict(extra="allow")

    id: str
    created_at: str
    capture: str | None
    coefficient: float
    coefficient_std: float
    coefficient_std_stat: float | None = None
    coefficient2: float | None = None
    coefficient2_std: float | None = None
    order: int | None = None
    distance_m: float | None = None
    distance_std_m: float | None = None
    status: str | None = None
    change_sigma: float | None = Field(description="|k_i - k_(i-1)| in combined stds: `None` for the first, and "
                                                   "where the stds are both 0 (infinite; `alert` is then true)")
    alert: bool = Field(description="whether change_sigma exceeds alert_sigma")


class Drift(BaseModel):
    """An instrument's coefficient over time: its successful calibrations, oldest first."""

    instrument: str
    alert_sigma: float
    series: list[DriftPoint]
    alerts: int


def errors(descriptions: Mapping[int, str], model: type[BaseModel] = ErrorDetail) -> dict[int | str, dict[str, Any]]:
    """OpenAPI's ``responses`` of refusals: each status code with its description and the answer's model."""
    return {code: {"model": model, "description": text} for code, text in descriptions.items()}


AUTH_ERRORS = {
    401: {"model": ErrorDetail, "description": "no bearer token, or an unknown or revoked one",
          "headers": {"WWW-Authenticate": {"description": "`Bearer`", "schema": {"type": "string"}}}},
    **errors({403: "the token's role is below the route's (read < calibrate < admin)",
              422: "a request that does not fit the route: a parameter or a body field missing or of the wrong "
                   "type (where the route says more, its own description)"}),
}
"""The refusals of every route under ``/api/v1`` (a shared ``responses`` of their routers)."""


__all__ = ["AUTH_ERRORS", "CalibrationRecord", "CalibrationRequest", "CaptureRecord", "Drift", "DriftPoint",
           "ErrorDetail", "Health", "InstrumentRecord", "JobAccepted", "JobRecord",
           "MeasurementRecord", "MeasurementRequest", "NewToken", "ResultRecord", "TokenRecord", "TokenRequest",
           "errors"]
