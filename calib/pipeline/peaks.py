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
from typing import Any, NamedTuple

import numpy as np

from calib.core.errors import InputError
from calib.dsp.bands import band_signal, phase_fit
from calib.dsp.dtft import evaluate, half_max_points, local_spectrum, refine_peak
from calib.dsp.resample import image_levels
from calib.dsp.spectrum import DistanceSpectrum, sidelobe_envelope

from .separation import GRID_OVERSAMPLE, MIN_HALF_WIDTH_BINS, default_half_width

MIN_FREQUENCY_BINS = 8
"""Peaks nearer DC than this many bins are offsets and envelope, not reflections."""
HINT_TOLERANCE = 0.05
"""A range hint names the peak within this fraction of it (and 1 mm)."""
PEAK_REACH_BINS = 16.0
"""Half width (bins) of the local DTFT a peak is fitted on."""
SIDELOBE_MARGIN = 10.0
"""A peak must stand this many times (in amplitude) above what stronger peaks put at its place through the
window's sidelobes (:func:`detect_peaks`) or the resampler's images (:func:`resampler_images`)."""
NUMERICAL_RANGE_DB = 140.0
"""The processing chain's own floor (rounding, in the wide sense): on noise-free float64 captures the reference
phase's estimate leaves sidebands of every strong peak, and the record's ends their spurs, down to 155-160 dB
below the strongest peak (the imperfection table's noise-free rows, both windows, once the resampler's images
are accounted for: docs/model.md, section 4). Peaks farther below the strongest than this are not kept, whatever
their local floor: it keeps :data:`SIDELOBE_MARGIN` over those spurs. A capture's own noise lies far above it
(a 16-bit DAQ's quantisation over 2**20 samples: ~155 dB below a full-scale tone)."""
ALIAS_RANGE_DB = 100.0
"""A resampling step above one half cycle (:func:`calib.pipeline.reference.measurement_step`) is chosen for the
beats down to this far below the strongest of the raw record's averaged periodogram; what lies lower may alias
back into the stepped record, so there the detector keeps no peak this far below the strongest
(:func:`range_floor`). A record resampled at every half cycle aliases nothing: there the chain's own floor applies."""
IMAGE_ORDERS = 8
"""The box resampler's images of orders ``+-1 .. +-IMAGE_ORDERS`` are predicted (order -5 of a target at 0.165
cycles per point, 1.31 raw samples per point, lies 138 dB below it, above :data:`NUMERICAL_RANGE_DB`; higher
orders fall as ``1 / m**4`` more, :func:`calib.dsp.resample.cubic_response`)."""
IMAGE_BLOCKS = 512
"""The raw samples per resampled point are followed over the record in this many blocks (their means: the
clock's jitter averages out), each image's track and chirp rate with them."""


class Peak(NamedTuple):
    """A peak of the reference-resampled spectrum."""

    bin: int          # bin of the zero-padded transform
    frequency: float  # cycles per sample (bin centre)
    amplitude: float  # normalised amplitude at that bin
    snr_db: float = math.inf       # its power over the local noise floor's mean power
    false_alarm: float = 0.0       # probability that noise alone puts a peak this high anywhere in the spectrum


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
    roles : list of dict
        Every peak with its role and the evidence, and the assignment's posterior (:func:`choose_peaks`).
    """

    peaks: list[Peak]
    fiber: Reflection
    targets: tuple[Reflection, ...]
    primary: int
    ambiguity: str = ""
    roles: tuple[dict[str, Any], ...] = ()

    @property
    def target(self) -> Reflection:
        """The primary target."""
        return self.targets[self.primary]


def identify_peaks(spec: DistanceSpectrum, *, range_per_cycle_m: float, fiber_range_m: float | None = None,
                   target_range_m: float | None = None, max_chirp_per_m: float = math.inf,
                   peak_map: Sequence[tuple[float, str]] = (), samples_per_point: np.ndarray | None = None,
                   step: int = 1) -> PeakChoice:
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
    max_chirp_per_m : float, optional
        The largest chirp per metre a reflection can carry (:func:`max_chirp_per_metre`); peaks beyond it are
        lines, not reflections.
    peak_map : sequence of (float, str)
        The instrument's reflections, ``(range m, role)``, from a stored calibration
        (:attr:`calib.Calibration.peak_map`): matched first (:func:`match_peak_map`).
    samples_per_point : numpy.ndarray, optional
        Raw samples per resampled point over the record (the boxes' widths): the resampler's images of every
        peak are predicted from them (:func:`resampler_images`); ``None``: none are.
    step : int
        Half cycles per resampled point: above 1, what the step let alias back sets the floor (:func:`range_floor`).
    """
    size, n_fft = spec.size, spec.n_fft
    peaks = detect_peaks(spec.amplitude, size=size, n_fft=n_fft, window_name=spec.window,
                         min_frequency=MIN_FREQUENCY_BINS / size, floor_of_range=range_floor(step))
    gain = 1.0 if spec.weights is None else float(np.max(spec.weights) / np.mean(spec.weights))
    images = resampler_images(np.array([p.frequency for p in peaks]), np.array([p.amplitude for p in peaks]),
                              samples_per_point, size=size, window_gain=gain)
    neighbours = [p.bin for p in peaks]
    matched: dict[str, Any] = {}
    if fiber_range_m is None and peak_map:
        fiber_range_m, matched = match_peak_map(peak_map, [p.frequency * range_per_cycle_m for p in peaks])

    def reflection(i: int) -> Reflection:
        fitted = fit_peak(spec.samples, peaks[i].frequency, weights=spec.weights, range_per_cycle_m=range_per_cycle_m)
        return Reflection(peaks[i], fitted)

    def chirp(i: int) -> tuple[float, float]:
        return peak_chirp(spec.spectrum, n_fft, size, peaks[i].bin, neighbours_bins=neighbours)

    fiber_i, target_is, primary_i, ambiguity, roles = choose_peaks(
        peaks, chirp, range_per_cycle_m, fiber_range_m, target_range_m, resolution_m=range_per_cycle_m / size,
        max_chirp_per_m=max_chirp_per_m, images=images)
    fiber = reflection(fiber_i)
    return PeakChoice(peaks=peaks, fiber=fiber, targets=tuple(reflection(i) for i in target_is),
                      primary=target_is.index(primary_i), ambiguity=ambiguity,
                      roles=tuple(roles) + ((matched,) if matched else ()))


def match_peak_map(peak_map: Sequence[tuple[float, str]], ranges: Sequence[float]) -> tuple[float | None, dict]:
    """The end face of the instrument's peak map among the detected peaks' ``ranges``: its range when a peak
    lies within :data:`HINT_TOLERANCE` of the stored one (the instrument's fibre does not move between
    captures; its targets may), else None; and the row the result's roles list gets."""
    stored = [r for r, role in peak_map if role == "end-face"]
    if not stored or not len(ranges):
        return None, {}
    end_face = float(stored[0])
    nearest = min(ranges, key=lambda r: abs(r - end_face))
    found = abs(nearest - end_face) <= HINT_TOLERANCE * end_face + 1e-3
    return (float(nearest) if found else None), dict(
        role="peak-map", end_face_m=end_face, matched=bool(found), matched_m=float(nearest) if found else None,
        note="the end face of the instrument's stored peak map" if found else
        "the stored end face is not among this capture's peaks: the roles are the model's alone")


def block_medians(values: np.ndarray, block: int) -> np.ndarray:
    """Median of each block of ``block`` values (the last may be shorter)."""
    full = values.size // block
    medians = np.median(values[: full * block].reshape(full, block), axis=1)    # one partition, not a loop
    if values.size > full * block:
        medians = np.append(medians, np.median(values[full * block:]))
    return medians


def local_floor(values: np.ndarray, block: int) -> np.ndarray:
    """Median of each block of ``block`` values, spread back over the block (a step-wise local floor)."""
    return np.repeat(block_medians(values, block), block)[: values.size]


PEAK_FALSE_ALARM = 1e-6
"""Probability that noise alone puts one peak anywhere in the spectrum above the detection threshold (CFAR)."""
FLOOR_NEIGHBOURS = 4
"""The floor at a bin is the lowest block median within this many blocks either side (a smallest-of CFAR): a
feature wider than a block (a smeared, moving target) does not raise its own floor."""


def range_floor(step: int) -> float:
    """The fraction of the strongest peak below which no peak is kept: the chain's own floor
    (:data:`NUMERICAL_RANGE_DB`) or, in a record resampled at ``step`` > 1 half cycles, what its step may have
    let alias back (:data:`ALIAS_RANGE_DB`)."""
    return 10 ** (-(ALIAS_RANGE_DB if step > 1 else NUMERICAL_RANGE_DB) / 20)


def resampler_images(frequencies: np.ndarray, amplitudes: np.ndarray, samples_per_point: np.ndarray | None, *,
                     size: int, window_gain: float = 1.0,
                     margin: float = SIDELOBE_MARGIN) -> dict[int, dict[str, Any]]:
    """The peaks that are the box resampler's images of stronger ones: ``{image: evidence}``.

    A reflection at ``F`` cycles per resampled point puts image ``m`` at ``F + m L`` (folded into the band),
    ``L`` the raw samples per point, with the amplitude :func:`calib.dsp.resample.image_levels` gives; where
    ``L`` changes over the record (a sweep that is not linear in time), the image is a chirp of rate ``m dL/dn``
    and the spectrum reads it lower by stationary phase, ``1 / (N sqrt(|m dL/dn|))`` (at most 1), and by up to
    ``window_gain`` higher (the window's peak over its mean). A weaker peak that such a track crosses
    (within the block's frequency span and two bins) and that stands no more than ``margin`` times above the
    image's reading there is that image. ``samples_per_point``: each resampled point's raw samples (its
    box's width); ``None``: no images predicted. The evidence: the source's index, the order, and the predicted
    and found levels (dB below the source).
    """
    if samples_per_point is None or len(frequencies) < 2:
        return {}
    L = np.asarray(samples_per_point, dtype=float)
    block = max(1, L.size // IMAGE_BLOCKS)
    count = max(1, L.size // block)
    means = L[: count * block].reshape(count, block).mean(axis=1)
    rate = np.abs(np.gradient(means)) / block if count > 1 else np.zeros(1)    # dL/dn per point
    orders = np.array([m for m in range(-IMAGE_ORDERS, IMAGE_ORDERS + 1) if m])
    frequencies, amplitudes = np.asarray(frequencies, dtype=float), np.asarray(amplitudes, dtype=float)
    found: dict[int, dict[str, Any]] = {}
    chirp = np.abs(orders)[:, None] * rate[None, :]                              # (orders, blocks)
    coherence = np.minimum(1.0, 1.0 / (size * np.sqrt(np.maximum(chirp, 1e-300))))
    reach = 0.5 * chirp * block + 2.0 / size
    for j in np.argsort(amplitudes)[::-1]:
        if j in found:
            continue
        weaker = np.array([i for i in range(len(frequencies)) if amplitudes[i] < amplitudes[j] and i not in found])
        if not weaker.size:
            continue
        reading = image_levels(float(frequencies[j]), means, orders) * window_gain * coherence
        track = np.abs((frequencies[j] + orders[:, None] * means[None, :] + 0.5) % 1.0 - 0.5)
        ratio = amplitudes[weaker] / amplitudes[j]
        near = ((np.abs(track[..., None] - frequencies[weaker]) <= reach[..., None])
                & (ratio <= margin * reading[..., None]))                           # (orders, blocks, weaker)
        for k in np.flatnonzero(near.any(axis=(0, 1))):
            o, b = np.unravel_index(int(np.argmax(np.where(near[..., k], reading, -1.0))), reading.shape)
            found[int(weaker[k])] = dict(image_of=int(j), order=int(orders[o]),
                                         predicted_db=float(20 * math.log10(max(reading[o, b], 1e-300))),
                                         level_db=float(20 * math.log10(ratio[k])))
    return found


def false_alarm(power_ratio: np.ndarray | float, independent_bins: int) -> np.ndarray:
    """Probability that noise puts a peak ``power_ratio`` times its mean power at one of ``independent_bins``
    bins: the power of complex Gaussian noise at a bin is exponential, ``P(> T) = exp(-T)`` each."""
    return np.minimum(1.0, independent_bins * np.exp(-np.asarray(power_ratio, dtype=float)))


def detect_peaks(amplitude: np.ndarray, *, size: int, n_fft: int, window_name: str = "rectangular",
                 min_frequency: float = 0.0, probability: float | None = None,
                 sidelobe_margin: float = SIDELOBE_MARGIN, floor_of_range: float = 0.0, floor_block: int = 512,
                 valley: float = 0.5, valley_reach: int = 512) -> list[Peak]:
    """Strong, genuine peaks of an amplitude spectrum, sorted by frequency, with their SNR and false alarm.

    A bin is a peak when it is a local maximum above the local noise floor at the false-alarm probability
    ``probability`` (:data:`PEAK_FALSE_ALARM`: a constant false-alarm rate detector). The floor is the
    noise's mean power, from the median amplitude of blocks of ``floor_block`` bins (noise need not be white:
    clock jitter from a noisy reference spreads skirts over a band), the lowest within
    :data:`FLOOR_NEIGHBOURS` blocks; the threshold on the power over it is ``ln(N / probability)`` for the
    ``N = size / 2`` independent bins. A peak must also stand ``sidelobe_margin`` times above the sidelobes
    that the window puts there from every stronger peak (its sidelobe envelope), and be separated from every
    stronger peak nearby by a valley below ``valley`` times its own height (the ripple on a chirp-broadened
    peak has shallow dips; two reflections have a deep one). That keeps a weak target a few hundred bins from
    a strong end face. ``floor_of_range``: peaks below this fraction of the strongest are not kept (the chain's
    own floor, or what a resampling step let alias back: :func:`range_floor`). No other dynamic range applies:
    the resampler's images are predicted peak by peak (:func:`resampler_images`).

    Parameters
    ----------
    amplitude : numpy.ndarray
        Normalised amplitude of ``rfft(x, n_fft)``.
    size : int
        Length of the sequence before zero padding (bin widths are ``1/size``).
    """
    probability = PEAK_FALSE_ALARM if probability is None else probability
    start = max(1, int(math.ceil(min_frequency * n_fft)))
    body = amplitude[start:-1]
    if body.size < 3:
        return []
    independent = max(1, size // 2)
    block = max(16, int(floor_block * n_fft / size))
    medians = block_medians(body, block)
    if FLOOR_NEIGHBOURS:
        padded = np.pad(medians, FLOOR_NEIGHBOURS, mode="edge")
        medians = np.min(np.lib.stride_tricks.sliding_window_view(padded, 2 * FLOOR_NEIGHBOURS + 1), axis=1)
    threshold = math.log(independent / probability)
    # the amplitude threshold: the noise's mean power is the median amplitude squared over ln 2 (a Rayleigh
    # amplitude's median is sigma sqrt(2 ln 2)), times the threshold
    level = np.repeat(medians * math.sqrt(threshold / math.log(2)), block)[: body.size]
    local = (body[1:-1] > body[:-2]) & (body[1:-1] >= body[2:]) & (body[1:-1] > level[1:-1])
    candidates = np.flatnonzero(local) + start + 1
    candidates = candidates[np.argsort(amplitude[candidates])[::-1]][:4096]
    if candidates.size and floor_of_range > 0:
        candidates = candidates[amplitude[candidates] > floor_of_range * amplitude[candidates[0]]]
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
    found = []
    for b in sorted(accepted):
        r = threshold * float(amplitude[b] / level[b - start]) ** 2 if level[b - start] > 0 else math.inf
        found.append(Peak(b, b / n_fft, float(amplitude[b]), snr_db=float(10 * math.log10(r)) if r > 0 else -math.inf,
                          false_alarm=float(false_alarm(r, independent))))
    return found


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


AIR_PRIOR_ODDS = 1e-3
"""Prior odds of each air peak beyond the first: an assignment that needs one more air path than another must
explain the chirps that much better. With no chirp to tell (no dispersion) the end face is the last peak but one
(or the one before the hinted target)."""
ASSIGNMENT_PROBABILITY = 0.99
"""The posterior probability the chosen assignment of roles must reach, and the probability the chirps alone must
give it (each assignment's evidence, without :data:`AIR_PRIOR_ODDS`); below either the result is ambiguous and
names the runner-up and the options that settle it. Where the chirps cannot tell (no dispersion, or a dispersion
too weak to chirp a second target apart from the end face) the prior alone would choose, and a prior is no
measurement."""
CHIRP_MODEL_RAD = 0.05
"""The chirp model's own floor (rad over the record) on the test bench (tests/realistic.py), added in quadrature
to each peak's chirp std: what the straight-line fibre model leaves (a port before the delay fibre, a drift not
linear in range) below it. It is the floor where the record's scale is not known (:func:`chirp_floor`)."""
CHIRP_MODEL_AIR_M = 3.3e-3
"""The floor elsewhere: the chirp this much air carries at the largest coefficient (:func:`max_chirp_per_metre`:
15.3 rad per metre on the test bench, so 0.05 rad there). Every chirp, and what the model leaves of one, scales as
that does: with the record's length squared and the coefficient's scale."""


def chirp_floor(max_chirp_per_m: float) -> float:
    """The chirp model's floor for a record whose reflections carry at most ``max_chirp_per_m`` per metre
    (:data:`CHIRP_MODEL_AIR_M` of it; :data:`CHIRP_MODEL_RAD` where that is not known)."""
    return CHIRP_MODEL_AIR_M * max_chirp_per_m if math.isfinite(max_chirp_per_m) else CHIRP_MODEL_RAD


LINE_SIGMAS = 5.0
"""A peak whose chirp exceeds the largest a reflection can carry (:func:`max_chirp_per_metre`) by this many
sigma (a false-alarm probability of 3e-7) is no reflection: a line fixed in time (mains hum, 1/f noise), which
reference resampling chirps strongly."""
GHOST_RESOLUTIONS = 3.0
"""An air peak within this many resolutions of twice another's air range, and weaker, is that one's double
reflection between the end face and the target (a ghost), not a target."""


@dataclass(frozen=True)
class Assignment:
    """One hypothesis of :func:`assign_roles`: the end face, and the fit of every peak's chirp under it.

    Attributes
    ----------
    end_face : int
        Index of the end face among the peaks (fibre paths before it, air paths after it).
    log_likelihood : float
        ``-chi2 / 2`` of the chirps under the two-parameter model (fibre chirp per metre, air chirp per metre).
    log_prior : float
    fibre_per_metre, air_per_metre : float
        The fitted chirps (rad over the record per metre of range, of air range).
    """

    end_face: int
    log_likelihood: float
    log_prior: float
    fibre_per_metre: float
    air_per_metre: float

    @property
    def log_posterior(self) -> float:
        """Unnormalised log posterior."""
        return self.log_likelihood + self.log_prior


def max_chirp_per_metre(k_max: float, size: int, range_per_cycle_m: float, step: int = 1) -> float:
    """The largest chirp (rad over the record) per metre of range a reflection can carry: an air path at the
    largest coefficient ``k_max`` (:func:`calib.core.physics.default_bounds`), ``2 pi k step N**2 / range per
    cycle`` (the air term ``pi (tau_air / tau_ref) k n**2`` of docs/model.md, section 3, over ``N`` samples of
    ``step`` half cycles)."""
    return 2 * math.pi * abs(k_max) * step * size**2 / range_per_cycle_m


def fit_assignment(end_face: int, ranges: np.ndarray, chirps: np.ndarray, stds: np.ndarray,
                   last: int, max_air_per_metre: float = math.inf) -> Assignment:
    """The chirps of peaks ``0 .. last - 1`` under "peak ``end_face`` is the end face" (:func:`assign_roles`).

    A fibre path of range ``r`` carries ``c r`` (none for a stable reference of one fibre type; a drift or a
    delay fibre unlike the reference's give ``c != 0``); an air path at air range ``R`` beyond the end face
    carries ``c r + a R``, the dispersion's chirp on top (docs/model.md, sections 3 and 7). ``(c, a)`` by
    weighted least squares; each peak's std ``stds`` is its fit's and the model's floor (:func:`chirp_floor`) in
    quadrature.

    ``a`` is the coefficient's, so its prior is uniform within ``+-max_air_per_metre`` (the largest
    coefficient's, :func:`max_chirp_per_metre`): the likelihood is integrated over it (Laplace), and an
    assignment pays the Occam factor ``sqrt(2 pi) std(a) / (2 max)`` for its air paths. With no air path
    (``end_face == last - 1``: the target is a feature no reflection makes) there is no ``a`` to pay for.
    """
    r, b = ranges[:last], chirps[:last]
    sigma = stds[:last]
    n_air = last - end_face - 1
    air = np.where(np.arange(last) > end_face, r - ranges[end_face], 0.0)
    design = (np.column_stack([r, air]) if n_air else r[:, None]) / sigma[:, None]
    coef, *_ = np.linalg.lstsq(design, b / sigma, rcond=None)
    chi2 = float(np.sum((b / sigma - design @ coef) ** 2))
    occam = 0.0
    if n_air and math.isfinite(max_air_per_metre):
        covariance = np.linalg.pinv(design.T @ design)
        occam = math.log(max(math.sqrt(2 * math.pi * max(covariance[1, 1], 0.0)) / (2 * max_air_per_metre),
                             1e-300))
        occam = min(occam, 0.0)
    return Assignment(end_face=end_face, log_likelihood=-0.5 * chi2 + occam,
                      log_prior=abs(n_air - 1) * math.log(AIR_PRIOR_ODDS), fibre_per_metre=float(coef[0]),
                      air_per_metre=float(coef[1]) if n_air else 0.0)


def assign_roles(ranges: np.ndarray, chirps: np.ndarray, stds: np.ndarray, *, last: int,
                 end_faces: Sequence[int], max_air_per_metre: float = math.inf) -> list[Assignment]:
    """Every end face of ``end_faces`` as a hypothesis over peaks ``0 .. last - 1``, by posterior, best first."""
    fits = [fit_assignment(e, ranges, chirps, stds, last, max_air_per_metre) for e in end_faces]
    return sorted(fits, key=lambda a: -a.log_posterior)


def posterior_probabilities(assignments: Sequence[Assignment], *, prior: bool = True) -> np.ndarray:
    """The assignments' posterior probabilities (they are taken as exhaustive); ``prior=False``: the data's
    alone (each assignment's evidence, the same prior for all)."""
    logp = np.array([a.log_posterior if prior else a.log_likelihood for a in assignments])
    weights = np.exp(logp - logp.max())
    return weights / weights.sum()


def ghosts(ranges: np.ndarray, amplitudes: np.ndarray, end_face: int, air: Sequence[int],
           resolution_m: float) -> dict[int, int]:
    """The air peaks that are double reflections: ``{ghost: target}`` where the ghost lies at twice the target's
    air range (within :data:`GHOST_RESOLUTIONS`) and is weaker."""
    found = {}
    for j in air:
        for i in air:
            twice = 2 * (ranges[i] - ranges[end_face])
            if i != j and amplitudes[j] < amplitudes[i] and \
                    abs(ranges[j] - ranges[end_face] - twice) <= GHOST_RESOLUTIONS * resolution_m:
                found[j] = i
                break
    return found


def ambiguous_end_face(assignments: Sequence[Assignment], probabilities: np.ndarray, evidence: np.ndarray,
                       ranges: np.ndarray) -> str:
    """Why the end face of ``assignments[0]`` is not sure, or empty: its posterior probability or the chirps'
    alone (``evidence``) below :data:`ASSIGNMENT_PROBABILITY`, naming the runner-up (by the one that fell
    short) and the options that settle it."""
    if len(assignments) < 2 or min(probabilities[0], evidence[0]) >= ASSIGNMENT_PROBABILITY:
        return ""
    by = probabilities if probabilities[0] < ASSIGNMENT_PROBABILITY else evidence
    other = assignments[max(range(1, len(assignments)), key=lambda i: by[i])]
    return (f"the end face is taken at {ranges[assignments[0].end_face]:.6g} m (posterior probability "
            f"{probabilities[0]:.3g}, the chirps' alone {evidence[0]:.3g}), but it may be the peak at "
            f"{ranges[other.end_face]:.6g} m; end-face candidates "
            f"{', '.join(f'{ranges[a.end_face]:.6g} m' for a in assignments)}: "
            "give --fiber-range M (and --target-range M), or --peak-map CAL.json of the instrument")


def role_rows(peaks: Sequence[Peak], ranges: np.ndarray, measured: Sequence[tuple[float, float]],
              kept: Sequence[int], *, fiber: int, ghost_of: dict[int, int], primary: int,
              images: dict[int, dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """Every peak's row of the result's roles: its range, amplitude, level below the strongest, SNR and false
    alarm, chirp and std, and role (``fiber``, ``ghost_of`` and ``primary`` index the reflections ``kept``;
    ``images`` the peaks that are the resampler's images, :func:`resampler_images`)."""
    images = images or {}
    top = float(max(p.amplitude for p in peaks))
    position = {peak: i for i, peak in enumerate(kept)}          # a peak's index among the reflections
    rows = []
    for i, p in enumerate(peaks):
        j = position.get(i)
        role = (("image" if i in images else "line") if j is None else "fibre" if j < fiber
                else "end-face" if j == fiber else "ghost" if j in ghost_of else "target")
        row: dict[str, Any] = dict(range_m=float(ranges[i]), amplitude=float(p.amplitude),
                                   level_db=float(20 * math.log10(p.amplitude / top)), snr_db=p.snr_db,
                                   false_alarm=p.false_alarm,
                                   chirp_rad=float(measured[i][0]), chirp_std_rad=float(measured[i][1]), role=role)
        if j in ghost_of:
            row["ghost_of_m"] = float(ranges[kept[ghost_of[j]]])
        if j is None and i in images:
            image, source = images[i], peaks[images[i]["image_of"]]
            row.update(image_of_m=float(ranges[image["image_of"]]), image_order=image["order"],
                       image_predicted_db=image["predicted_db"] + float(20 * math.log10(source.amplitude / top)))
        if j == primary:
            row["primary"] = True
        rows.append(row)
    return rows


def choose_peaks(peaks: list[Peak], chirp: Callable[[int], tuple[float, float]], range_per_cycle: float,
                 fiber_hint: float | None, target_hint: float | None, *, resolution_m: float = 0.0,
                 max_chirp_per_m: float = math.inf, images: dict[int, dict[str, Any]] | None = None
                 ) -> tuple[int, list[int], int, str, list[dict[str, Any]]]:
    """Indices of the end face, of every target behind it, and of the primary target; what is ambiguous; and
    every peak with its role and the evidence.

    The roles follow from a model of the chirps, not from thresholds (:func:`assign_roles`): after reference
    resampling every fibre path carries the same chirp per metre of range, an air path that and the
    dispersion's chirp per metre of air range. Each candidate end face is a hypothesis (fibre paths before it,
    air paths after it), scored by the chirps' likelihood and the prior :data:`AIR_PRIOR_ODDS`; the most
    probable is taken, and where its posterior probability is below :data:`ASSIGNMENT_PROBABILITY` the result
    is ambiguous, naming the runner-up and ``--fiber-range``. Of the air peaks, those at twice another's air
    range are its ghosts (:func:`ghosts`); the others are targets, and the primary target (the one the
    coefficient is calibrated on) is the strongest of them, or the one nearest ``target_hint``.
    ``fiber_hint`` fixes the end face. ``chirp(i)`` is a peak's quadratic phase over the record and its std
    (:func:`peak_chirp`). A peak whose chirp no reflection can carry (beyond ``max_chirp_per_m`` times its
    range by :data:`LINE_SIGMAS`) is a line (hum, 1/f), and takes no part; but where one lies beyond every
    reflection, "the last reflection is the end face and the target is that feature" (a target smeared by its
    motion) is a hypothesis too, with no air chirp to fit and the prior of one air path less than needed.
    A peak of ``images`` (:func:`resampler_images`: one the resampler's images of a stronger peak explain) takes
    no part either, unless hinted.
    The air chirp per metre is the coefficient's (``max_chirp_per_m`` bounds it), so each assignment with air
    paths pays its Occam factor (:func:`fit_assignment`); the chirp model's floor scales with it too
    (:func:`chirp_floor`).

    Returns
    -------
    fiber, targets, primary : int, list of int, int
    ambiguity : str
        Empty, or why the choice is not sure. The choice is made anyway; the calibration's status says so.
    roles : list of dict
        Every peak: ``range_m``, ``amplitude``, ``level_db`` (below the strongest), ``chirp_rad`` and its std,
        ``role`` (``fibre``, ``end-face``, ``target``, ``ghost``, ``line``, ``image``) and the assignment's
        posterior probability.
    """
    images = images or {}
    max_range = range_per_cycle / 2
    for name, hint in (("fiber_range_m", fiber_hint), ("target_range_m", target_hint)):
        if hint is not None and not 0 < hint < max_range:
            raise InputError(f"{name} = {hint} m lies outside the spectrum (0 .. {max_range:.4g} m)")
    if len(peaks) < 2:
        raise InputError(f"found {len(peaks)} strong peak(s) in the reference-resampled spectrum; "
                         "need the fibre end face and a target behind it")
    all_ranges = np.array([p.frequency * range_per_cycle for p in peaks])

    def nearest(hint: float, name: str) -> int:
        i = int(np.argmin(np.abs(all_ranges - hint)))
        if abs(all_ranges[i] - hint) > HINT_TOLERANCE * hint + 1e-3:
            raise InputError(f"no peak near {name} = {hint} m (nearest at {all_ranges[i]:.6g} m)")
        return i

    hinted = {name: nearest(hint, name) for name, hint in (("fiber_range_m", fiber_hint),
                                                           ("target_range_m", target_hint)) if hint is not None}
    measured = [chirp(i) for i in range(len(peaks))]
    line = [abs(b) - LINE_SIGMAS * std > max_chirp_per_m * all_ranges[i] and i not in hinted.values()
            for i, (b, std) in enumerate(measured)]
    imaged = [i in images and i not in hinted.values() for i in range(len(peaks))]
    kept = [i for i in range(len(peaks)) if not (line[i] or imaged[i])]          # the reflections, by range
    ranges = all_ranges[kept]
    amplitudes = np.array([peaks[i].amplitude for i in kept])
    chirps = np.array([measured[i][0] for i in kept])
    stds = np.hypot([min(measured[i][1], 1e6) for i in kept], chirp_floor(max_chirp_per_m))
    hinted_target = kept.index(hinted["target_range_m"]) if "target_range_m" in hinted else None
    hinted_fiber = kept.index(hinted["fiber_range_m"]) if "fiber_range_m" in hinted else None
    last = len(kept)
    no_end_face = InputError("no end-face peak before the target: the end face must lie nearer than the target "
                             f"(peaks at {', '.join(f'{r:.6g}' for r in all_ranges)} m)")
    if last < 2:
        raise InputError(f"found {last} reflection(s) in the reference-resampled spectrum"
                         + (f" (and {len(peaks) - last} line(s) or resampler image(s) no reflection makes)"
                            if last < len(peaks) else "")
                         + "; need the fibre end face and a target behind it")
    if hinted_fiber is not None:
        if hinted_fiber >= last - 1 or (hinted_target is not None and hinted_fiber >= hinted_target):
            raise no_end_face
        end_faces = [hinted_fiber]
    else:
        end_faces = list(range(hinted_target if hinted_target is not None else last - 1))
    beyond = [i for i in range(len(peaks)) if line[i] and all_ranges[i] > ranges[-1]]
    if not hinted and beyond:
        end_faces.append(last - 1)    # the target may be a feature no reflection makes: a target moving fast
    if not end_faces:
        raise no_end_face
    assignments = assign_roles(ranges, chirps, stds, last=last, end_faces=end_faces,
                               max_air_per_metre=max_chirp_per_m)
    probabilities = posterior_probabilities(assignments)
    best = assignments[0]
    fiber = best.end_face
    if fiber == last - 1:             # that one: the strongest feature beyond the end face is the target
        smeared = max(beyond, key=lambda i: peaks[i].amplitude)
        kept, ranges = kept + [smeared], np.append(ranges, all_ranges[smeared])
        amplitudes = np.append(amplitudes, peaks[smeared].amplitude)
        last += 1
    air = list(range(fiber + 1, last))
    ghost_of = ghosts(ranges, amplitudes, fiber, air, resolution_m) if hinted_target is None else {}
    targets = [j for j in air if j not in ghost_of]
    primary = hinted_target if hinted_target is not None else max(targets, key=lambda j: amplitudes[j])
    evidence = posterior_probabilities(assignments, prior=False)
    ambiguity = ambiguous_end_face(assignments, probabilities, evidence, ranges)
    roles = role_rows(peaks, all_ranges, measured, kept, fiber=fiber, ghost_of=ghost_of, primary=primary,
                      images=images)
    roles.append(dict(role="assignment", probability=float(probabilities[0]), data_probability=float(evidence[0]),
                      fibre_chirp_per_m=best.fibre_per_metre, air_chirp_per_m=best.air_per_metre))
    return kept[fiber], [kept[j] for j in targets], kept[primary], ambiguity, roles
