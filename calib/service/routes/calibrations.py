"""``/calibrations``: start a calibration of stored captures, a job (``calibrate``); read its record (``read``)."""

from fastapi import APIRouter, Request, Response

from calib.core.errors import InputError

from .. import history
from ..deps import Caller, IdempotencyKey, RegistryDep, RunnerDep, StoreDep, require_role
from ..jobs import check_calibration_options
from ..schemas import AUTH_ERRORS, CalibrationRecord, CalibrationRequest, JobAccepted, RecordId, errors

router = APIRouter(tags=["calibrations"], dependencies=[require_role("read")], responses=AUTH_ERRORS)


@router.post("/calibrations", status_code=202, response_model=JobAccepted,
             dependencies=[require_role("calibrate")],
             responses={**errors({404: "no such capture"}),
                        **errors({422: "a request calibrate refuses (a method or option it does not take, a joint "
                                       "calibration of one capture or of several instruments)",
                                  429: "the token's queue of jobs is full (Retry-After says when to try again)"})})
def start_calibration(request: CalibrationRequest, store: StoreDep, runner: RunnerDep, token: Caller,
                      response: Response, http: Request,
                      idempotency_key: IdempotencyKey = None) -> dict:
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
        job = runner.submit("joint", payload, instrument=instruments[0], owner=token.id,
                        key=idempotency_key)
    else:
        if request.capture is None or request.captures is not None:
            raise InputError("a calibration takes 'capture': a capture id (several: 'captures' with "
                             "'joint': true)")
        row = store.row(request.capture)
        options = check_calibration_options(request.method, request.options)
        job = runner.submit("calibration", {"capture": row.id, "options": options}, instrument=row.instrument,
                            owner=token.id,
                        key=idempotency_key)
    response.headers["Location"] = f"{http.app.root_path}/api/v1/jobs/{job['id']}"
    return {"job": job["id"]}


@router.get("/calibrations/{calibration_id}", response_model=None,
            responses={200: {"model": CalibrationRecord, "description": "the calibration record"},
                       **errors({404: "no such calibration"})})
def get_calibration(calibration_id: RecordId, registry: RegistryDep) -> dict:
    return history.get_calibration(registry, calibration_id)


__all__ = ["router"]
