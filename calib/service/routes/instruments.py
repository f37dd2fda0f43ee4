"""``/instruments``: the instruments captures were uploaded for, each one's calibrations and its drift (``read``)."""

from typing import Annotated

from fastapi import APIRouter, Depends, Request, Response

from .. import history
from ..deps import RegistryDep, StoreDep, require_role
from ..pages import Page, linked, page_of
from ..schemas import AUTH_ERRORS, CalibrationRecord, Drift, InstrumentPath, InstrumentRecord, errors

router = APIRouter(tags=["instruments"], dependencies=[require_role("read")], responses=AUTH_ERRORS)

UNKNOWN = errors({404: "no such instrument", 422: "a malformed instrument id"})


@router.get("/instruments", response_model=list[InstrumentRecord], responses=errors({422: "a malformed cursor"}))
def list_instruments(store: StoreDep, request: Request, response: Response,
                     page: Annotated[Page, Depends(page_of)]) -> list[dict]:
    """Every instrument a capture was uploaded for, with its number of captures, in the order of their ids;
    `limit` at a time (more: the `Link` header's next page)."""
    records, cursor = store.instruments(page)
    linked(request, response, page, cursor)
    return records


@router.get("/instruments/{instrument}/calibrations", response_model=None,
            responses={200: {"model": list[CalibrationRecord], "description": "the calibration records"}, **UNKNOWN})
def instrument_calibrations(instrument: InstrumentPath, registry: RegistryDep, request: Request, response: Response,
                            page: Annotated[Page, Depends(page_of)]) -> list[dict]:
    """The instrument's calibrations, newest first; `limit` at a time (more: the `Link` header's next page)."""
    records, cursor = history.calibrations_page(registry, instrument, page)
    linked(request, response, page, cursor)
    return records


@router.get("/instruments/{instrument}/drift", response_model=None,
            responses={200: {"model": Drift, "description": "the drift series"}, **UNKNOWN})
def instrument_drift(instrument: InstrumentPath, registry: RegistryDep) -> dict:
    """The coefficient of the instrument's successful calibrations over time, with `alert` where one
    differs from the one before by more than 3 combined standard deviations."""
    return history.drift(registry, instrument)


__all__ = ["router"]
