"""The last stage: the distance of a target with a known coefficient, no search.

Used for every target but the one a calibration searched on, and for every
target of a capture measured with a stored calibration
(:meth:`calib.Calibration.apply`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Protocol

import numpy as np

from calib.core.budget import Contribution, combined
from calib.core.physics import tied_coefficient2

from .objective import Objective
from .uncertainty import PROCESSING_FLOOR, fisher_uncertainty, floor_share

if TYPE_CHECKING:
    from .objective import Evaluation
    from .peaks import PeakFit
    from .preparation import Prepared, Target


class _Calibrated(Protocol):
    """What a distance reads of a calibration: a :class:`calib.CalibrationResult` or a :class:`calib.Calibration`
    (also ``open_covariance``, where it has one)."""

    @property
    def order(self) -> int: ...
    @property
    def coefficient(self) -> float: ...
    @property
    def coefficient2(self) -> float: ...
    def coefficient_covariance_matrix(self) -> np.ndarray: ...


def measure_target(prepared: Prepared, target: Target, calibrated: _Calibrated, *,
                   budget_rows: list[Contribution] | None = None) -> dict[str, float]:
    """Distance of ``target`` (a :class:`calib.pipeline.preparation.Target` of ``prepared``) with the coefficient(s)
    ``calibrated`` found (a :class:`calib.CalibrationResult` or a :class:`calib.Calibration`).

    Its uncertainty: its own noise at known coefficients, plus the calibrated
    coefficients' covariance carried through this target's own slopes of
    distance against them (both from its Fisher covariance, of the
    calibration's order), and the systematic part
    (:func:`systematic_contributions`), each a row of its GUM budget (appended to ``budget_rows`` where given).
    A one-coefficient
    calibration whose order the data chose carries its ``open_covariance`` (of ``(k, k2)`` in the
    two-coefficient model) through the two-coefficient slopes: a ``beta3`` its test missed biases a target
    at another range than the calibrating one's (``benchmarks/bench_order.py --measure``; its figures are
    in docs/benchmarks.md).

    Returns
    -------
    dict
        ``range_m`` (on the reference-resampled axis), ``distance_m``,
        ``distance_std_m``, ``fwhm_m``, ``amplitude``, ``uncompensated_distance_m``.
    """
    open_covariance = getattr(calibrated, "open_covariance", None)
    if calibrated.order == 1 and open_covariance is not None:     # the data chose one: carried as two
        e, conditional, slope = distance_at(prepared, target, calibrated, order=2)
        carried = slope @ np.asarray(open_covariance, dtype=float) @ slope
    else:
        e, conditional, slope = distance_at(prepared, target, calibrated)
        carried = slope @ calibrated.coefficient_covariance_matrix() @ slope
    scale = prepared.distance_scale(calibrated.coefficient)
    share = floor_share(prepared.noise_model(target), e.distance_m, e.amplitude, calibrated.order) \
        if e.amplitude > 0 else 0.0
    noise = math.sqrt(max(conditional, 0.0))
    rows = [Contribution("white noise at the calibrated coefficients (Fisher information)",
                         noise * math.sqrt(1.0 - share), kind="A"),
            Contribution(PROCESSING_FLOOR, noise * math.sqrt(share)),
            Contribution("the calibration's coefficients (their covariance)", math.sqrt(max(carried, 0.0))),
            *systematic_contributions(prepared, calibrated.coefficient, e.distance_m, target.fit)]
    rows = [Contribution(r.name, r.standard_uncertainty, r.unit, r.sensitivity * scale, r.kind, r.dof) for r in rows]
    if budget_rows is not None:
        budget_rows.extend(rows)
    return target_record(prepared, target.fit, distance_m=e.distance_m * scale, distance_std_m=combined(rows),
                         fwhm_m=e.fwhm_m, amplitude=e.amplitude)


def systematic_contributions(prepared: Prepared, coefficient: float, distance_m: float,
                             fit: PeakFit | None = None) -> list[Contribution]:
    """The rows of a distance's budget that are the capture's and the instrument's, not the noise's
    (:mod:`calib.core.budget`): ``tau_ref``'s uncertainty (``c = d / tau_ref``), the end-face clock's scale
    beyond its polynomial, where the sweep's count of half cycles begins (at ``coefficient``), the window's
    leakage of the other peaks and the clock's bridged fades (of the target ``fit``; the primary's without)."""
    tau_ref = prepared.resampled.tau_ref_s
    return [Contribution("reference delay tau_ref (--reference-delay-std)",
                         prepared.reference_delay_std_relative * tau_ref, "s", distance_m / tau_ref),
            Contribution("end-face clock's scale beyond its polynomial",
                         prepared.clock_scale_relative() * abs(distance_m)),
            Contribution("where the sweep's count of half cycles begins",
                         prepared.start_relative(coefficient) * abs(distance_m)),
            Contribution("window leakage of the other peaks (bound / sqrt 3)", prepared.leakage_m(fit)),
            Contribution("bridged fades of the reference", prepared.bridge_m(fit))]


def distance_at(prepared: Prepared, target: Target, calibrated: _Calibrated,
                order: int | None = None) -> tuple[Evaluation, float, np.ndarray]:
    """The objective's evaluation of ``target`` at the coefficient(s) ``calibrated`` holds, the variance of its
    distance given them, and the slope of its distance against them (from its Fisher covariance, of the
    calibration's order, or ``order``: ``(k, [k2], R)``; a one-coefficient calibration's ``k2`` is ``2 k**2``)."""
    order = order or calibrated.order
    k2 = calibrated.coefficient2 if calibrated.order == 2 else tied_coefficient2(calibrated.coefficient)
    e = Objective(prepared.air_problem(target.separated)).evaluate(calibrated.coefficient, k2)
    own = fisher_uncertainty(prepared.noise_model(target), e.distance_m, e.amplitude, order=order).covariance
    coefficients, distance = slice(0, order), order
    slope = np.linalg.solve(own[coefficients, coefficients], own[coefficients, distance])
    conditional = own[distance, distance] - slope @ own[coefficients, distance]
    return e, float(conditional), slope


def target_record(prepared: Prepared, fit: PeakFit, *, distance_m: float, distance_std_m: float, fwhm_m: float,
                  amplitude: float) -> dict[str, float]:
    """One entry of a result's ``targets``: the target's peak ``fit`` and what was measured of it."""
    return {"range_m": fit.range_m, "distance_m": distance_m, "distance_std_m": distance_std_m, "fwhm_m": fwhm_m,
            "amplitude": amplitude, "uncompensated_distance_m": fit.range_m - prepared.fiber.range_m}
