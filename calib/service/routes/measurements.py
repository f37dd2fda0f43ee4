"""``/measurements``: measure a stored capture with a stored calibration, a job (``calibrate``); read its record
(``read``)."""

from fastapi import APIRouter, Request, Response

from calib.core.errors import InputError

from .. import history
from ..deps import Caller, IdempotencyKey, RegistryDep, RunnerDep, StoreDep, require_role
from ..registry import Calibration, found
from ..schemas import AUTH_ERRORS, JobAccepted, MeasurementRecord, MeasurementRequest, RecordId, errors

router = APIRouter(tags=["measurements"], dependencies=[require_role("read")], responses=AUTH_ERRORS)


@router.post("/measurements", status_code=202, response_model=JobAccepted,
             dependencies=[require_role("calibrate")],
             responses={**errors({404: "no such capture or calibration"}),
                        **errors({422: "a malformed capture id, or a calibration of another instrument",
                                  429: "the token's queue of jobs is full (Retry-After says when to try again)"})})
def start_measurement(request: MeasurementRequest, store: StoreDep, runner: RunnerDep,
                      registry: RegistryDep, token: Caller, response: Response, http: Request,
                      idempotency_key: IdempotencyKey = None) -> dict:
    """Measure a stored capture with a stored calibration of its instrument (no search): a job; its result
    is a measurement record (`GET /measurements/{id}`)."""
    row = store.row(request.capture)
    with registry.session() as session:
        calibration = found(session, Calibration, request.calibration, "calibration")
    if calibration.instrument != row.instrument:
        raise InputError(f"calibration {calibration.id} is of instrument {calibration.instrument!r}, the capture "
                         f"of {row.instrument!r}: a coefficient belongs to its instrument")
    job = runner.submit("measurement", {"capture": row.id, "calibration": calibration.id},
                        instrument=row.instrument, owner=token.id,
                        key=idempotency_key)
    response.headers["Location"] = f"{http.app.root_path}/api/v1/jobs/{job['id']}"
    return {"job": job["id"]}


@router.get("/measurements/{measurement_id}", response_model=None,
            responses={200: {"model": MeasurementRecord, "description": "the measurement record"},
                       **errors({404: "no such measurement"})})
def get_measurement(measurement_id: RecordId, registry: RegistryDep) -> dict:
    return history.get_measurement(registry, measurement_id)


__all__ = ["router"]
