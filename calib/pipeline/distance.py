"""The last stage: the distance of a target with a known coefficient, no search.

Used for every target but the one a calibration searched on, and for every
target of a capture measured with a stored calibration
(:meth:`calib.Calibration.apply`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Protocol

import numpy as np

from calib.core.physics import tied_coefficient2

from .objective import Objective
from .uncertainty import fisher_uncertainty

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


def measure_target(prepared: Prepared, target: Target, calibrated: _Calibrated) -> dict[str, float]:
    """Distance of ``target`` (a :class:`calib.pipeline.preparation.Target` of ``prepared``) with the coefficient(s)
    ``calibrated`` found (a :class:`calib.CalibrationResult` or a :class:`calib.Calibration`).

    Its uncertainty: its own noise at known coefficients, plus the calibrated
    coefficients' covariance carried through this target's own slopes of
    distance against them (both from its Fisher covariance, of the
    calibration's order), and the systematic part
    (:meth:`calib.pipeline.preparation.Prepared.systematic_relative`). A one-coefficient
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
    std = math.sqrt(max(conditional, 0.0) + max(carried, 0.0))
    std = math.hypot(std, prepared.systematic_relative(calibrated.coefficient) * e.distance_m,
                     prepared.leakage_m(target.fit), prepared.bridge_m(target.fit))
    scale = prepared.distance_scale(calibrated.coefficient)
    return target_record(prepared, target.fit, distance_m=e.distance_m * scale, distance_std_m=std * scale,
                         fwhm_m=e.fwhm_m, amplitude=e.amplitude)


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
