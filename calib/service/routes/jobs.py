"""``/jobs``: the state of the calibrations and measurements started (``read``)."""

from typing import Annotated

from fastapi import APIRouter, Depends, Query, Request, Response

from calib.core.errors import InputError

from ..deps import Caller, RunnerDep, require_role
from ..pages import Page, linked, page_of
from ..registry import JOB_STATES
from ..schemas import AUTH_ERRORS, JobRecord, RecordId, errors

router = APIRouter(tags=["jobs"], dependencies=[require_role("read")], responses=AUTH_ERRORS)


@router.get("/jobs/{job_id}", response_model=JobRecord, responses=errors({404: "no such job"}))
def get_job(job_id: RecordId, runner: RunnerDep) -> dict:
    return runner.record(job_id)


@router.delete("/jobs/{job_id}", response_model=JobRecord, dependencies=[require_role("calibrate")],
               responses=errors({404: "no such job", 403: "another token's job (an admin may cancel any)",
                                 409: "a job that has ended"}))
def cancel_job(job_id: RecordId, runner: RunnerDep, token: Caller) -> dict:
    """Cancel a queued or running job: a queued one never runs; a running one stops at its next stage, and its
    result is never written. Its record, `cancelled`."""
    return runner.cancel(job_id, token)


@router.get("/jobs", response_model=list[JobRecord],
            responses=errors({422: "an unknown state, a limit out of 1 to 1000, or a malformed cursor"}))
def list_jobs(runner: RunnerDep, request: Request, response: Response, page: Annotated[Page, Depends(page_of)],
              state: Annotated[str | None, Query(json_schema_extra={"enum": list(JOB_STATES)})] = None,
              ) -> list[dict]:
    """The most recent jobs (of `state`, if given), newest first; `limit` at a time (more: the `Link` header's
    next page)."""
    if state is not None and state not in JOB_STATES:
        raise InputError(f"state must be one of {', '.join(JOB_STATES)}, got {state[:40]!r}")
    records, cursor = runner.page(page, state)
    linked(request, response, page, cursor)
    return records


__all__ = ["router"]
