"""The calibration of one capture: the search on a prepared capture, and its report.

:func:`calibrate` prepares a capture (:func:`calib.pipeline.preparation.prepare`) and calls
:func:`calibrate_prepared`: the order from the data (:mod:`calib.calibration.order`), the estimator's search
on the shared objective, then the report: the coefficient, the compensated distance and FWHM beside the
uncompensated ones, with their uncertainty and the statuses that say where a result is not to be trusted.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from calib.core.budget import Contribution, budget, with_contribution
from calib.core.capture import Capture
from calib.core.errors import InputError
from calib.core.physics import default_bounds, tied_coefficient2
from calib.core.result import CalibrationResult, Status
from calib.pipeline.distance import measure_target, systematic_contributions, target_record
from calib.pipeline.fit import departure_std, describe, fit_test, material
from calib.pipeline.objective import Objective
from calib.pipeline.preparation import Prepared, clock_doubt, prepare
from calib.pipeline.reference import ClockPhase
from calib.pipeline.uncertainty import PROCESSING_FLOOR, fisher_uncertainty, floor_share

from .order import OrderTest, choose_order, delta_of, within_fibre
from .settings import Bounds, SearchSettings, Settings, check_bounds

if TYPE_CHECKING:
    from estimators import Estimator

BOOTSTRAP_REPLICATES = 24
"""Noise replicates of an uncertainty without a closed form (``criterion="fwhm"``): the std to ~15 %."""


BOOTSTRAP_REACH_RESOLUTIONS = 8.0
"""Half width (coefficient resolutions) of a replicate's one-coefficient search around the data's optimum."""


def calibrate(capture: Capture, method: str | Estimator = "sweep", *, settings: Settings | None = None,
              reference_clock: ClockPhase | None = None, **options: Any) -> CalibrationResult:
    """Find the modulation coefficient of a capture and the compensated target distance.

    Parameters
    ----------
    capture : Capture
    method : str or Estimator
        Search strategy: a name of :data:`estimators.METHODS` (``"sweep"``, the default, is a dense grid
        polished by NLopt: COBYLA, BOBYQA for two coefficients, the most accurate available), or an estimator
        object holding its own settings (``estimators.NLopt("LN_COBYLA")``).
    settings : Settings, optional
        Everything below, built and checked already (:meth:`Settings.build`); then give neither ``method`` nor
        ``options``.
    reference_clock : ClockPhase, optional
        The reference phase, when already taken (:func:`calib.pipeline.sweeps.find_sweeps`).
    **options
        By name: the search's ``bounds`` (per coefficient; default :func:`calib.core.physics.default_bounds`),
        ``order`` (1 or 2; default from the data, :func:`calib.calibration.order.choose_order`) and
        ``criterion`` (``"amplitude"``, the paper's peak criterion, or ``"fwhm"``); the preparation's
        (:class:`calib.pipeline.preparation.PrepareSettings`: ``window``, ``clock``, ``density``,
        ``fiber_range_m``, ``target_range_m``, ``half_width_bins``, ``reference_delay_std_s``, ``step``); and the
        strategy's own (e.g. ``points=5, finish="none"`` for the paper's sweep).

    Returns
    -------
    CalibrationResult
    """
    settings = given_settings(settings, method, options, lambda: Settings.build(method, record=False, **options))
    wavelength = settings.wavelength_of(capture)       # refused now, not after the search, where it is missing
    start = time.perf_counter()
    prepared = prepare(capture, settings.prepare, reference_clock=reference_clock)
    result = calibrate_prepared(prepared, settings=settings.search)
    if settings.prepare.channel_skew_std_s > 0 and math.isfinite(result.distance_m):
        result = with_skew(result, capture, settings, reference_clock)
    result = with_motion(result, prepared, wavelength, settings.target_velocity_m_per_s,
                         settings.target_velocity_std_m_per_s)
    return result.replace(elapsed_s=time.perf_counter() - start)


def with_skew(result: CalibrationResult, capture: Capture, settings: Settings,
              reference_clock: ClockPhase | None = None) -> CalibrationResult:
    """``result`` with the channels' skew tolerance ``u(s)`` (``channel_skew_std_s``) in its systematic part and
    budget. The sensitivity ``c = d distance / d s`` is measured, not modelled: the capture calibrated again
    with the skew taken out ``u(s)`` further (a skew is a chirp ``s mu'/mu`` on the measurement, which the
    coefficient absorbs in part: on the test bench's accelerating sweep a tenth of a microsecond moves the
    distance ~1 nm on the end-face clock and ~100 nm on the synthetic one, whose end face carries it too).
    The response is linear in ``s`` over microseconds, so one step of ``u(s)`` reads it."""
    u = settings.prepare.channel_skew_std_s
    shifted = settings.with_prepare(channel_skew_s=settings.prepare.channel_skew_s + u,
                                    channel_skew_std_s=0.0)
    twin = calibrate_prepared(prepare(capture, shifted.prepare, reference_clock=reference_clock),
                              settings=settings.search)
    # the twin's distance is what is read: its status may differ (a forced clock's test on a skewed capture)
    sensitivity = (twin.distance_m - result.distance_m) / u
    if not math.isfinite(sensitivity):
        return result.with_status(Status.FAILED, f"the skew tolerance's sensitivity could not be measured: the "
                                                 f"capture with the skew moved by {u:g} s gave no distance "
                                                 f"({twin.message})")
    row = Contribution("channel skew tolerance (--channel-skew-std)", u, "s", sensitivity, "B")
    systematic = math.hypot(result.distance_std_sys_m, row.u_m)
    total = math.hypot(result.distance_std_stat_m, systematic)
    return result.replace(distance_std_sys_m=systematic, distance_std_m=total,
                          uncertainty_budget=with_contribution(result.uncertainty_budget, row),
                          intervals=_rescaled(result.intervals, "distance_m", result.distance_m,
                                              result.distance_std_m, result.distance_m, total))


def motion_sensitivity(speeds: np.ndarray, wavelength_m: float | None,
                       offsets: np.ndarray | None = None) -> dict[str, Any]:
    """What a record whose sweeps all run one way (a sawtooth) says of a moving target: ``v`` is not separable
    from the distance, which it moves by ``nu / mu`` times itself (seconds, :func:`motion_fit`): the Doppler
    shift and the range are one term there. With ``wavelength_m`` the sensitivity in seconds, else per Hz of
    Doppler shift (``c / (2 mu)`` m/Hz)."""
    from calib.core.physics import C_M_PER_S

    if not np.all(np.isfinite(speeds)) or not speeds.size:
        return {}
    speed = float(np.mean(speeds))
    out: dict[str, Any] = {"separable": False, "sweep_speed_hz_per_s": speed}
    what = "the sweeps run one way" if speeds.size > 1 else "one sweep"
    if wavelength_m is not None:
        nu = C_M_PER_S / wavelength_m + float(np.mean(offsets if offsets is not None else 0.0))
        out.update(sensitivity_s=nu / speed, wavelength_m=wavelength_m,
                   note=f"{what}: a velocity v of the target cannot be told from the distance, which it moves by "
                        f"nu/mu v ({nu / speed:.3g} s: 1 nm/s is {nu / speed:.3g} nm); sweeps up and down (a "
                        "triangle) separate them, --target-velocity(-std) brings what is known")
    else:
        out.update(sensitivity_m_per_hz=C_M_PER_S / (2 * speed),
                   note=f"{what}: a Doppler shift f_D of a moving target cannot be told from the distance, which it "
                        f"moves by c/(2 mu) f_D ({C_M_PER_S / (2 * speed) * 1e6:.3g} um per Hz); sweeps up and down "
                        "(a triangle) separate them")
    return out


def sweep_chirp(prepared: Prepared, coefficient: float, coefficient2: float, order: int,
                range_m: float) -> tuple[float, float, float]:
    """A prepared sweep's clock start (s), its speed (Hz/s, :func:`calib.pipeline.reference.optical_sweep` at
    the coefficients given) and the chirp a target at ``range_m`` moving at 1 m/s puts on its ``k``
    (:func:`calib.core.physics.motion_chirp`; NaN where the speed is unknown or the range 0)."""
    from calib.core.physics import motion_chirp
    from calib.pipeline.reference import optical_sweep

    capture = cast(Capture, prepared.capture)
    tau = prepared.resampled.tau_ref_s
    start, speed, _ = optical_sweep(prepared.resampled.clock, capture.fs, tau, coefficient,
                                    coefficient2 if order == 2 else tied_coefficient2(coefficient))
    per_v = motion_chirp(1.0, speed, tau, range_m) if math.isfinite(speed) and range_m != 0 else math.nan
    return start, speed, per_v


def with_motion(result: CalibrationResult, prepared: Prepared, wavelength_m: float | None, velocity: float = 0.0,
                velocity_std: float = 0.0, *, calibrating: bool = True,
                chirp_sensitivity_s: float = 0.0) -> CalibrationResult:
    """``result`` with what a single sweep says of a moving target (``motion``): ``v`` is not separable from the
    distance, which it moves by ``nu0 / mu`` times itself (:func:`motion_sensitivity`, docs/model.md section 8).
    With a target velocity given from outside (``velocity``, its std ``velocity_std``:
    :attr:`Settings.target_velocity_m_per_s`; ``wavelength_m`` needed): the distance is the range at the
    sweep's start, ``d - v nu0 / mu``; where ``calibrating`` (not a measurement with a stored coefficient), the
    coefficient the fibre's, the chirp ``v`` puts on the sweep taken out
    (:func:`calib.core.physics.motion_chirp`: ``-v / (2 mu tau_ref R)``, ``R`` the apparent range, 1.5 % of the
    test bench's ``k`` at 1 um/s); the std a budget row (``c = -nu0 / mu``, seconds) and part of the
    coefficient's own std and covariance (``|d chirp / d v| u(v)``: what a stored calibration carries). A
    measurement (not ``calibrating``) is made at the stored coefficients with the chirp
    (:meth:`calib.calibration.calfile.Calibration.apply`), whose own sensitivity to ``v``, measured, is
    ``chirp_sensitivity_s`` (about the sweep's duration). The sweep is taken as rising in optical frequency
    (a single beat cannot tell)."""
    from calib.core.physics import without_chirp

    moving = bool(velocity or velocity_std) and wavelength_m is not None
    if prepared.capture is None or not math.isfinite(result.distance_m):
        return result
    start, speed, per_v = sweep_chirp(prepared, result.coefficient, result.coefficient2, result.order,
                                      result.distance_m)
    motion = motion_sensitivity(np.array([speed]), wavelength_m)
    if not motion or not math.isfinite(per_v):
        if moving:
            return result.with_status(Status.FAILED, "the sweep's speed could not be read from its clock: the "
                                                      "target velocity given cannot be taken out of the distance")
        return result
    motion.update(distance_time_s=start, chirp_per_velocity=per_v)
    if not moving:
        return result.replace(motion=motion)
    v, u = velocity, velocity_std
    sensitivity = motion["sensitivity_s"]
    order = result.order
    k, k2 = without_chirp(result.coefficient, result.coefficient2, v * per_v, order) if calibrating \
        else (result.coefficient, result.coefficient2)
    distance = result.distance_m - v * sensitivity
    motion.update(velocity_m_per_s=v, velocity_std_m_per_s=u, given=True, distance_shift_m=-v * sensitivity,
                  coefficient_shift=k - result.coefficient,
                  note=f"target velocity {v:.4g} +- {u:.2g} m/s given: the distance is the range at the sweep's "
                       f"start (moved {-v * sensitivity * 1e9:.4g} nm, nu0/mu = {sensitivity:.4g} s)"
                       + (f" and the coefficient the fibre's (moved {k - result.coefficient:.3e})" if calibrating
                          else ""))
    row = Contribution("target velocity (--target-velocity-std)", u, "m/s", chirp_sensitivity_s - sensitivity, "B")
    systematic = math.hypot(result.distance_std_sys_m, row.u_m)
    total = math.hypot(result.distance_std_stat_m, systematic)
    changes: dict[str, Any] = {}
    intervals = result.intervals
    if calibrating and u:
        # d (k, [k2], distance) / d v: the chirp taken out of the coefficients (without_chirp's k2 moves by
        # -2 k per_v), the distance by -nu0/mu; u(v) is a systematic part of them all, in the covariance too,
        # so that a measurement with a stored calibration carries it (measure_target reads the covariance)
        gradient = np.array([-per_v] + ([-2.0 * k * per_v] if order == 2 else []) + [-sensitivity])
        stat = result.coefficient_std_stat if math.isfinite(result.coefficient_std_stat) else \
            math.sqrt(max(result.coefficient_std ** 2 - result.coefficient_std_sys ** 2, 0.0))
        # this capture's own (two calibrations of moving targets differ by it): the model's own std, which a
        # stored calibration carries into its measurements
        stat = math.hypot(stat, abs(per_v) * u)
        coefficient_std = math.hypot(stat, result.coefficient_std_sys)
        changes.update(coefficient_std=coefficient_std, coefficient_std_stat=stat)
        if order == 2 and math.isfinite(result.coefficient2_std):
            changes["coefficient2_std"] = math.hypot(result.coefficient2_std, 2.0 * abs(k * per_v) * u)
        if result.covariance is not None and np.shape(result.covariance) == (gradient.size, gradient.size):
            changes["covariance"] = np.asarray(result.covariance) + u ** 2 * np.outer(gradient, gradient)
        if result.open_covariance is not None:     # (k, k2) of the two-coefficient model around a one's fit
            g2 = np.array([-per_v, -2.0 * k * per_v])
            changes["open_covariance"] = np.asarray(result.open_covariance) + u ** 2 * np.outer(g2, g2)
        intervals = _rescaled(intervals, "coefficient", result.coefficient, result.coefficient_std, k,
                              coefficient_std)
    if calibrating:
        changes["x"] = np.array([k] + ([k2] if order == 2 else []))
    targets = [{**t, "distance_m": distance, "distance_std_m": total} if t.get("distance_m") == result.distance_m
               else t for t in result.targets]          # the primary's (the velocity given is its)
    return result.replace(distance_m=distance, coefficient=k, coefficient2=k2, distance_std_sys_m=systematic,
                          distance_std_m=total, motion=motion, targets=targets,
                          uncertainty_budget=with_contribution(result.uncertainty_budget, row) if u else
                          result.uncertainty_budget,
                          intervals=_rescaled(intervals, "distance_m", result.distance_m, result.distance_std_m,
                                              distance, total), **changes)


def calibrate_prepared(prepared: Prepared, method: str | Estimator = "sweep", *,
                       settings: SearchSettings | None = None, order_test: OrderTest | None = None,
                       replicates: int = BOOTSTRAP_REPLICATES, **options: Any) -> CalibrationResult:
    """The search and the report on a prepared capture (many methods can share one preparation).

    ``method`` and ``options`` (or ``settings``, :class:`SearchSettings`) as :func:`calibrate`'s, but the
    preparation's. ``order=None`` takes the order from the data (:func:`choose_order`; or ``order_test``,
    the test already made on this preparation); ``bounds`` are then one pair, for ``k``.
    ``criterion="fwhm"`` judges a coefficient by the compensated peak's FWHM (minimised) instead of its
    amplitude; the FWHM estimate has no closed-form uncertainty, so its covariance is that of the same search
    over ``replicates`` noise replicates (:meth:`Prepared.replicate`, :func:`bootstrap_covariance`); and it is
    biased: its distance's departure from the amplitude criterion's on the same data is a systematic term of
    the distance.

    The steps: the order (:func:`decide_order`), the bounds (:func:`search_bounds`), the search
    (:func:`run_search`), the report at the optimum (:func:`reported`), its uncertainty
    (:func:`with_uncertainty`), the distance referred to the sweep start, what the choice of order leaves
    open (:func:`with_order_choice`), the systematic part (:func:`with_systematic`), every target's distance
    and the statuses the preparation calls for (:func:`with_statuses`).
    """
    search = given_settings(settings, method, options, lambda: SearchSettings.build(method, **options))
    start = time.perf_counter()
    order, order_test = decide_order(prepared, search, order_test)
    bounds = search_bounds(prepared, search.bounds, order, order_test)
    result = reported(prepared, search, *run_search(prepared, search, order, bounds, order_test), start=start)
    # with another criterion the test is made at the amplitude criterion's optimum (with_uncertainty)
    if search.criterion == "amplitude":
        result = with_fit_test(prepared, result)
    clock = prepared.resampled.clock
    capture = prepared.capture
    result = result.replace(reference_hops=list(clock.hops),
                            reference_bridges=[{k: v for k, v in b.items() if k not in ("first", "stop")}
                                               for b in clock.bridges],
                            reference_extent={} if capture is None else clock.extent(capture.fs, capture.n_samples))
    result, criterion_shift = with_uncertainty(prepared, search, result, replicates)
    scale = prepared.distance_scale(result.coefficient)
    result = result.replace(distance_m=result.distance_m * scale, distance_std_m=result.distance_std_m * scale)
    noise = noise_contribution(result, search, replicates, order_test)
    result = with_order_choice(result, order_test)
    result = with_systematic(prepared, result, criterion_shift * scale, noise)
    result = with_targets(prepared, result)
    return with_statuses(prepared, result, order_test)


def given_settings(settings: Any, method: Any, options: dict[str, Any], build: Callable[[], Any]) -> Any:
    """``settings`` when given (and then neither a method nor options), else what ``build`` makes of those."""
    if settings is None:
        return build()
    if options or not (isinstance(method, str) and method == "sweep"):
        raise InputError("give the settings, or a method and its options: not both")
    return settings


def decide_order(prepared: Prepared, search: SearchSettings,
                 order_test: OrderTest | None) -> tuple[int, OrderTest | None]:
    """The number of coefficients to search: the one asked for, or the data's (the test given or made here),
    no more than the strategy searches (a status says so, :func:`with_statuses`)."""
    if search.order is not None:
        return search.order, None
    order_test = order_test or choose_order(prepared, search.bounds, fiber=search.fiber)
    return min(order_test.order, search.estimator.max_order), order_test


def search_bounds(prepared: Prepared, bounds: Bounds | None, order: int, order_test: OrderTest | None) -> Bounds:
    """The bounds of ``order`` coefficients: from physics, or as given; with the order from the data the pair
    given is ``k``'s, and ``k2``'s (when the data need it) from physics."""
    tau_ref = prepared.resampled.tau_ref_s
    if bounds is None:
        bounds = default_bounds(tau_ref, order)
    elif order_test is not None:
        bounds = check_bounds(bounds, 1) + default_bounds(tau_ref, order)[1:]
    return check_bounds(bounds, order)


def run_search(prepared: Prepared, search: SearchSettings, order: int, bounds: Bounds,
               order_test: OrderTest | None) -> tuple[CalibrationResult, Objective, int, Bounds, OrderTest | None]:
    """The strategy's search of ``bounds`` on the prepared objective; the default search is the order test's
    own fit, made already. Returns what :func:`reported` takes: the search's result, the objective, the order
    test's other evaluations, the bounds and the test."""
    objective = prepared.objective(order, search.criterion)
    reuse = order_test is not None and search.is_default_sweep
    if reuse and order_test is not None:      # within a named fibre's tight prior: the fit held at its mean
        found = order_test.fibre_fit if order == 2 and order_test.fibre_fit is not None else order_test.fits[order]
    else:
        found = search.estimator.minimize(objective, bounds)
    tested = sum(r.nfev for o, r in order_test.fits.items() if not (reuse and o == order)) if order_test else 0
    return found, objective, tested, bounds, order_test


def reported(prepared: Prepared, search: SearchSettings, found: CalibrationResult, objective: Objective,
             tested: int, bounds: Bounds, order_test: OrderTest | None, *, start: float) -> CalibrationResult:
    """The result at the search's optimum: the objective evaluated there once more (the compensated peak, its
    distance and FWHM) beside the uncompensated figures, the clock and the order test."""
    x = found.x
    final = objective.evaluate(x[0], x[1] if x.size > 1 else None)
    timings = dict(prepared.timings_s, search=time.perf_counter() - start)
    result = found.replace(
        nfev=found.nfev + tested + 1,  # the estimator's evaluations, the order test's others, the final report
        fun=-final.amplitude,
        coefficient=final.coefficient,
        coefficient2=final.coefficient2,
        bounds=bounds,
        peak_amplitude=final.amplitude,
        distance_m=found.distance_m if math.isfinite(found.distance_m) else final.distance_m,
        fwhm_m=final.fwhm_m,
        reference_fwhm_m=prepared.fiber.fwhm_m,
        fiber_range_m=prepared.fiber.range_m,
        uncompensated_distance_m=prepared.uncompensated_distance_m,
        uncompensated_fwhm_m=prepared.target.fwhm_m,
        timings_s=timings,
        clock=prepared.problem.clock,
        criterion=search.criterion,
        clock_test=prepared.clock_test.record() if prepared.clock_test is not None else {},
        peaks=[dict(row) for row in prepared.peak_roles],
        order=len(bounds),
        order_test=order_test.record() if order_test is not None else {},
    )
    if math.isfinite(found.coefficient):  # the estimator reports its own (posterior) estimate
        result = result.replace(coefficient=found.coefficient, coefficient2=found.coefficient2)
    return result


def with_fit_test(prepared: Prepared, result: CalibrationResult, *,
                  at: tuple[float, float, float] | None = None) -> CalibrationResult:
    """``result`` with the goodness of fit of its compensated target (:func:`calib.pipeline.fit.fit_test`), at
    the reported coefficients and the compensated peak's air range, or at ``at`` (``k``, ``k2``, distance: the
    amplitude criterion's optimum, for another criterion's result)."""
    k, k2, distance = at or (result.coefficient, result.coefficient2, result.distance_m)
    test = fit_test(prepared.problem, prepared.noise_target, k, k2, distance,
                    interference=prepared.interference(window="rectangular"))
    record = test.record() if at is None else {**test.record(), "at": "the amplitude criterion's optimum"}
    return result.replace(fit_test=record)


def with_uncertainty(prepared: Prepared, search: SearchSettings, result: CalibrationResult,
                     replicates: int) -> tuple[CalibrationResult, float]:
    """``result`` with its noise figures and, but where the strategy gave its own (a posterior), the Fisher
    covariance at the optimum; with the FWHM criterion the covariance of noise replicates instead, and that
    criterion's distance shift from the amplitude criterion's (returned beside the result)."""
    order = result.order
    uncertainty = fisher_uncertainty(prepared.noise_model(), result.distance_m, result.peak_amplitude, order=order)
    result = result.replace(noise_sigma=uncertainty.noise_sigma, snr_fiber=uncertainty.snr_fiber,
                            snr_target=uncertainty.snr_target)
    criterion_shift = 0.0
    if search.criterion != "amplitude":
        estimator, bounds = search.estimator, result.bounds
        fields, spent = bootstrap_covariance(prepared, estimator, bounds, result.x, search.criterion, replicates)
        # the criterion's own bias: how far the amplitude criterion's distance is on the same data
        reference = prepared.objective(order)
        found_a = estimator.minimize(reference, bounds)
        k2_a = found_a.x[1] if order == 2 else None
        d_a = reference.evaluate(found_a.x[0], k2_a).distance_m
        criterion_shift = abs(result.distance_m - d_a)
        # whether the model explains the target is the model's question, asked at its own optimum: the criterion's
        # optimum is off it by design, and the compensated target there no tone even where the model holds
        result = with_fit_test(prepared, result, at=(float(found_a.x[0]), float(k2_a or 0.0), d_a))
        result = result.replace(**fields, nfev=result.nfev + spent + reference.nfev,
                                note=_joined(result.note, f"uncertainty from {replicates} noise replicates"))
    if result.covariance is None:  # point estimators: the Fisher information at the optimum
        result = result.replace(covariance=uncertainty.covariance, covariance_names=uncertainty.names,
                                coefficient_std=uncertainty.std("coefficient"),
                                coefficient2_std=uncertainty.std("coefficient2") if order == 2 else math.nan,
                                distance_std_m=uncertainty.std("distance_m"))
    return result, criterion_shift


def with_order_choice(result: CalibrationResult, order_test: OrderTest | None) -> CalibrationResult:
    """``result`` with the model's own stds kept (``*_std_stat``) and, where the data chose the order, what
    that choice leaves open: the coefficients' spread, the open covariance and the distance averaged over
    both models (:class:`calib.calibration.order.OrderTest`)."""
    result = result.replace(coefficient_std_stat=result.coefficient_std, coefficient2_std_stat=result.coefficient2_std)
    order = result.order
    if order_test is not None and order_test.fibre:
        result = result.replace(fiber=order_test.fibre, warnings=result.warnings + order_test.fibre["warnings"])
    if order_test is None or order != order_test.order:
        return result
    if order_test.fibre_used and result.covariance is not None:
        return with_fibre(result, order_test.fibre)
    result = with_coefficient_spread(result, order_test.coefficient_spread(order))
    mixture = order_test.coefficient_mixture()
    if mixture is not None:     # k at the models' average, as the distance below
        k = result.coefficient + mixture[0] - float(order_test.fits[order].x[0])
        std = math.sqrt(mixture[1])
        # the fibres' prior can make the mixture tighter than the free two-coefficient model's own std: the
        # model's own is then the mixture's (std**2 = stat**2 + sys**2 holds)
        stat = min(result.coefficient_std_stat, std)
        result = result.replace(coefficient=k, coefficient2=tied_coefficient2(k) if order == 1 else result.coefficient2,
                                coefficient_std=std, coefficient_std_stat=stat,
                                coefficient_std_sys=math.sqrt(max(std ** 2 - stat ** 2, 0.0)),
                                intervals=_rescaled(result.intervals, "coefficient", result.coefficient,
                                                    result.coefficient_std, k, std))
    result = result.replace(open_covariance=order_test.open_covariance())
    distance, distance_std = order_test.averaged(result.distance_m, result.distance_std_m)
    return result.replace(distance_m=distance, distance_std_m=distance_std,
                          intervals=_rescaled(result.intervals, "distance_m", result.distance_m,
                                              result.distance_std_m, distance, distance_std))


def with_fibre(result: CalibrationResult, test: dict[str, Any]) -> CalibrationResult:
    """``result`` (two coefficients) within a named fibre's priors (:func:`calib.calibration.order.within_fibre`):
    its coefficients, distance, covariance and stds the posterior's; nothing left to average (one model)."""
    x = np.array([result.coefficient, result.coefficient2, result.distance_m])
    covariance = np.asarray(result.covariance, dtype=float)
    post, cov = within_fibre(x, covariance, test)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    return result.replace(coefficient=float(post[0]), coefficient2=float(post[1]), distance_m=float(post[2]),
                          covariance=cov, coefficient_std=float(std[0]), coefficient2_std=float(std[1]),
                          coefficient_std_stat=float(std[0]), coefficient2_std_stat=float(std[1]),
                          distance_std_m=float(std[2]),
                          intervals=_rescaled(result.intervals, "distance_m", result.distance_m,
                                              result.distance_std_m, float(post[2]), float(std[2])))


def noise_contribution(result: CalibrationResult, search: SearchSettings, replicates: int,
                       order_test: OrderTest | None = None) -> Contribution:
    """The white noise's row of the budget: the chosen model's own distance std at its fit (before what the
    choice of order adds), from the Fisher information (type A: the noise is the capture's own, measured off the
    peaks), a posterior's spread, or ``replicates`` noise replicates (``replicates - 1`` degrees of freedom).
    Within a named fibre's prior, the std with ``delta = k2 - 2 k**2`` held (what the prior's own row leaves)."""
    if order_test is not None and order_test.fibre_used and result.covariance is not None and result.order == 2:
        c = np.asarray(result.covariance, dtype=float)
        _, var_delta, with_delta = delta_of(c, result.coefficient, result.coefficient2)
        held = c[2, 2] - with_delta[2] ** 2 / var_delta if var_delta > 0 else c[2, 2]
        scale = result.distance_std_m / math.sqrt(c[2, 2]) if c[2, 2] > 0 else 1.0
        return Contribution("white noise (Fisher information, k2 - 2 k**2 held)", math.sqrt(max(held, 0.0)) * scale,
                            kind="A")
    if search.criterion != "amplitude":
        return Contribution(f"white noise ({replicates} noise replicates)", result.distance_std_m, kind="A",
                            dof=replicates - 1)
    how = "posterior" if result.chain else "Fisher information at the fit"
    return Contribution(f"white noise ({how})", result.distance_std_m, kind="A")


def with_systematic(prepared: Prepared, result: CalibrationResult, criterion_shift_m: float,
                    noise: Contribution | None = None) -> CalibrationResult:
    """``result``'s distance std as the total of its statistical part and the systematic one
    (:meth:`Prepared.systematic_relative`: ``tau_ref``'s, the end-face clock's scale and where the sweep's
    count begins; the criterion's
    shift; a significant departure of the compensated target from the model's tone that is too small to be
    a misfit, :func:`calib.pipeline.fit.departure_std`; the window's leakage of the other peaks into the
    target's band, :meth:`Prepared.leakage_m`; the clock's bridged fades, :meth:`Prepared.bridge_m`), each
    kept apart."""
    scale = prepared.systematic_relative(result.coefficient) * abs(result.distance_m)
    leakage = math.hypot(prepared.leakage_m(), prepared.bridge_m())
    systematic = math.hypot(scale, criterion_shift_m, departure_std(result.fit_test), leakage)
    total = math.hypot(result.distance_std_m, systematic)
    # what a departure is weighed against (reference_std): the noise and the terms that are not the fit's own,
    # nor a criterion's shift (a large one is no cover for a target the model does not explain)
    reference = math.hypot(result.distance_std_m, scale, leakage)
    fit = {**result.fit_test, "reference_std_m": reference} if result.fit_test else result.fit_test
    noise = noise or Contribution("white noise", result.distance_std_m, kind="A")
    choice = math.sqrt(max(result.distance_std_m ** 2 - noise.u_m ** 2, 0.0))
    noise = replace(noise, standard_uncertainty=min(noise.u_m, result.distance_std_m))
    share = floor_share(prepared.noise_model(), result.distance_m, result.peak_amplitude, result.order) \
        if math.isfinite(result.peak_amplitude) and result.peak_amplitude > 0 else 0.0
    rows = [replace(noise, standard_uncertainty=noise.u_m * math.sqrt(1.0 - share)),
            Contribution(PROCESSING_FLOOR, noise.u_m * math.sqrt(share)),
            Contribution(f"fibre {result.fiber['name']}'s beta3 tolerance (prior on k2)"
                         if result.fiber.get("delta", {}).get("used") else
                         "model order (evidence average over one and two coefficients)", choice),
            *systematic_contributions(prepared, result.coefficient, result.distance_m),
            Contribution("criterion's shift from the amplitude's optimum", criterion_shift_m),
            Contribution("departure of the target from the model's tone", departure_std(result.fit_test))]
    return result.replace(distance_std_stat_m=result.distance_std_m, distance_std_sys_m=systematic,
                          distance_std_m=total, fit_test=fit, uncertainty_budget=budget(rows),
                          intervals=_rescaled(result.intervals, "distance_m", result.distance_m,
                                              result.distance_std_m, result.distance_m, total))


def with_targets(prepared: Prepared, result: CalibrationResult) -> CalibrationResult:
    """``result`` with every target's record: the primary's from the result, the others measured at its
    coefficient (:func:`calib.pipeline.distance.measure_target`), by range."""
    primary = target_record(prepared, prepared.target, distance_m=result.distance_m,
                            distance_std_m=result.distance_std_m, fwhm_m=result.fwhm_m, amplitude=result.peak_amplitude)
    others = [measure_target(prepared, target, result) for target in prepared.targets[1:]]
    return result.replace(targets=sorted([primary] + others, key=lambda t: t["range_m"]))


def reference_std(result: CalibrationResult) -> float:
    """The std a fit test's departure is weighed against (:func:`calib.pipeline.fit.material`): the noise's,
    ``tau_ref``'s scale and the window's leakage (:func:`with_systematic` keeps it in the test's record); not
    the departure's own term, nor a criterion's shift from the amplitude's optimum (the test is made there:
    :func:`with_uncertainty`): a target at 1 um/s had made the FWHM criterion's shift 0.49 um, and that shift
    covered a 0.29 um departure, "converged" 0.31 mm off."""
    return float(result.fit_test["reference_std_m"])


def with_statuses(prepared: Prepared, result: CalibrationResult, order_test: OrderTest | None) -> CalibrationResult:
    """A successful ``result`` made ``ambiguous`` (the end face is not sure), ``clock`` (a synthetic clock on
    an end face that is no tone), ``order`` (the data need a coefficient the strategy does not search) or,
    failing those, ``misfit`` (the compensated target is not the model's tone, or its FWHM cannot be measured),
    and ``flat`` where the data cannot place the coefficient (:func:`flat_check`)."""
    if prepared.ambiguity and result.success:
        result = result.with_status(Status.AMBIGUOUS, prepared.ambiguity)
    doubt = clock_doubt(prepared)
    if result.success and doubt:
        result = result.with_status(Status.CLOCK, doubt)
    if order_test is not None and result.order < order_test.order and result.success:
        result = result.with_status(Status.ORDER, f"likelihood ratio {order_test.statistic:.1f} "
                                                  f"> {order_test.threshold:g}")
    # the specific diagnoses first: each of them leaves the compensated target unexplained too. A grid's best
    # point is off the optimum by design: its residual chirp is the grid's, which its std carries
    if result.fit_test:
        result = result.replace(fit_test={**result.fit_test,
                                          "misfit": material(result.fit_test, reference_std(result))})
    if result.success and result.status is not Status.GRID and result.fit_test.get("misfit"):
        result = result.with_status(Status.MISFIT, describe(result.fit_test))
    elif result.success and not math.isfinite(result.fwhm_m):
        result = result.with_status(Status.MISFIT, "the compensated target's FWHM cannot be measured: it is no peak")
    return flat_check(result)


def bootstrap_covariance(prepared: Prepared, estimator: Estimator, bounds: Sequence[tuple[float, float]],
                         x: np.ndarray, criterion: str, replicates: int = BOOTSTRAP_REPLICATES,
                         seed: int = 0) -> tuple[dict[str, Any], int]:
    """Covariance of ``(k, [k2], distance)`` of a search over noise replicates (a parametric bootstrap).

    Each replicate is the capture with white noise of its own level added to
    its raw measurement channel (:meth:`Prepared.replicate`), searched the same way (one coefficient:
    within :data:`BOOTSTRAP_REACH_RESOLUTIONS` of the data's optimum ``x``);
    their spread is the estimate's sampling spread. Returns the fields of a
    result (covariance, its names and the stds) and the evaluations spent.
    """
    order = len(x)
    if replicates < 4:
        raise InputError(f"need at least 4 noise replicates for an uncertainty, got {replicates}")
    rng = np.random.default_rng(seed)
    sigma = prepared.raw_noise_sigma()
    if order == 1:      # the replicates' optimum lies in the data's basin: search near it
        (lo, hi), = bounds
        reach = BOOTSTRAP_REACH_RESOLUTIONS * prepared.problem.coefficient_resolution(1)
        bounds = [(max(lo, x[0] - reach), min(hi, x[0] + reach))]
    rows, spent = [], 0
    for _ in range(replicates):
        twin = prepared.replicate(rng, sigma)
        objective = twin.objective(order, criterion)
        found = estimator.minimize(objective, bounds)
        e = objective.evaluate(found.x[0], found.x[1] if order == 2 else None)
        rows.append([*found.x[:order], e.distance_m])
        spent += objective.nfev
    covariance = np.atleast_2d(np.cov(np.array(rows), rowvar=False))
    names = ("coefficient",) + (("coefficient2",) if order == 2 else ()) + ("distance_m",)
    std = np.sqrt(np.diag(covariance))
    return dict(covariance=covariance, covariance_names=names, coefficient_std=float(std[0]),
                coefficient2_std=float(std[1]) if order == 2 else math.nan, distance_std_m=float(std[-1])), spent


def _joined(*notes: str) -> str:
    return "; ".join(n for n in notes if n)


def with_coefficient_spread(result: CalibrationResult, spread: np.ndarray) -> CalibrationResult:
    """``result`` with the coefficients' stds and intervals widened by ``spread`` (the diagonal of
    :meth:`OrderTest.coefficient_spread`); ``coefficient_std_stat`` (and ``coefficient2_std_stat``) and the
    covariance keep the model's own.

    The spread says what ``k`` and ``k2`` are known to as numbers. A distance
    measured with them (:func:`calib.pipeline.distance.measure_target`) does not carry it through the chosen
    model's slopes: a ``beta3`` the test missed moves the coefficients along the ``k``-``k2`` ridge, which
    those slopes do not follow. Where one coefficient was chosen it carries the ``open_covariance``
    (:meth:`OrderTest.open_covariance`) through the two-coefficient slopes; the calibrating capture's own
    distance carries the choice by its average over both models (:meth:`OrderTest.averaged`)."""
    order = spread.shape[0]
    names = ("coefficient", "coefficient2")[:order]
    stds = np.array([result.coefficient_std, result.coefficient2_std][:order])
    new = np.sqrt(stds ** 2 + np.diag(spread))
    intervals = result.intervals
    for name, std, wider, center in zip(names, stds, new, (result.coefficient, result.coefficient2)):
        intervals = _rescaled(intervals, name, center, std, center, wider)
    fields = dict(zip(("coefficient_std", "coefficient2_std"), map(float, new)))
    return result.replace(**fields, intervals=intervals,
                          coefficient_std_sys=float(math.sqrt(max(new[0] ** 2 - stds[0] ** 2, 0.0))))


def _rescaled(intervals: dict, name: str, center: float, std: float, new_center: float, new_std: float) -> dict:
    """Credible intervals of ``name`` moved from ``center`` to ``new_center`` and widened by ``new_std / std``."""
    if name not in intervals or not std > 0:
        return intervals
    factor = new_std / std
    moved = {level: [new_center + (v - center) * factor for v in bounds] for level, bounds in intervals[name].items()}
    return dict(intervals, **{name: moved})


def flat_check(result: CalibrationResult) -> CalibrationResult:
    """A coefficient the data cannot place inside the bounds is a flat objective, whatever the search said."""
    (lo, hi), *_ = result.bounds
    if math.isfinite(result.coefficient_std) and result.coefficient_std > 0.5 * (hi - lo) \
            and result.status is not Status.FLAT:
        return result.with_status(Status.FLAT)
    return result
