"""Calibration: capture -> reference resampling -> spectrum -> separation -> objective -> estimator -> distance.

:func:`prepare` runs the one-off stages of a capture (physics.md, section 4,
steps 1-4) and sets up the objective; :func:`calibrate` adds the search and
reports the coefficient, the compensated distance and FWHM beside the
uncompensated ones.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
import scipy.fft

from .capture import Capture
from .compensation import AirProblem, air_problem
from .errors import InputError
from .objective import Objective
from .reference import ReferenceResampled, resample_measurement
from .result import CalibrationResult, Status
from .scene import C_M_PER_S
from .separation import Separated, peak_chirp, separate
from .spectrum import (Peak, amplitude_spectrum, check_window, detect_peaks, fft_workers, half_max_points,
                       evaluate, local_spectrum, refine_peak, window as window_weights)
from .uncertainty import Uncertainty, fisher_covariance, noise_power

ZERO_PAD = 1.25
"""Resampled measurement zero-padded by this factor: room for the band-pass kernels' tails."""
MIN_FREQUENCY_BINS = 8
"""Peaks nearer DC than this many bins are offsets and envelope, not reflections."""
MAX_BETA2_S2_PER_M = 300e-27
"""Default search range: |beta2| up to 300 ps^2/km: standard fibre is ~22, dispersion-compensating
fibre up to ~250 (D = -200 ps/nm/km at 1550 nm)."""
MAX_BETA3_S3_PER_M = 1e-38
"""Default range of the second coefficient: |beta3| up to 10 ps^3/km (SMF-28: ~0.1)."""
NOMINAL_VG_M_PER_S = 2.0437e8
HINT_TOLERANCE = 0.05
PREPARE_OPTIONS = ("window", "clock", "density", "fiber_range_m", "target_range_m", "half_width_bins")
"""Options of :func:`prepare` (the rest of :func:`calibrate`'s go to the estimator)."""
PEAK_REACH_BINS = 16.0


class PeakFit(NamedTuple):
    """A true (sub-bin) peak of the reference-resampled spectrum."""

    frequency: float   # cycles per sample
    amplitude: float   # beat amplitude
    fwhm: float        # cycles per sample (NaN if wider than the reach)
    range_m: float
    fwhm_m: float
    phasor: complex    # amplitude and phase at the peak: the tone is Re(phasor * exp(2j pi f n))


@dataclass(frozen=True)
class Prepared:
    """A capture after the one-off stages; the objective's problem is ready.

    Attributes
    ----------
    resampled : ReferenceResampled
    n_fft : int
    peaks : list of Peak
        Every strong peak of the reference-resampled spectrum.
    fiber, target : PeakFit
    separated : Separated
    problem : AirProblem
    range_per_cycle_m : float
        ``c * tau_ref``.
    noise_fiber, noise_target : float
        Mean squared normalised amplitude of the noise near the end face and
        near the target (rectangular window): ``4 sigma**2 / N`` for white noise.
    timings_s : dict
    others : list of (PeakFit, Separated, float)
        Every other target beyond the end face, its bands, and its noise power:
        they are measured with the coefficient the primary target calibrates.
    density : float or None
        Synthetic clock density asked for.
    """

    resampled: ReferenceResampled
    n_fft: int
    peaks: list[Peak]
    fiber: PeakFit
    target: PeakFit
    separated: Separated
    problem: AirProblem
    range_per_cycle_m: float
    window: str
    noise_fiber: float
    noise_target: float
    timings_s: dict[str, float] = field(default_factory=dict)
    others: list[tuple[PeakFit, Separated, float]] = field(default_factory=list)
    density: float | None = None

    def objective(self, order: int = 1) -> Objective:
        return Objective(self.problem, order=order, prepared=self)

    @property
    def noise_sigma(self) -> float:
        """Noise per reference-resampled sample, near the target (``P = 4 sigma**2 / N``)."""
        return math.sqrt(self.noise_target * self.resampled.size / 4)

    @property
    def uncompensated_distance_m(self) -> float:
        return self.target.range_m - self.fiber.range_m

    def air_problem(self, separated: Separated | None = None, *, clock: str | None = None,
                    count: int | None = None) -> AirProblem:
        """The compensation problem of these bands (default: the primary target's) with this capture's settings."""
        return air_problem(self.separated if separated is None else separated, fiber_frequency=self.fiber.frequency,
                           range_per_cycle_m=self.range_per_cycle_m, clock=clock or self.problem.clock,
                           density=self.density, window=self.window, count=count)

    def with_clock(self, clock: str) -> Prepared:
        """The same preparation with the other modulated clock (the one-off stages do not depend on it)."""
        return replace(self, problem=self.air_problem(clock=clock))

    def distance_scale(self, coefficient: float) -> float:
        """Air range of the record's first sample to that of the sweep start: 1 unless the clock was trimmed.

        A trimmed record starts ``n_s`` half cycles late, where the linear air
        phase is ``r (1 - 2 k n_s)``: the factor is ``1 / (1 - 2 k n_s)``.
        """
        start = self.resampled.start_index
        return 1.0 / (1.0 - 2.0 * coefficient * start) if start else 1.0

    def all_targets(self) -> list[tuple[PeakFit, Separated, float]]:
        """Every target beyond the end face (the primary first): its peak, its bands, its noise power."""
        return [(self.target, self.separated, self.noise_target)] + list(self.others)


def prepare(capture: Capture, *, window: str = "rectangular", clock: str = "synthetic", density: float | None = None,
            fiber_range_m: float | None = None, target_range_m: float | None = None,
            half_width_bins: float | None = None) -> Prepared:
    """Run the one-off stages on a capture.

    Parameters
    ----------
    capture : Capture
    window : str
        Spectral window of every distance spectrum (``rectangular``, as the paper).
    clock : {"synthetic", "end-face"}
        Modulated clock (:mod:`calib.compensation`). ``synthetic`` (default):
        the fitted end-face tone, the paper's Discussion; in white measurement
        noise it reaches the joint-model bound (the benchmark suite: RMS over
        bound 0.90-1.06, against 1.30-1.88 for the end-face clock at a -10 dB
        target).
        ``end-face``: the paper's main method, the measured end-face phase;
        better when the reference is noisy and the measurement clean (it
        cancels the clock jitter the two share).
    density : float, optional
        Synthetic clock density (half cycles per sample).
    fiber_range_m, target_range_m : float, optional
        Hints: approximate ranges (m) of the end face and of the target on the
        reference-resampled axis (the target's includes the fibre).
    half_width_bins : float, optional
        Band-pass half width (bins); default from the peak spacing.
    """
    check_window(window)
    timings: dict[str, float] = {}
    clock_start = time.perf_counter()
    resampled = resample_measurement(capture)
    timings["reference_resampling"] = time.perf_counter() - clock_start

    start = time.perf_counter()
    y = resampled.samples
    y -= y.mean()   # a DC offset's sidelobes would reach every band: take it out (a real offset, not a peak)
    size = y.size
    range_per_cycle = C_M_PER_S * capture.reference_delay_s
    n_fft = scipy.fft.next_fast_len(int(math.ceil(ZERO_PAD * size)), real=True)
    spectrum = scipy.fft.rfft(y, n_fft, workers=fft_workers())
    weights = window_weights(window, size)
    weights_sum = float(size) if weights is None else float(weights.sum())
    windowed = spectrum if weights is None else scipy.fft.rfft(y * weights, n_fft, workers=fft_workers())
    amplitude = amplitude_spectrum(windowed, weights_sum)
    peaks = detect_peaks(amplitude, size=size, n_fft=n_fft, window_name=window,
                         min_frequency=MIN_FREQUENCY_BINS / size)

    @functools.cache
    def fit(i: int) -> PeakFit:
        return fit_peak(y, peaks[i].frequency, weights=weights, range_per_cycle_m=range_per_cycle)

    neighbours = [p.bin for p in peaks]

    def chirped(i: int) -> bool:
        quadratic, std = peak_chirp(spectrum, n_fft, size, peaks[i].bin, neighbours_bins=neighbours)
        return abs(quadratic) > max(CHIRPED_RAD, 5 * std)

    fiber_i, target_is, primary_i = choose_peaks(peaks, chirped, range_per_cycle, fiber_range_m, target_range_m)
    fiber_peak, target_peak = peaks[fiber_i], peaks[primary_i]
    fiber, target = fit(fiber_i), fit(primary_i)
    timings["spectrum"] = time.perf_counter() - start

    start = time.perf_counter()
    rectangular = amplitude if weights is None else amplitude_spectrum(spectrum, float(size))

    tone = (fiber.frequency, fiber.phasor) if np.isfinite(fiber.phasor) else None

    def bands_and_noise(peak):
        sep = separate(spectrum, n_fft, size, fiber_peak.bin, peak.bin, neighbours_bins=neighbours,
                       half_width_bins=half_width_bins, fiber_tone=tone)
        noise = noise_power(rectangular, size=size, n_fft=n_fft, center_bin=peak.bin, exclude_bins=neighbours,
                            half_width_bins=max(sep.half_widths_bins))
        return sep, noise

    separated, noise_target = bands_and_noise(target_peak)
    problem = air_problem(separated, fiber_frequency=fiber.frequency, range_per_cycle_m=range_per_cycle,
                          clock=clock, density=density, window=window)
    noise_fiber = noise_power(rectangular, size=size, n_fft=n_fft, center_bin=fiber_peak.bin, exclude_bins=neighbours,
                              half_width_bins=max(separated.half_widths_bins))
    others = [(fit(i), *bands_and_noise(peaks[i])) for i in target_is if i != primary_i]
    timings["separation"] = time.perf_counter() - start
    return Prepared(resampled=resampled, n_fft=n_fft, peaks=peaks, fiber=fiber, target=target,
                    separated=separated, problem=problem, range_per_cycle_m=range_per_cycle, window=window,
                    noise_fiber=noise_fiber, noise_target=noise_target, timings_s=timings, others=others,
                    density=density)


def fit_peak(y: np.ndarray, frequency: float, *, weights=None, range_per_cycle_m: float) -> PeakFit:
    """True peak and FWHM of the spectrum of ``y`` near ``frequency``."""
    size = y.size
    spec = local_spectrum(y, frequency, PEAK_REACH_BINS / size, weights=weights)
    peak, amplitude = refine_peak(spec, frequency, 0.125 / size, points=25)
    left, right = half_max_points(spec, peak, amplitude, 0.25 / size, points=int(4 * (PEAK_REACH_BINS - 2)))
    width = float(right - left)
    phasor = complex(evaluate(spec, peak)) if weights is None else complex(np.nan)
    return PeakFit(float(peak), float(amplitude), width, float(peak) * range_per_cycle_m, width * range_per_cycle_m,
                   phasor)


def default_bounds(tau_ref_s: float, order: int = 1) -> tuple[tuple[float, float], ...]:
    """Search bounds from physics: ``|k| <= pi * beta2_max * vg / (2 tau_ref)`` (|beta2| <= 300 ps^2/km), both signs.

    The sign of ``k`` follows the sweep direction, so both are searched. The
    second coefficient of ``1 - k n + k2 n**2`` is, inverting the reference
    phase to second order, ``k2 = 2 k**2 - pi**2 vg beta3 / (6 tau_ref**2)``
    (either sweep direction): bounded with ``|beta3|`` up to 10 ps^3/km.
    """
    k_max = math.pi * MAX_BETA2_S2_PER_M * NOMINAL_VG_M_PER_S / (2 * tau_ref_s)
    bounds = ((-k_max, k_max),)
    if order == 2:
        k2_max = 2 * k_max**2 + math.pi**2 * NOMINAL_VG_M_PER_S * MAX_BETA3_S3_PER_M / (6 * tau_ref_s**2)
        bounds += ((-k2_max, k2_max),)
    return bounds


def calibrate(capture: Capture, method: str = "sweep", *, bounds=None, order: int | None = None,
              window: str = "rectangular", clock: str = "synthetic", density: float | None = None,
              fiber_range_m: float | None = None, target_range_m: float | None = None,
              half_width_bins: float | None = None, **options) -> CalibrationResult:
    """Find the modulation coefficient of a capture and the compensated target distance.

    Parameters
    ----------
    capture : Capture
    method : str
        Search strategy (:data:`estimators.METHODS`); ``"sweep"`` (default) is a
        dense grid polished by Brent, the most accurate available.
    bounds : sequence of (float, float), optional
        Search bounds per coefficient; default :func:`default_bounds`.
    order : {1, 2}, optional
        Number of coefficients: 2 for third-order dispersion. Default 1, or 2
        when the capture's metadata says its scene declares ``beta3``.
    window, clock, density, fiber_range_m, target_range_m, half_width_bins
        See :func:`prepare`.
    **options
        Settings of the estimator (e.g. ``points=5`` for the paper's sweep).

    Returns
    -------
    CalibrationResult
    """
    import estimators

    order = scene_order(capture) if order is None else order
    estimators.get(method, order=order, **options)  # unknown method or option: fail before the work
    start = time.perf_counter()
    prepared = prepare(capture, window=window, clock=clock, density=density, fiber_range_m=fiber_range_m,
                       target_range_m=target_range_m, half_width_bins=half_width_bins)
    result = calibrate_prepared(prepared, method, bounds=bounds, order=order, **options)
    return result.replace(elapsed_s=time.perf_counter() - start)


def calibrate_prepared(prepared: Prepared, method: str = "sweep", *, bounds=None, order: int = 1,
                       **options) -> CalibrationResult:
    """The search and the report on a prepared capture (many methods can share one preparation)."""
    import estimators

    if order not in (1, 2):
        raise InputError(f"order must be 1 or 2, got {order}")
    estimator = estimators.get(method, order=order, **options)
    tau_ref = prepared.range_per_cycle_m / C_M_PER_S
    bounds = _check_bounds(bounds if bounds is not None else default_bounds(tau_ref, order), order)
    objective = prepared.objective(order)
    search_start = time.perf_counter()
    found = estimator.minimize(objective, bounds)
    x = found.x
    final = objective.evaluate(x[0], x[1] if x.size > 1 else 0.0)
    timings = dict(prepared.timings_s, search=time.perf_counter() - search_start)
    result = found.replace(
        nfev=found.nfev + 1,  # the estimator's evaluations and the final report
        fun=-final.amplitude,
        coefficient=final.coefficient,
        coefficient2=final.coefficient2,
        bounds=tuple(tuple(map(float, b)) for b in bounds),
        peak_amplitude=final.amplitude,
        distance_m=found.distance_m if math.isfinite(found.distance_m) else final.distance_m,
        fwhm_m=final.fwhm_m,
        reference_fwhm_m=prepared.fiber.fwhm_m,
        fiber_range_m=prepared.fiber.range_m,
        uncompensated_distance_m=prepared.uncompensated_distance_m,
        uncompensated_fwhm_m=prepared.target.fwhm_m,
        timings_s=timings,
        clock=prepared.problem.clock,
        order=order,
    )
    if math.isfinite(found.coefficient):  # the estimator reports its own (posterior) estimate
        result = result.replace(coefficient=found.coefficient, coefficient2=found.coefficient2)
    uncertainty = fisher_uncertainty(prepared, result.coefficient, result.distance_m, final.amplitude, order=order)
    result = result.replace(noise_sigma=uncertainty.noise_sigma, snr_fiber=uncertainty.snr_fiber,
                            snr_target=uncertainty.snr_target)
    if result.covariance is None:  # point estimators: the Fisher information at the optimum
        result = result.replace(covariance=uncertainty.covariance, covariance_names=uncertainty.names,
                                coefficient_std=uncertainty.std("coefficient"),
                                coefficient2_std=uncertainty.std("coefficient2") if order == 2 else math.nan,
                                distance_std_m=uncertainty.std("distance_m"))
    scale = prepared.distance_scale(result.coefficient)
    result = result.replace(distance_m=result.distance_m * scale, distance_std_m=result.distance_std_m * scale)
    primary = {"range_m": prepared.target.range_m, "distance_m": result.distance_m,
               "distance_std_m": result.distance_std_m, "fwhm_m": result.fwhm_m, "amplitude": result.peak_amplitude,
               "uncompensated_distance_m": result.uncompensated_distance_m}
    others = [measure_target(prepared, fit, separated, noise, result)
              for fit, separated, noise in prepared.others]
    result = result.replace(targets=sorted([primary] + others, key=lambda t: t["range_m"]))
    return _flat_check(result)


def measure_target(prepared: Prepared, fit: PeakFit, separated: Separated, noise: float, calibrated):
    """Distance of another target with the coefficient(s) ``calibrated`` found: no search.

    Its uncertainty: its own noise at a known coefficient, plus the calibrated
    coefficient's uncertainty carried through this target's own slope of
    distance against coefficient (both from its Fisher covariance).
    """
    e = Objective(prepared.air_problem(separated)).evaluate(calibrated.coefficient, calibrated.coefficient2)
    own = fisher_uncertainty(prepared, e.coefficient, e.distance_m, e.amplitude, order=1,
                             target=(separated, noise)).covariance       # (k, R) of this target alone
    slope = own[0, 1] / own[0, 0]
    conditional = own[1, 1] - own[0, 1] ** 2 / own[0, 0]
    std = math.sqrt(max(conditional, 0.0) + (slope * calibrated.coefficient_std) ** 2)
    scale = prepared.distance_scale(calibrated.coefficient)
    return {"range_m": fit.range_m, "distance_m": e.distance_m * scale, "distance_std_m": std * scale,
            "fwhm_m": e.fwhm_m, "amplitude": e.amplitude, "uncompensated_distance_m": fit.range_m - prepared.fiber.range_m}


def fisher_uncertainty(prepared: Prepared, coefficient: float, distance_m: float, amplitude: float, *,
                       order: int = 1, clock: str | None = None, target=None) -> Uncertainty:
    """Fisher covariance of ``(k, [k2], distance)`` at an estimate (:mod:`calib.uncertainty`).

    ``clock`` defaults to the prepared objective's; ``target = (separated,
    noise_power)`` for a target other than the primary.
    """
    separated, noise_target = target if target is not None else (prepared.separated, prepared.noise_target)
    size = prepared.resampled.size
    sigma2_f = prepared.noise_fiber * size / 4
    sigma2_t = noise_target * size / 4
    amplitude_f = prepared.fiber.amplitude
    amplitude_t = max(amplitude, 1e-300)
    weights = window_weights(prepared.window, size)
    cov = fisher_covariance(size=size, order=order, kappa=distance_m / prepared.fiber.range_m,
                            carrier=separated.air_carrier, range_per_cycle_m=prepared.range_per_cycle_m,
                            phase_var_fiber=2 * sigma2_f / amplitude_f**2, phase_var_target=2 * sigma2_t / amplitude_t**2,
                            clock=clock or prepared.problem.clock, weights=weights)
    names = ("coefficient",) + (("coefficient2",) if order == 2 else ()) + ("distance_m",)
    return Uncertainty(covariance=cov, names=names, noise_sigma=math.sqrt(sigma2_t),
                       snr_fiber=amplitude_f**2 / (2 * sigma2_f), snr_target=amplitude_t**2 / (2 * sigma2_t))


def scene_order(capture: Capture) -> int:
    """2 when the capture's metadata says its scene declares third-order dispersion, else 1."""
    scene = capture.metadata.get("scene") if isinstance(capture.metadata, dict) else None
    try:
        beta3 = float(scene["reference"]["beta3_s3_per_m"])
    except (TypeError, KeyError, ValueError):
        return 1
    return 2 if beta3 != 0 else 1


def _flat_check(result: CalibrationResult) -> CalibrationResult:
    """A coefficient the data cannot place inside the bounds is a flat objective, whatever the search said."""
    (lo, hi), *_ = result.bounds
    if math.isfinite(result.coefficient_std) and result.coefficient_std > 0.5 * (hi - lo) \
            and result.status is not Status.FLAT:
        return result.replace(status=Status.FLAT, success=False, message=Status.FLAT.value)
    return result


def _check_bounds(bounds, order):
    try:
        bounds = tuple((float(lo), float(hi)) for lo, hi in bounds)
    except (TypeError, ValueError):
        raise InputError("bounds must be pairs (lo, hi) of numbers, one per coefficient") from None
    if len(bounds) != order:
        raise InputError(f"{len(bounds)} pair(s) of bounds for {order} coefficient(s)")
    for lo, hi in bounds:
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise InputError(f"bounds ({lo:g}, {hi:g}) do not bracket anything: need finite lo < hi")
    return bounds


CHIRPED_RAD = 0.1
"""A peak whose quadratic phase over the record exceeds this (and 5 sigma) is an air path, not a fibre one."""


def choose_peaks(peaks: list[Peak], chirped, range_per_cycle: float, fiber_hint, target_hint):
    """Indices of the end face, of every target behind it, and of the primary target (the one calibrated on).

    The primary target is the farthest strong peak (or the one nearest
    ``target_hint``). The end face is the peak nearest ``fiber_hint``; or else
    the farthest peak before the primary target that carries no chirp
    (``chirped(i)`` false: fibre paths are pure tones after reference
    resampling, air paths are not), falling back to the peak just before the
    primary target. Every peak beyond the end face is a target. Without
    dispersion nothing is chirped: with several targets, give ``fiber_hint``.
    """
    max_range = range_per_cycle / 2
    for name, hint in (("fiber_range_m", fiber_hint), ("target_range_m", target_hint)):
        if hint is not None and not 0 < hint < max_range:
            raise InputError(f"{name} = {hint} m lies outside the spectrum (0 .. {max_range:.4g} m)")
    if len(peaks) < 2:
        raise InputError(f"found {len(peaks)} strong peak(s) in the reference-resampled spectrum; "
                         "need the fibre end face and a target behind it")
    ranges = np.array([p.frequency * range_per_cycle for p in peaks])

    def nearest(hint, name):
        i = int(np.argmin(np.abs(ranges - hint)))
        if abs(ranges[i] - hint) > HINT_TOLERANCE * hint + 1e-3:
            raise InputError(f"no peak near {name} = {hint} m (nearest at {ranges[i]:.6g} m)")
        return i

    primary = nearest(target_hint, "target_range_m") if target_hint is not None else len(peaks) - 1
    if fiber_hint is not None:
        fiber = nearest(fiber_hint, "fiber_range_m")
    else:
        fiber = next((i for i in range(primary - 1, -1, -1) if not chirped(i)), primary - 1)
    if fiber < 0 or fiber >= primary:
        raise InputError("no end-face peak before the target: the end face must lie nearer than the target "
                         f"(peaks at {', '.join(f'{r:.6g}' for r in ranges)} m)")
    return fiber, list(range(fiber + 1, len(peaks))), primary
