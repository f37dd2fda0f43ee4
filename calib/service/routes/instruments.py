"""``/instruments``: the instruments captures were uploaded for, each one's calibrations and its drift (``read``)."""

from fastapi import APIRouter

from .. import history
from ..deps import RegistryDep, StoreDep, require_role
from ..schemas import AUTH_ERRORS, CalibrationRecord, Drift, InstrumentRecord, errors

router = APIRouter(tags=["instruments"], dependencies=[require_role("read")], responses=AUTH_ERRORS)

UNKNOWN = errors({404: "no such instrument", 422: "a malformed instrument id"})


@router.get("/instruments", response_model=list[InstrumentRecord])
def list_instruments(store: StoreDep) -> list[dict]:
    """Every instrument a capture was uploaded for, with its number of captures."""
    return store.instruments()


@router.get("/instruments/{instrument}/calibrations", response_model=None,
            responses={200: {"model": list[CalibrationRecord], "description": "the calibration records"}, **UNKNOWN})
def instrument_calibrations(instrument: str, registry: RegistryDep) -> list[dict]:
    """The instrument's calibrations, newest first."""
    return history.calibrations_of(registry, instrument)


@router.get("/instruments/{instrument}/drift", response_model=None,
            responses={200: {"model": Drift, "description": "the drift series"}, **UNKNOWN})
def instrument_drift(instrument: str, registry: RegistryDep) -> dict:
    """The coefficient of the instrument's successful calibrations over time, with `alert` where one
    differs from the one before by more than 3 combined standard deviations."""
    return history.drift(registry, instrument)


__all__ = ["router"]
