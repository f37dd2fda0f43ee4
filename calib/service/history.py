"""What the service keeps of an instrument: its calibrations and measurements, newest first, and its drift.

A calibration's record is every key of ``calib calibrate --json`` for its capture (the same function made
it: :func:`calib.calibration.batches.run_one`), plus ``id``, ``instrument``, ``capture`` (the capture's id; ``None``
for a joint calibration, whose record lists its captures) and ``created_at``; a successful one also holds
``calibration_record``, what ``calib calibrate --save`` writes, which measurements apply.

Drift: the instrument's successful calibrations in time order, each with the change from the one before
in combined standard deviations, ``|k_i - k_(i-1)| / sqrt(s_i**2 + s_(i-1)**2)``, and ``alert`` where
that exceeds :data:`ALERT_SIGMA`.
"""

from __future__ import annotations

import json
import math
from typing import Any

from sqlalchemy import select

from calib.core.errors import NotFound

from .pages import Page, after_newest_first, cut
from .registry import Calibration, Instrument, Measurement, Registry, check_instrument, found, iso

ALERT_SIGMA = 3.0


def calibration_record(row: Calibration) -> dict:
    return {**json.loads(row.record), "id": row.id, "instrument": row.instrument, "capture": row.capture,
            "created_at": iso(row.created_at)}


def measurement_record(row: Measurement) -> dict:
    return {**json.loads(row.record), "id": row.id, "instrument": row.instrument, "capture": row.capture,
            "calibration": row.calibration, "created_at": iso(row.created_at)}


def get_calibration(registry: Registry, calibration_id: str) -> dict:
    """A calibration's record; :class:`NotFound` if there is no such calibration."""
    with registry.session() as session:
        return calibration_record(found(session, Calibration, calibration_id, "calibration"))


def get_measurement(registry: Registry, measurement_id: str) -> dict:
    """A measurement's record; :class:`NotFound` if there is no such measurement."""
    with registry.session() as session:
        return measurement_record(found(session, Measurement, measurement_id, "measurement"))


def calibrations_of(registry: Registry, instrument: str, *, newest_first: bool = True) -> list[dict]:
    """Every calibration of ``instrument`` (refused if it is not registered)."""
    check_instrument(instrument)
    order = (Calibration.created_at.desc(), Calibration.id.desc()) if newest_first else (Calibration.created_at,
                                                                                        Calibration.id)
    with registry.session() as session:
        if session.get(Instrument, instrument) is None:
            raise NotFound(f"no instrument {instrument!r}")
        rows = session.scalars(select(Calibration).where(Calibration.instrument == instrument).order_by(*order))
        return [calibration_record(row) for row in rows]


def calibrations_page(registry: Registry, instrument: str, page: Page) -> tuple[list[dict], str | None]:
    """A page of the calibrations of ``instrument``, newest first, and the cursor after it."""
    check_instrument(instrument)
    with registry.session() as session:
        if session.get(Instrument, instrument) is None:
            raise NotFound(f"no instrument {instrument!r}")
        query = select(Calibration).where(Calibration.instrument == instrument)
        rows = list(session.scalars(after_newest_first(query, Calibration.created_at, Calibration.id, page)))
    kept, cursor = cut(rows, page, lambda row: (row.created_at, row.id))
    return [calibration_record(row) for row in kept], cursor


def drift(registry: Registry, instrument: str) -> dict:
    """The coefficient of ``instrument``'s successful calibrations over time, with their stds and alerts."""
    series, previous = [], None
    for record in calibrations_of(registry, instrument, newest_first=False):
        if not record.get("success") or not _finite(record.get("coefficient"), record.get("coefficient_std")):
            continue
        point: dict[str, Any] = {key: record.get(key) for key in (
            "id", "created_at", "capture", "coefficient", "coefficient_std", "coefficient_std_stat", "coefficient2",
            "coefficient2_std", "order", "distance_m", "distance_std_m", "status")}
        point["change_sigma"], point["alert"] = None, False
        if previous is not None:
            change = abs(record["coefficient"] - previous["coefficient"])
            combined = math.hypot(*(comparison_std(r, record, previous) for r in (record, previous)))
            point["change_sigma"] = change / combined if combined > 0 else math.inf
            point["alert"] = bool(point["change_sigma"] > ALERT_SIGMA)
        series.append(point)
        previous = record
    return {"instrument": instrument, "alert_sigma": ALERT_SIGMA, "series": series,
            "alerts": sum(p["alert"] for p in series)}


def comparison_std(record: dict, one: dict, other: dict) -> float:
    """The std of ``record``'s coefficient in a comparison of ``one`` with ``other``: its model's own
    (``coefficient_std_stat``) when both chose the same order, for the same fibre's ``beta3`` moves both alike
    (:meth:`calib.calibration.order.OrderTest.coefficient_spread`); the whole std otherwise, or for records made before
    the stat part was kept."""
    same = one.get("order") == other.get("order") and all(
        _finite(r.get("coefficient_std_stat")) and r["coefficient_std_stat"] > 0 for r in (one, other))
    return record["coefficient_std_stat"] if same else record["coefficient_std"]


def _finite(*values: object) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


__all__ = ["ALERT_SIGMA", "calibrations_of", "comparison_std", "drift", "get_calibration", "get_measurement"]
