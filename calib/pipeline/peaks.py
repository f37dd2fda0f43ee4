"""Stage 2, peak identification: which peaks of the distance spectrum are the end face and the targets.

After reference resampling every reflection is a peak of the distance
spectrum (docs/model.md, section 2). :func:`identify_peaks` finds the strong,
genuine ones (:func:`detect_peaks`: above the local noise floor, above the
window's sidelobes of stronger peaks, not ripple on a broadened one), fits
each true peak (:func:`fit_peak`), tests for chirp (:func:`peak_chirp`: fibre
paths are pure tones after reference resampling, air paths are chirped), and
chooses the end face, the targets behind it, and the primary target the
coefficient is calibrated on (:func:`choose_peaks`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from calib.core.errors import InputError
from calib.dsp.bands import band_signal, phase_fit
from calib.dsp.dtft import evaluate, half_max_points, local_spectrum, refine_peak
from calib.dsp.spectrum import DistanceSpectrum, sidelobe_envelope

from .separation import GRID_OVERSAMPLE, MIN_HALF_WIDTH_BINS, default_half_width

if TYPE_CHECKING:
    import numpy.typing as npt

MIN_FREQUENCY_BINS = 8
"""Peaks nearer DC than this many bins are offsets and envelope, not reflections."""
HINT_TOLERANCE = 0.05
"""A range hint names the peak within this fraction of it (and 1 mm)."""
PEAK_REACH_BINS = 16.0
"""Half width (bins) of the local DTFT a peak is fitted on."""
DYNAMIC_RANGE_DB = 100.0
"""Peaks more than this far below the strongest are not reflections: beyond a 16-bit DAQ's range, a feature
there is leakage of a window or the numerical floor of a noise-free capture, whatever its local floor says."""
TARGET_FLOOR_DB = 60.0
"""Without a hint, the target is the farthest peak within this of the strongest. A fainter peak beyond it (a
resampler image, stray light, a ghost of the ADC) is not taken for the target, nor silently dropped: the
result is ambiguous and names ``--target-range``."""
CHIRPED_RAD = 0.1
"""A peak whose quadratic phase over the record exceeds this (and 5 sigma) is an air path, not a fibre one."""


class Peak(NamedTuple):
    """A peak of the reference-resampled spectrum."""

    bin: int          # bin of the zero-padded transform
    frequency: float  # cycles per sample (bin centre)
    amplitude: float  # normalised amplitude at that bin


class PeakFit(NamedTuple):
    """A true (sub-bin) peak of the reference-resampled spectrum."""

    frequency: float   # cycles per sample
    amplitude: float   # beat amplitude
    fwhm: float        # cycles per sample (NaN if wider than the reach)
    range_m: float
    fwhm_m: float
    phasor: complex    # amplitude and phase at the peak: the tone is Re(phasor * exp(2j pi f n))


class Reflection(NamedTuple):
    """One identified reflection: its bin in the padded spectrum and its fitted true peak."""

    peak: Peak
    fit: PeakFit


@dataclass(frozen=True)
class PeakChoice:
    """What stage 2 identified.

    Attributes
    ----------
    peaks : list of Peak
        Every strong peak of the spectrum, by frequency.
    fiber : Reflection
        The fibre end face.
    targets : tuple of Reflection
        Every peak beyond the end face, nearest first.
    primary : int
        Index in ``targets`` of the target the coefficient is calibrated on.
    ambiguity : str
        Empty, or why the end face is not sure (:func:`choose_peaks`).
    """

    peaks: list[Peak]
    fiber: Reflection
    targets: tuple[Reflection, ...]
    primary: int
    ambiguity: str = ""

    @property
    def target(self) -> Reflection:
        """The primary target."""
        return self.targets[self.primary]


def identify_peaks(spec: DistanceSpectrum, *, range_per_cycle_m: float, fiber_range_m: float | None = None,
                   target_range_m: float | None = None) -> PeakChoice:
    """Detect the peaks of ``spec``, fit them, and choose the end face and the targets (:func:`choose_peaks`).

    Parameters
    ----------
    spec : DistanceSpectrum
        The reference-resampled record's spectrum.
    range_per_cycle_m : float
        ``c * tau_ref``: the range of one cycle per sample.
    fiber_range_m, target_range_m : float, optional
        Hints: approximate ranges (m) of the end face and of the target on the
        reference-resampled axis (the target's includes the fibre).
    """
    size, n_fft = spec.size, spec.n_fft
    peaks = detect_peaks(spec.amplitude, size=size, n_fft=n_fft, window_name=spec.window,
                         min_frequency=MIN_FREQUENCY_BINS / size)
    neighbours = [p.bin for p in peaks]

    def reflection(i: int) -> Reflection:
        fitted = fit_peak(spec.samples, peaks[i].frequency, weights=spec.weights, range_per_cycle_m=range_per_cycle_m)
        return Reflection(peaks[i], fitted)

    def chirp(i: int) -> tuple[float, float]:
        return peak_chirp(spec.spectrum, n_fft, size, peaks[i].bin, neighbours_bins=neighbours)

    fiber_i, target_is, primary_i, ambiguity = choose_peaks(peaks, chirp, range_per_cycle_m, fiber_range_m,
                                                            target_range_m)
    fiber = reflection(fiber_i)
    return PeakChoice(peaks=peaks, fiber=fiber, targets=tuple(reflection(i) for i in target_is),
                      primary=target_is.index(primary_i), ambiguity=ambiguity)


def local_floor(values: np.ndarray, block: int) -> np.ndarray:
    """Median of each block of ``block`` values, spread back over the block (a step-wise local floor)."""
    full = values.size // block
    medians = np.median(values[: full * block].reshape(full, block), axis=1)    # one partition, not a loop
    if values.size > full * block:
        medians = np.append(medians, np.median(values[full * block:]))
    return np.repeat(medians, block)[: values.size]


def detect_peaks(amplitude: np.ndarray, *, size: int, n_fft: int, window_name: str = "rectangular",
                 min_frequency: float = 0.0, snr: float = 10.0, sidelobe_margin: float = 10.0,
                 floor_block: int = 512, valley: float = 0.5, valley_reach: int = 512) -> list[Peak]:
    """Strong, genuine peaks of an amplitude spectrum, sorted by frequency.

    A bin is a peak when it is a local maximum, ``snr`` times above the local
    noise floor (the median of its block of ``floor_block`` bins: noise need
    not be white, e.g. clock jitter from a noisy reference spreads skirts over
    a band), ``sidelobe_margin`` times above the sidelobes that the window
    puts there from every stronger peak (its sidelobe envelope), and
    separated from every stronger peak nearby by a valley below ``valley``
    times its own height (the ripple on a chirp-broadened peak has shallow
    dips; two reflections have a deep one). That keeps a weak target a few
    hundred bins from a strong end face.

    Parameters
    ----------
    amplitude : numpy.ndarray
        Normalised amplitude of ``rfft(x, n_fft)``.
    size : int
        Length of the sequence before zero padding (bin widths are ``1/size``).
    """
    start = max(1, int(math.ceil(min_frequency * n_fft)))
    body = amplitude[start:-1]
    if body.size < 3:
        return []
    floor = local_floor(body, max(16, int(floor_block * n_fft / size)))
    local = (body[1:-1] > body[:-2]) & (body[1:-1] >= body[2:]) & (body[1:-1] > snr * floor[1:-1])
    candidates = np.flatnonzero(local) + start + 1
    candidates = candidates[np.argsort(amplitude[candidates])[::-1]][:4096]
    if candidates.size:
        floor_of_range = amplitude[candidates[0]] * 10 ** (-DYNAMIC_RANGE_DB / 20)
        candidates = candidates[amplitude[candidates] > floor_of_range]
    accepted: list[int] = []
    reach = int(valley_reach * n_fft / size)
    for c in candidates:
        if accepted:
            distance = (c - np.asarray(accepted)) * size / n_fft
            shadow = np.sum(amplitude[accepted] * sidelobe_envelope(window_name, distance))
            if amplitude[c] <= sidelobe_margin * shadow:
                continue
            if any(np.min(amplitude[min(c, p):max(c, p) + 1]) > valley * amplitude[c]
                   for p in accepted if abs(c - p) <= reach):
                continue          # part of a stronger, broadened peak
        accepted.append(int(c))
    return [Peak(b, b / n_fft, float(amplitude[b])) for b in sorted(accepted)]


def fit_peak(y: np.ndarray, frequency: float, *, weights: np.ndarray | None = None,
             range_per_cycle_m: float) -> PeakFit:
    """True peak and FWHM of the spectrum of ``y`` near ``frequency``."""
    size = y.size
    spec = local_spectrum(y, frequency, PEAK_REACH_BINS / size, weights=weights)
    peak, amplitude = refine_peak(spec, frequency, 0.125 / size, points=25)
    left, right = half_max_points(spec, peak, amplitude, 0.25 / size, points=int(4 * (PEAK_REACH_BINS - 2)))
    width = float(right - left)
    phasor = complex(evaluate(spec, peak)) if weights is None else complex(np.nan)
    return PeakFit(float(peak), float(amplitude), width, float(peak) * range_per_cycle_m, width * range_per_cycle_m,
                   phasor)


def peak_chirp(spectrum: np.ndarray, n_fft: int, size: int, peak_bin: int, *,
               neighbours_bins: Sequence[int] = ()) -> tuple[float, float]:
    """Quadratic phase (rad, over the record) of one peak, and its standard deviation.

    After reference resampling a fibre path is a pure tone; a path through air
    carries the chirp ``pi r k n**2``. The peak's band, at baseband, is fitted
    with ``phi0 + a x + b x**2`` (``x = n / N``, weights ``|z|**2``); ``b`` is
    the quadratic phase over the record, its error from the fit's residuals.
    """
    zoom = n_fft / size
    half = int(math.floor(default_half_width(peak_bin, neighbours_bins, zoom) * zoom))
    if half < MIN_HALF_WIDTH_BINS * zoom:
        return 0.0, math.inf
    lo, hi = max(1, peak_bin - half), min(spectrum.size - 2, peak_bin + half)
    band = band_signal(spectrum, n_fft, lo, hi, oversample=GRID_OVERSAMPLE)
    coef, cov = phase_fit(band, size)
    return float(coef[2]), float(math.sqrt(max(cov[2, 2], 0.0)))


def weighted_median(values: npt.ArrayLike, weights: npt.ArrayLike) -> float:
    """The value below which half the total weight lies."""
    order = np.argsort(values)
    cumulative = np.cumsum(np.asarray(weights)[order])
    return float(np.asarray(values)[order][np.searchsorted(cumulative, 0.5 * cumulative[-1])])


def choose_peaks(peaks: list[Peak], chirp: Callable[[int], tuple[float, float]], range_per_cycle: float,
                 fiber_hint: float | None, target_hint: float | None) -> tuple[int, list[int], int, str]:
    """Indices of the end face, of every target behind it, and of the primary target; and what is ambiguous.

    The primary target is the farthest peak within :data:`TARGET_FLOOR_DB`
    of the strongest (or the one nearest ``target_hint``); a fainter peak
    beyond it makes the choice ambiguous. The end face is the peak nearest ``fiber_hint``; or else
    the farthest *fibre-like* peak before the primary target. After reference
    resampling every fibre path carries the same chirp per metre of range:
    none for a stable reference and one fibre type, ``a T`` (drift) or
    ``eps k`` (a delay fibre unlike the reference) otherwise; an air path
    carries the dispersion chirp on top. ``chirp(i)`` is a peak's quadratic
    phase over the record and its std (:func:`peak_chirp`); the common chirp
    per metre is the precision-weighted median over the candidates (an air
    path among them does not move it), and a candidate is
    fibre-like within 5 sigma, 0.1 rad or a quarter of its own fibre chirp.
    Every peak beyond the end face is a target.

    Returns
    -------
    fiber, targets, primary : int, list of int, int
    ambiguity : str
        Empty, or why the choice is not sure: no fibre-like peak, a stronger
        peak than the chosen end face before the target (it could be the end
        face), or faint peaks beyond the target. The choice is made anyway;
        the calibration's status says so.
    """
    max_range = range_per_cycle / 2
    for name, hint in (("fiber_range_m", fiber_hint), ("target_range_m", target_hint)):
        if hint is not None and not 0 < hint < max_range:
            raise InputError(f"{name} = {hint} m lies outside the spectrum (0 .. {max_range:.4g} m)")
    if len(peaks) < 2:
        raise InputError(f"found {len(peaks)} strong peak(s) in the reference-resampled spectrum; "
                         "need the fibre end face and a target behind it")
    ranges = np.array([p.frequency * range_per_cycle for p in peaks])

    def nearest(hint: float, name: str) -> int:
        i = int(np.argmin(np.abs(ranges - hint)))
        if abs(ranges[i] - hint) > HINT_TOLERANCE * hint + 1e-3:
            raise InputError(f"no peak near {name} = {hint} m (nearest at {ranges[i]:.6g} m)")
        return i

    ambiguity = ""
    if target_hint is not None:
        primary = nearest(target_hint, "target_range_m")
        last = len(peaks)
    else:
        top = max(p.amplitude for p in peaks)
        strong = [i for i, p in enumerate(peaks) if p.amplitude >= top * 10 ** (-TARGET_FLOOR_DB / 20)]
        primary = strong[-1]
        last = primary + 1
        if last < len(peaks):
            faint = ", ".join(f"{ranges[i]:.6g} m ({20 * math.log10(peaks[i].amplitude / top):.0f} dB)"
                              for i in range(last, len(peaks)))
            ambiguity = (f"the target is taken at {ranges[primary]:.6g} m, the farthest peak within "
                         f"{TARGET_FLOOR_DB:.0f} dB of the strongest; fainter peaks lie beyond it at {faint} "
                         "(a faint target, or a resampler image or stray light): give --target-range M")
    if fiber_hint is not None:
        fiber = nearest(fiber_hint, "fiber_range_m")
    elif primary >= 1:
        candidates = list(range(primary))
        chirps = {i: chirp(i) for i in candidates}
        slopes = np.array([chirps[i][0] / ranges[i] for i in candidates])
        precision = np.array([(ranges[i] / max(chirps[i][1], 1e-12)) ** 2 for i in candidates])   # 1 / var(slope)
        per_metre = weighted_median(slopes, precision)
        per_metre_std = 1 / math.sqrt(precision.sum())

        def fibre_like(i: int) -> bool:
            b, std = chirps[i]
            spread = math.hypot(std, per_metre_std * ranges[i])
            return abs(b - per_metre * ranges[i]) < max(CHIRPED_RAD, 5 * spread, 0.25 * abs(per_metre) * ranges[i])

        like = [i for i in candidates if fibre_like(i)]
        strongest = max(candidates, key=lambda i: peaks[i].amplitude)
        fiber = like[-1] if like else strongest
        end_face_doubt = ""
        if not like:
            end_face_doubt = "no peak before the target looks like a fibre path (all carry unlike chirps)"
        elif strongest != fiber:
            end_face_doubt = (f"the end face is taken at {ranges[fiber]:.6g} m (the farthest fibre-like peak), but the "
                         f"peak at {ranges[strongest]:.6g} m is stronger")
        if end_face_doubt:
            listed = ", ".join(f"{ranges[i]:.6g} m" for i in candidates)
            end_face_doubt += f"; end-face candidates {listed}: give --fiber-range M (and --target-range M)"
            ambiguity = "; ".join(a for a in (end_face_doubt, ambiguity) if a)
    else:
        fiber = -1
    if fiber < 0 or fiber >= primary:
        raise InputError("no end-face peak before the target: the end face must lie nearer than the target "
                         f"(peaks at {', '.join(f'{r:.6g}' for r in ranges)} m)")
    return fiber, list(range(fiber + 1, last)), primary, ambiguity
