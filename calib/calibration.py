"""Calibration: capture -> reference resampling -> spectrum -> separation -> objective -> estimator -> distance.

:func:`prepare` runs the one-off stages of a capture (physics.md, section 4,
steps 1-4) and sets up the objective; :func:`calibrate` adds the search and
reports the coefficient, the compensated distance and FWHM beside the
uncompensated ones.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import scipy.fft

from .capture import Capture
from .compensation import AirProblem, air_problem
from .errors import InputError
from .objective import Objective
from .reference import ReferenceResampled, resample_measurement
from .result import CalibrationResult
from .scene import C_M_PER_S
from .separation import Separated, separate
from .spectrum import (Peak, amplitude_spectrum, check_window, detect_peaks, fft_workers, half_max_points,
                       local_spectrum, refine_peak, window as window_weights)

ZERO_PAD = 1.25
"""Resampled measurement zero-padded by this factor: room for the band-pass kernels' tails."""
MIN_FREQUENCY_BINS = 8
"""Peaks nearer DC than this many bins are offsets and envelope, not reflections."""
MAX_BETA2_S2_PER_M = 100e-27
"""Default search range: |beta2| up to 100 ps^2/km, a generous bound for any silica fibre."""
NOMINAL_VG_M_PER_S = 2.0437e8
HINT_TOLERANCE = 0.05
PEAK_REACH_BINS = 16.0


class PeakFit(NamedTuple):
    """A true (sub-bin) peak of the reference-resampled spectrum."""

    frequency: float   # cycles per sample
    amplitude: float   # beat amplitude
    fwhm: float        # cycles per sample (NaN if wider than the reach)
    range_m: float
    fwhm_m: float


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
    timings_s : dict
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
    timings_s: dict[str, float] = field(default_factory=dict)

    def objective(self, order: int = 1) -> Objective:
        return Objective(self.problem, order=order)

    @property
    def uncompensated_distance_m(self) -> float:
        return self.target.range_m - self.fiber.range_m


def prepare(capture: Capture, *, window: str = "rectangular", clock: str = "end-face", density: float | None = None,
            fiber_range_m: float | None = None, target_range_m: float | None = None,
            half_width_bins: float | None = None) -> Prepared:
    """Run the one-off stages on a capture.

    Parameters
    ----------
    capture : Capture
    window : str
        Spectral window of every distance spectrum (``rectangular``, as the paper).
    clock : {"end-face", "synthetic"}
        Modulated clock (:mod:`calib.compensation`).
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
    fiber_peak, target_peak = _choose_peaks(peaks, range_per_cycle, fiber_range_m, target_range_m)
    fiber = fit_peak(y, fiber_peak.frequency, weights=weights, range_per_cycle_m=range_per_cycle)
    target = fit_peak(y, target_peak.frequency, weights=weights, range_per_cycle_m=range_per_cycle)
    timings["spectrum"] = time.perf_counter() - start

    start = time.perf_counter()
    separated = separate(spectrum, n_fft, size, fiber_peak.bin, target_peak.bin,
                         neighbours_bins=[p.bin for p in peaks], half_width_bins=half_width_bins)
    problem = air_problem(separated, fiber_frequency=fiber.frequency, range_per_cycle_m=range_per_cycle,
                          clock=clock, density=density, window=window)
    timings["separation"] = time.perf_counter() - start
    return Prepared(resampled=resampled, n_fft=n_fft, peaks=peaks, fiber=fiber, target=target,
                    separated=separated, problem=problem, range_per_cycle_m=range_per_cycle, window=window,
                    timings_s=timings)


def fit_peak(y: np.ndarray, frequency: float, *, weights=None, range_per_cycle_m: float) -> PeakFit:
    """True peak and FWHM of the spectrum of ``y`` near ``frequency``."""
    size = y.size
    spec = local_spectrum(y, frequency, PEAK_REACH_BINS / size, weights=weights)
    peak, amplitude = refine_peak(spec, frequency, 0.125 / size, points=25)
    left, right = half_max_points(spec, peak, amplitude, 0.25 / size, points=int(4 * (PEAK_REACH_BINS - 2)))
    width = float(right - left)
    return PeakFit(float(peak), float(amplitude), width, float(peak) * range_per_cycle_m, width * range_per_cycle_m)


def default_bounds(tau_ref_s: float, order: int = 1) -> tuple[tuple[float, float], ...]:
    """Search bounds from physics: ``|k| <= pi * beta2_max * vg / (2 tau_ref)``, both signs.

    The sign of ``k`` follows the sweep direction, so both are searched. The
    second coefficient (``beta3`` scenes) is bounded by ``3 k_max**2``,
    generous against ``beta3`` up to ~1 ps^3/km.
    """
    k_max = math.pi * MAX_BETA2_S2_PER_M * NOMINAL_VG_M_PER_S / (2 * tau_ref_s)
    bounds = ((-k_max, k_max),)
    if order == 2:
        bounds += ((-3 * k_max**2, 3 * k_max**2),)
    return bounds


def calibrate(capture: Capture, method: str = "sweep", *, bounds=None, order: int = 1, window: str = "rectangular",
              clock: str = "end-face", density: float | None = None, fiber_range_m: float | None = None,
              target_range_m: float | None = None, half_width_bins: float | None = None,
              **options) -> CalibrationResult:
    """Find the modulation coefficient of a capture and the compensated target distance.

    Parameters
    ----------
    capture : Capture
    method : str
        Search strategy (:data:`estimators.METHODS`); ``"sweep"`` (default) is a
        dense grid polished by Brent, the most accurate available.
    bounds : sequence of (float, float), optional
        Search bounds per coefficient; default :func:`default_bounds`.
    order : {1, 2}
        Number of coefficients (2 for scenes with third-order dispersion).
    window, clock, density, fiber_range_m, target_range_m, half_width_bins
        See :func:`prepare`.
    **options
        Settings of the estimator (e.g. ``points=5`` for the paper's sweep).

    Returns
    -------
    CalibrationResult
    """
    import estimators

    if order not in (1, 2):
        raise InputError(f"order must be 1 or 2, got {order}")
    estimator = estimators.get(method, **options)
    start = time.perf_counter()
    prepared = prepare(capture, window=window, clock=clock, density=density, fiber_range_m=fiber_range_m,
                       target_range_m=target_range_m, half_width_bins=half_width_bins)
    bounds = _check_bounds(bounds if bounds is not None else default_bounds(capture.reference_delay_s, order), order)
    objective = prepared.objective(order)
    search_start = time.perf_counter()
    found = estimator.minimize(objective, bounds)
    x = found.x
    final = objective.evaluate(x[0], x[1] if x.size > 1 else 0.0)
    timings = dict(prepared.timings_s, search=time.perf_counter() - search_start)
    return found.replace(
        nfev=objective.nfev,
        fun=-final.amplitude,
        coefficient=final.coefficient,
        coefficient2=final.coefficient2,
        bounds=tuple(tuple(map(float, b)) for b in bounds),
        peak_amplitude=final.amplitude,
        distance_m=final.distance_m,
        fwhm_m=final.fwhm_m,
        reference_fwhm_m=prepared.fiber.fwhm_m,
        fiber_range_m=prepared.fiber.range_m,
        uncompensated_distance_m=prepared.uncompensated_distance_m,
        uncompensated_fwhm_m=prepared.target.fwhm_m,
        elapsed_s=time.perf_counter() - start,
        timings_s=timings,
    )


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


def _choose_peaks(peaks: list[Peak], range_per_cycle: float, fiber_hint, target_hint) -> tuple[Peak, Peak]:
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

    t = nearest(target_hint, "target_range_m") if target_hint is not None else len(peaks) - 1
    if fiber_hint is not None:
        f = nearest(fiber_hint, "fiber_range_m")
    else:
        f = t - 1
    if f < 0 or f >= t:
        raise InputError("no end-face peak before the target: the end face must lie nearer than the target "
                         f"(peaks at {', '.join(f'{r:.6g}' for r in ranges)} m)")
    return peaks[f], peaks[t]
