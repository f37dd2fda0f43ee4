"""Stage 1, reference resampling: sample the measurement at every peak and valley of the reference.

The reference phase is the Hilbert phase of the reference beat, band-limited
to the beat (docs/model.md, section 4, step 1): the beat's band is read off an
averaged periodogram of short segments, then cut out by overlap-save in
blocks (:func:`blocked_band_signal`), each block returning
only its band at baseband on a coarse grid: the analytic signal without one
long FFT of the channel. Band-limiting keeps the
phase monotone under detector noise; the coarse grid keeps it cheap. The
measurement is then read where that phase crosses ``Phi_0 + pi*n`` by the
resampling core with its integrate-and-dump sampler, which is also the
anti-alias filter of the new sampling rate; at every ``step``-th crossing
(:func:`measurement_step`) when the measurement's beats leave room for it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any, cast

import numpy as np

from calib.core.capture import Capture
from calib.core.errors import InputError
from calib.core.physics import C_M_PER_S
from calib.core.progress import progress
from calib.dsp.bands import BAND_TAPER, BandSignal, band_mask
from calib.dsp.fourier import ifft, rfft, shift
from calib.dsp.resample import resample
from calib.dsp.spectrum import window

from .peaks import ALIAS_RANGE_DB, block_medians, local_floor

PHASE_OVERSAMPLE = 4
"""Coarse phase grid points per bin of beat bandwidth (>= 2 avoids aliasing the baseband)."""


@dataclass(frozen=True)
class ClockPhase:
    """Unwrapped reference phase on a coarse uniform grid.

    Attributes
    ----------
    phase : numpy.ndarray
        Phase (rad) at raw sample positions ``j * spacing``.
    spacing : float
        Grid step in raw samples.
    band_hz : tuple of float
        Beat band kept (Hz).
    offset : int
        Grid index of ``phase[0]``: a record whose beat fades in (a sweep
        starting from rest) or out is trimmed to where the beat is present.
    start_half_cycles : float
        Half cycles of the reference before ``phase[0]`` (0 unless trimmed).
    bridges : tuple of dict
        Fades of the beat below :func:`phase_floor` whose phase was interpolated (:func:`bridge_phase`):
        ``first``, ``stop`` (grid indices of ``phase``), ``start_s``, ``stop_s``, ``std_rad``, ``jitter_rad``,
        ``degree``, ``slip_probability``.
    start_half_cycles_std : float
        The standard uncertainty of where that count begins: 0 where it is the beat's own unwrapped phase; where
        it begins at the light's onset (a record that starts dark, a sawtooth's sweep after its fly-back), the
        onset's (:func:`onset_std_samples`) times the beat's rate there. It scales the distance by
        ``2 k`` per half cycle (:meth:`calib.pipeline.preparation.Prepared.start_relative`).
    hops : tuple of dict
        The laser's mode hops found in the phase (:func:`phase_steps`): ``time_s``, ``step_rad`` (the step as
        the band-limited phase shows it, modulo whole turns), ``sigmas``; the clock ends before the first,
        whose row also says how much of the clock is kept (``kept_fraction``, ``note``: :func:`before_hop`).
    """

    phase: np.ndarray
    spacing: float
    band_hz: tuple[float, float]
    offset: int = 0
    start_half_cycles: float = 0.0
    hops: tuple[dict[str, Any], ...] = ()
    start_half_cycles_std: float = 0.0
    bridges: tuple[dict[str, Any], ...] = ()

    def extent(self, fs: float, n_samples: int) -> dict[str, float]:
        """Where in a record of ``n_samples`` at ``fs`` the clock runs: ``start_s``, ``stop_s``, the record's
        ``record_s`` and the ``kept_fraction`` (a beat that fades in or out, or a weak tail of the band, is left
        out at the ends; a hop cuts the record before it)."""
        start = self.offset * self.spacing
        stop = start + (self.phase.size - 1) * self.spacing
        return dict(start_s=start / fs, stop_s=stop / fs, record_s=n_samples / fs,
                    kept_fraction=(stop - start) / max(n_samples - 1, 1))


@dataclass(frozen=True)
class ReferenceResampled:
    """The measurement on the reference clock (``n = 0 .. N-1``).

    Attributes
    ----------
    samples : numpy.ndarray
        Measurement at reference phase ``Phi_0 + pi*step*n`` (float64).
    positions : numpy.ndarray
        Raw sample positions of those crossings.
    clock : ClockPhase
    tau_ref_s : float
        Reference delay at the sweep start (s): one cycle per half cycle of
        the reference is ``c * tau_ref`` of range.
    step : int
        Reference half cycles per resampled sample (:func:`measurement_step`):
        the record is what a reference of delay ``tau_ref / step`` would have
        clocked. Its spectrum, peaks and bands are in that record's samples;
        the modulated clock's ``n`` and every coefficient are in half cycles.
    skew_s : float
        The measurement channel's lag behind the reference that was taken out (s; :func:`resample_measurement`).
    """

    samples: np.ndarray
    positions: np.ndarray
    clock: ClockPhase
    tau_ref_s: float
    step: int = 1
    skew_s: float = 0.0

    @property
    def start_index(self) -> float:
        """Reference half cycles before the first resampled sample (``n`` there; 0 unless trimmed)."""
        return self.clock.start_half_cycles

    @property
    def size(self) -> int:
        """Resampled samples (each ``step`` half cycles)."""
        return int(self.samples.size)

    @property
    def half_cycles(self) -> int:
        """``N``: the record's length in reference half cycles, the unit of ``n`` in the modulated clock."""
        return int(self.samples.size) * self.step

    @property
    def range_per_cycle_m(self) -> float:
        """Range of one cycle per resampled sample: ``c * tau_ref / step``."""
        return C_M_PER_S * self.tau_ref_s / self.step


def reference_phase(reference: np.ndarray, fs: float, *, oversample: int = PHASE_OVERSAMPLE,
                    measurement: np.ndarray | None = None) -> ClockPhase:
    """Band-limited, unwrapped Hilbert phase of the reference beat (``measurement``: the other channel, which
    tells a fade of the reference from the light going off, :func:`clock_from_band`).

    Raises
    ------
    InputError
        When the channel has no beat to follow (flat, or no band stands out).
    """
    lo, hi = beat_band(reference)
    return clock_from_band(blocked_band_signal(reference, lo, hi, oversample=oversample), lo, hi, fs, reference,
                           measurement=measurement)


def clock_from_band(band: BandSignal, lo: float, hi: float, fs: float, reference: np.ndarray, *,
                    measurement: np.ndarray | None = None) -> ClockPhase:
    """The clock of a one-sweep record from its beat's band signal (``lo..hi`` cycles per sample): trimmed to
    where the beat is present, a dropout inside it refused, the half cycles before it
    (:func:`lead_in_half_cycles`) counted."""
    amplitude = np.abs(band.values)
    first, last, weak = _beat_extent(amplitude, band.spacing, fs, bandwidth=hi - lo)
    phase = band_phase(band, 0, last + 1)
    phase, bridges = bridge_fades(phase, weak, band, fs, reference, measurement, bandwidth=hi - lo)
    first, before, before_std = sweep_start(reference, band, first, phase)
    phase = phase[first:]
    bridges = [dict(bridge, first=bridge["first"] - first, stop=bridge["stop"] - first) for bridge in bridges]
    steps = phase_steps(phase, bridged=[(int(b["first"]), int(b["stop"])) for b in bridges],
                        flat=flat_top((lo * fs, hi * fs), fs, band.spacing))
    hops: tuple[dict[str, Any], ...] = ()
    if steps:
        phase, hops = before_hop(phase, steps, band.spacing, fs, first)
    return ClockPhase(phase=phase, spacing=band.spacing, band_hz=(lo * fs, hi * fs), offset=first,
                      start_half_cycles=before, hops=hops, start_half_cycles_std=before_std,
                      bridges=tuple(b for b in bridges if b["stop"] <= phase.size))


def bridge_fades(phase: np.ndarray, weak: Sequence[tuple[int, int]], band: BandSignal, fs: float,
                 reference: np.ndarray, measurement: np.ndarray | None, *, bandwidth: float,
                 first: int = 0) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """``phase`` (the band signal's from grid point ``first``) with each ``weak`` range (grid points from
    ``first``) bridged (:func:`bridge_phase`), and the bridges (their ``first``/``stop`` from ``first`` too, and
    their times). A weak range where the raw reference stays lit is a turn, one where the measurement channel
    is dark too is the light off: neither is a fade, and the record is refused, saying where; so is one the
    bridge cannot carry."""
    bridges: list[dict[str, Any]] = []
    if not weak:
        return phase, bridges
    amplitude = np.abs(band.values)
    sigma = band_noise_sigma(amplitude, band.spacing * bandwidth)[first:first + phase.size]
    amplitude = amplitude[first:first + phase.size]
    for i, (a, b) in enumerate(weak):
        limits = (weak[i - 1][1] if i else 0, weak[i + 1][0] if i + 1 < len(weak) else phase.size)
        start_s, stop_s = (first + a) * band.spacing / fs, (first + b) * band.spacing / fs
        try:
            raw = slice(int((first + a) * band.spacing), int((first + b) * band.spacing))
            if is_lit(reference[raw], band):
                raise InputError("the light stays on while the beat leaves its band (a turn of the sweep, not a "
                                 "fade)")
            if measurement is not None and is_dark(measurement, raw):
                raise InputError("the measurement channel is dark there too (the light went off: a fly-back or "
                                 "a dropout of the laser, not a fade of the reference)")
            phase, bridge = bridge_phase(phase, a, b, amplitude, sigma, limits=limits)
        except InputError as e:
            raise InputError(f"the reference beat drops out between {start_s:.6g} s and {stop_s:.6g} s and {e}: "
                             "its phase breaks there; crop the capture around the dropout or repair the reference "
                             "channel (if the record holds several sweeps: calib calibrate finds them with "
                             "--sweeps auto)") from None
        bridges.append(dict(bridge, start_s=start_s, stop_s=stop_s))
    return phase, bridges


HOP_PROBABILITY = 1e-6
"""False-alarm probability, over the record, of finding a mode hop in a reference phase that has none."""
HOP_LAG = 16
"""Grid points either side of the lag-difference that reads a phase step (:func:`phase_steps`): wider than the
band filter's step response, so a step counts whole."""
HOP_FLOOR_RAD = 1e-3
"""The phase noise is taken as at least this (rad): a step a few times it moves the clock by a thousandth of a
cycle, nothing a distance can see; on a noise-free record the floor keeps the numerical residue from counting."""


def bonferroni_sigmas(probability: float, count: int) -> float:
    """How many sigma a two-sided Gaussian excursion must reach for ``count`` tests to give one, anywhere, with
    probability ``probability`` (Bonferroni)."""
    return -NormalDist().inv_cdf(probability / (2 * max(count, 1)))


def phase_steps(phase: np.ndarray, bridged: Sequence[tuple[int, int]] = (),
                flat: tuple[float, float] | None = None) -> list[tuple[int, float, float]]:
    """The steps of the reference phase beyond its noise (a laser's mode hop: the optical frequency jumps, so
    the phase jumps by ``2 pi tau_ref dnu``): ``(grid index, step rad, sigmas)`` each.

    The lag difference ``phase[i + L] - 2 phase[i] + phase[i - L]`` (:data:`HOP_LAG`) is smooth where the sweep
    is (its curvature times ``L**2``, taken out by a running mean over ``16 L``) and holds a step's height
    ``+-S`` for ``L`` points either side of it. Its noise is read robustly per block (:data:`NOISE_BLOCK`); a
    step is where the residual exceeds the Gaussian threshold of :data:`HOP_PROBABILITY` over the record
    (Bonferroni), its position where the residual's lobes change sign. It is read at every
    :data:`PHASE_OVERSAMPLE`-th grid point (the band's own sampling; a step spans the lag either way).
    Not inside a ``bridged`` range (:func:`bridge_phase`) nor within the running mean's reach of its ends:
    the interpolated phase is smooth, and the measured one beside it, noisy, would read as a step there; the
    blocks that hold a bridge read their noise from the measured phase. ``flat``: the band mask's flat top, in
    radians of ``phase`` per grid point (:func:`flat_top`): no step is taken where the beat lies outside it,
    on the mask's edge, where a change in the beat's chirp rate (a triangle's drive turning the sweep with a
    jump in its acceleration) shifts its filtered phase by a few hundredths of a radian.
    """
    every = PHASE_OVERSAMPLE        # the grid oversamples the band this much: every such point is enough
    lag = HOP_LAG // every
    span = 16 * lag
    if phase.size < 4 * span * every:
        return []
    phase = phase[::every]
    curvature = phase[2 * lag:] - 2 * phase[lag:-lag] + phase[:-2 * lag]
    sums = np.concatenate([[0.0], np.cumsum(curvature)])
    trend = (sums[span:] - sums[:-span]) / span
    residual = curvature[span // 2: span // 2 + trend.size] - trend       # centred at phase index i + lag
    residual = residual[span:-span]                                       # the running mean's ends
    size = np.abs(residual)
    offset = span // 2 + lag + span                                       # residual index 0 in phase indices
    inside = np.zeros(size.size, dtype=bool)                              # the bridges: interpolated, smooth
    for first, stop in bridged:
        inside[max(0, first // every - offset):max(0, -(-stop // every) - offset)] = True
    noise = size.copy()
    if inside.any() and not inside.all():                                 # their blocks read the measured noise
        noise[inside] = np.median(size[~inside])
    block = max(min(NOISE_BLOCK, residual.size), 1)
    sigma = np.maximum(block_medians(noise, block) / 0.6745, HOP_FLOOR_RAD)
    threshold = bonferroni_sigmas(HOP_PROBABILITY, residual.size)
    limit = np.repeat(threshold * sigma, block)[: residual.size]
    above = np.flatnonzero(size > limit)
    if above.size == 0:
        return []
    groups = np.split(above, np.flatnonzero(np.diff(above) > span) + 1)   # a step's echo off the running mean
    found = []
    for group in groups:
        lo, hi = int(group[0]), int(group[-1]) + 1
        peak = lo + int(np.argmax(np.abs(residual[lo:hi])))      # the step, not its echo off the mean
        signs = np.sign(residual[lo:hi])
        flips = np.flatnonzero(np.diff(signs) != 0)
        centre = lo + int(flips[np.argmin(np.abs(flips + lo - peak))]) + 1 if flips.size else peak
        at = (centre + offset) * every
        reach = (span + 2 * lag) * every          # a junction's lobes and their echo off the running mean
        if any(first - reach <= at < stop + reach for first, stop in bridged):
            continue
        if flat is not None:
            i = centre + offset
            a, b = max(i - span, 0), min(i + span, phase.size - 1)
            rate = abs(phase[b] - phase[a]) / (every * (b - a))       # rad per grid point
            if not flat[0] <= rate <= flat[1]:
                continue       # the beat on the mask's edge: a change of its chirp rate shifts its filtered phase
        found.append((at, float(size[peak]), float(threshold * size[peak] / limit[peak])))
    return found


def flat_top(band_hz: tuple[float, float], fs: float, spacing: float) -> tuple[float, float]:
    """The band mask's flat top (:func:`calib.dsp.bands.band_mask`: :data:`calib.dsp.bands.BAND_TAPER` of the
    width rolls off at each edge) for a beat band ``band_hz``, as the reference phase's advance per grid point of
    ``spacing`` raw samples at ``fs`` (what :func:`phase_steps` reads)."""
    lo, hi = band_hz[0] / fs, band_hz[1] / fs
    edge = BAND_TAPER * (hi - lo)
    return 2 * math.pi * spacing * (lo + edge), 2 * math.pi * spacing * (hi - edge)


def before_hop(phase: np.ndarray, steps: list[tuple[int, float, float]], spacing: float, fs: float,
               offset: int) -> tuple[np.ndarray, tuple[dict[str, Any], ...]]:
    """The clock's part before the first mode hop, and the hops (times from the record's start; the first says
    how much of the record the cut leaves out, and whether a later part is longer). Only the first part can be
    calibrated as it stands: the half cycles before a later part are lost in the hop, so its distance could not
    be referred to the sweep's start; a user may crop the capture to a later part (it is then a sweep of its
    own)."""
    cuts = [0] + [i for i, _, _ in steps] + [phase.size]
    lengths = np.diff(cuts)
    end = max(cuts[1] - 2 * HOP_LAG, 0)
    hops = tuple(dict(time_s=(offset + i) * spacing / fs, step_rad=step, sigmas=sigmas) for i, step, sigmas in steps)
    kept = float(end / phase.size)
    note = (f"calibrated on the part before {hops[0]['time_s']:.6g} s ({100 * kept:.3g} % of the clock)"
            + ("; a later part is longer: crop the capture to it to calibrate it as a sweep of its own"
               if int(np.argmax(lengths)) != 0 else ""))
    return phase[:end], (dict(hops[0], kept_fraction=kept, note=note),) + hops[1:]



EDGE_GRID = 8
"""Grid points of a band signal left out next to where its beat vanishes (the band filter's transient)."""
LIT_LEVEL = 0.5
"""A raw reference weaker than this fraction of the beat's RMS is dark (no light): a fly-back, a laser off."""


def sweep_start(reference: np.ndarray, band: BandSignal, first: int,
                phase: np.ndarray) -> tuple[int, float, float]:
    """The grid point the clock starts at, the reference half cycles between the sweep's start and it, and
    their std, given ``first``, where the beat is first present.

    A sweep that starts from rest has a beat too slow for the band before it:
    its phase there is still the sweep's (the band signal's, unwrapped): no
    uncertainty beyond the phase's. A record that starts dark (before the
    light, in a fly-back) has noise there: the sweep starts where the light
    does (:func:`light_onset`), the clock at the first grid point after it
    (the band filter rings a few points ahead of the light), and the half
    cycles between are the beat's rate times that time, uncertain by the
    onset's (:func:`half_cycles_since`).
    """
    if first <= 0:
        return 0, 0.0, 0.0
    spacing = band.spacing
    if is_lit(reference[: max(16, int((first - EDGE_GRID) * spacing))], band):
        return first, float(abs(phase[first] - phase[0]) / np.pi), 0.0
    onset = light_onset(reference, int(first * spacing), spacing)
    start = max(first, int(np.floor(onset / spacing)) + 1)
    return (start, *half_cycles_since(band, start, onset))


def is_lit(stretch: np.ndarray, band: BandSignal) -> bool:
    """Whether the laser is on over a stretch of the raw reference: its RMS above :data:`LIT_LEVEL` of the
    beat's (the band signal's median amplitude over root 2), a beat too slow for the band included."""
    stretch = np.asarray(stretch, dtype=np.float64)
    beat_rms = float(np.median(np.abs(band.values))) / np.sqrt(2)
    return bool(stretch.size) and float(np.std(stretch)) > LIT_LEVEL * beat_rms


def is_dark(channel: np.ndarray, stretch: slice) -> bool:
    """Whether a channel is dark over ``stretch`` of its raw samples: its RMS there below :data:`LIT_LEVEL` of
    its RMS over the record (its beats' light gone, not only one interferometer's)."""
    x = np.asarray(channel[stretch], dtype=np.float64)
    whole = float(np.std(np.asarray(channel, dtype=np.float64)))
    return bool(x.size) and float(np.std(x)) < LIT_LEVEL * whole


def half_cycles_since(band: BandSignal, start: int, onset: float) -> tuple[float, float]:
    """Reference half cycles from raw sample ``onset`` (where the light came on) to grid point ``start``: the
    beat's rate there times that time; and their std, the rate times the onset's
    (:func:`onset_std_samples`)."""
    local = band_phase(band, start, start + 2)
    rate = float(abs(local[1] - local[0]) / band.spacing / np.pi)       # half cycles per raw sample
    return rate * (start * band.spacing - onset), rate * onset_std_samples(band.spacing, rate)


def onset_window(spacing: float) -> int:
    """Raw samples the reference's envelope is averaged over to find where the light comes on: a grid step."""
    return max(4, int(spacing))


def onset_std_samples(spacing: float, rate: float) -> float:
    """The standard uncertainty (raw samples) of :func:`light_onset` on a beat of ``rate`` half cycles per
    raw sample: a bound on how far from where the light came on the averaged envelope crosses half its lit
    level, taken uniform (over sqrt 3; GUM 4.3.7). The bound is the averaging window, or the time over which
    the sampled beat's ``|cos|`` ripples where that is longer (``1 / d``, ``d`` the beat's distance from 0
    or half a cycle per sample: a slow beat's period; near Nyquist, the samples' own beat against it; the
    lit level is read over a few windows of that ripple), and a sample (the rise is a whole sample). A
    bound, not a fit: 1500 plain-numpy onsets at random beats, phases and windows lie within 0.57 of it
    (tests/test_sweeps.py), their median within a twentieth: a wide bound, on a fraction of a nanometre (2 k
    per half cycle of the distance: :meth:`calib.pipeline.preparation.Prepared.start_relative`). Those
    references are 40 dB above their noise; the noise's share of the crossing is not in the bound (at 10 dB
    per sample onsets fall up to 2.2 bounds off: still a nanometre)."""
    f = (rate / 2) % 0.5                                   # cycles per raw sample, folded to [0, 0.5)
    d = min(f, 0.5 - f)
    ripple = 1.0 / d if d > 0 else math.inf
    return (max(onset_window(spacing), ripple) + 1) / math.sqrt(3)


def light_onset(reference: np.ndarray, near: int, spacing: float) -> float:
    """Raw sample where the light comes on: the change point where the reference's envelope rises through half
    its lit level, the rise nearest ``near`` within a few grid steps of it.

    The envelope is ``|reference|`` averaged over a grid step, centred, so a step of the light crosses half its
    level where the light comes on, to a fraction of the beat's period. A rise, not the first lit sample: the
    stretch looked at may reach back over a short fly-back into the sweep before.
    """
    reach = int(64 * spacing)
    lo, hi = max(0, near - reach), min(reference.size, near + reach)
    x = np.abs(np.asarray(reference[lo:hi], dtype=np.float64) - np.mean(reference[near:hi]))
    window = onset_window(spacing)
    envelope = np.convolve(x, np.ones(window) / window, mode="same")
    lit = float(np.median(envelope[-window * 8:])) if envelope.size > window * 8 else float(envelope.max())
    above = envelope > 0.5 * lit
    rises = np.flatnonzero(~above[:-1] & above[1:]) + 1
    if rises.size:
        return float(lo + rises[int(np.argmin(np.abs(lo + rises - near)))])
    first = np.flatnonzero(above)
    return float(lo + (first[0] if first.size else near - lo))


def band_phase(band: BandSignal, start: int = 0, stop: int | None = None) -> np.ndarray:
    """Unwrapped phase (rad) of the band signal's grid points ``start:stop``, carrier included."""
    part = slice(start, stop)
    phase = unwrap(np.angle(band.values[part]))
    first, last, _ = part.indices(band.values.size)
    phase += (2 * np.pi * band.carrier * band.spacing) * np.arange(first, last, dtype=np.float64)   # in place
    return phase


def unwrap(phase: np.ndarray) -> np.ndarray:
    """``numpy.unwrap`` of a phase in ``(-pi, pi]``: the same whole turns added (but at a step of exactly
    pi), counted in integers, so that nothing drifts (numpy's float corrections accumulate over a long record,
    these err only by the rounding of the phase itself), and computed in place."""
    if phase.size < 2:
        return phase.copy()
    turns = np.diff(phase)                     # in place from here: a record-long temporary less each
    turns /= 2 * np.pi
    np.rint(turns, out=turns)
    np.cumsum(turns, out=turns)
    turns *= 2 * np.pi
    out = phase.copy()
    out[1:] -= turns
    return out


DROPOUT_FRACTION = 0.25
"""A beat weaker than this fraction of its median amplitude is absent, for finding the sweeps of a record (the
light's presence; :func:`beat_runs`). Whether its phase can clock across a weak stretch is judged by its SNR
(:func:`phase_floor`)."""
PHASE_SLIP_PROBABILITY = 1e-6
"""The probability, over the whole record, that the noise slips the unwrapped reference phase by a turn where
:func:`phase_floor` bridges a weak stretch: the beat is usable wherever its amplitude keeps the phase noise that
far from a slip, however faint it is against its median (polarisation fading to a few per cent)."""
NUMERIC_FLOOR = 1e-9
"""The band signal's noise is taken as at least this fraction of its median amplitude (rounding, a quantiser)."""


def _beat_extent(amplitude: np.ndarray, spacing: float, fs: float, *,
                 bandwidth: float = 0.0) -> tuple[int, int, list[tuple[int, int]]]:
    """First and last grid points of the beat (its longest unbroken stretch), and the grid ranges inside it
    whose phase must be bridged (:func:`bridge_phase`).

    A sweep starting from rest, or fading out, leaves short weak stretches at
    the ends: they are trimmed. Beat on both sides of a weak stretch longer
    than 1 % of the record is a fade: where its phase stays usable across the
    stretch (:func:`phase_floor`: a polarisation fade to a few per cent on a
    clean reference) the stretch is kept as it is; where it falls below that
    floor, the points below it (and :data:`HOP_LAG` either side) are a bridge.
    """
    starts, stops = beat_runs(amplitude)
    if starts.size == 0:
        raise InputError("the reference beat is missing: no usable clock")
    lengths = stops - starts
    big = lengths > 0.01 * amplitude.size
    big[int(np.argmax(lengths))] = True
    runs = np.flatnonzero(big)                      # in order: the weak stretches lie between consecutive ones
    bridges: list[tuple[int, int]] = []
    if runs.size > 1:
        floor = phase_floor(amplitude, spacing * bandwidth)
        for left, right in zip(runs[:-1], runs[1:]):
            weak = fade_bridge(amplitude, floor, int(stops[left]), int(starts[right]))
            if weak is not None:
                bridges.append((max(weak[0], int(starts[left]) + 1), min(weak[1], int(stops[right]) - 1)))
    return int(starts[runs[0]]), int(stops[runs[-1]]) - 1, bridges


def fade_bridge(amplitude: np.ndarray, floor: np.ndarray, lo: int, hi: int) -> tuple[int, int] | None:
    """Of a weak stretch ``lo:hi`` of the band signal (grid points), what must be bridged: from its first to its
    last point below the phase's ``floor`` (:func:`phase_floor`), and :data:`HOP_LAG` either side; ``None``
    where the phase survives the whole stretch."""
    weak = np.flatnonzero(amplitude[lo:hi] <= floor[lo:hi])
    return (lo + int(weak[0]) - HOP_LAG, lo + int(weak[-1]) + 1 + HOP_LAG) if weak.size else None


def integrated_correlation(r: np.ndarray, reach: int) -> float:
    """``1 + 2 sum_k rho_k`` of a residual series ``r``, its autocorrelation summed over lags ``1..reach``
    until it first turns negative: how many consecutive points hold one independent one's information
    (at least 1)."""
    r = r - r.mean()
    power = float(np.dot(r, r))
    if not power > 0:
        return 1.0
    total = 1.0
    for k in range(1, min(reach, r.size // 4) + 1):
        rho = float(np.dot(r[:-k], r[k:])) / power
        if rho <= 0:
            break
        total += 2 * rho
    return total


BRIDGE_DEGREES = range(2, 9)
"""Degrees of the Legendre series :func:`bridge_phase` chooses among (by BIC) for the sweep's phase around a
bridge."""


def bridge_phase(phase: np.ndarray, lo: int, hi: int, amplitude: np.ndarray, sigma: np.ndarray, *,
                 limits: tuple[int, int] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """``phase`` with the grid points ``lo:hi`` (a fade whose phase may have slipped) interpolated, the whole
    turns after them recounted, and what that cost.

    The sweep's phase on as many points either side (at least 256; within ``limits``, the bridges beside it)
    is fitted with a Legendre series (its degree
    by BIC, :data:`BRIDGE_DEGREES`) and a step at ``hi`` (what the unwrap counted wrong across the fade),
    weighted by each point's phase noise ``sigma / amplitude`` and scaled by the fit's own residuals (a laser's
    frequency noise, which the series cannot follow) and by their correlation from point to point
    (:func:`integrated_correlation`: the grid oversamples the band). The step rounds to whole turns; the
    bridge holds where the probability of the wrong turn is below :data:`PHASE_SLIP_PROBABILITY` and what is
    left over the whole turns is noise (at :data:`HOP_PROBABILITY`: a mode hop during the fade steps the phase
    by ``2 pi tau_ref dnu``), else it raises. Inside, the series (refitted with the step whole); its std there
    (``std_rad``, the largest) and the residuals' (``jitter_rad``) go to the distance's budget
    (:meth:`calib.pipeline.preparation.Prepared.bridge_m`).
    """
    reach = max(hi - lo, 256)
    first, stop = limits or (0, phase.size)
    a, b = max(first, lo - reach), min(stop, hi + reach)
    index = np.r_[a:lo, hi:b]
    if lo - a < 16 or b - hi < 16:
        raise InputError("too little beat either side to carry the phase across")
    x = (index - 0.5 * (a + b)) / (0.5 * (b - a))
    step = (index >= hi).astype(float)
    w = (np.maximum(amplitude[index], 1e-300) / np.maximum(sigma[index], 1e-300)) ** 2
    y = phase[index]
    sw = np.sqrt(w)

    def fit(degree: int) -> tuple[np.ndarray, np.ndarray, float]:
        design = np.column_stack([np.polynomial.legendre.legvander(x, degree), step])
        coef = np.linalg.lstsq(design * sw[:, None], y * sw, rcond=None)[0]
        return coef, design, float(np.sum(w * (y - design @ coef) ** 2))

    coef, design, _ = fit(max(BRIDGE_DEGREES))
    # the band's noise is correlated from one grid point to the next: its integrated autocorrelation time
    # (from the richest fit's weighted residuals) is how many points count as one
    correlation = integrated_correlation(sw * (y - design @ coef), reach=64)
    best: tuple[float, int, np.ndarray, np.ndarray, float] | None = None
    for degree in BRIDGE_DEGREES:
        coef, design, chi2 = fit(degree)
        bic = chi2 / correlation + design.shape[1] * math.log(index.size / correlation)
        if best is None or bic < best[0]:
            best = (bic, degree, coef, design, chi2)
    assert best is not None
    _, degree, coef, design, chi2 = best
    dof = max(index.size - design.shape[1], 1)
    scale = max(chi2 / dof, 1.0) * correlation          # what the series cannot follow counts as noise
    cov = np.linalg.inv((design * w[:, None]).T @ design) * scale
    offset, offset_std = float(coef[-1]), float(math.sqrt(cov[-1, -1]))
    turns = round(offset / (2 * np.pi))
    left = offset - 2 * np.pi * turns
    if offset_std > 0 and math.erfc(abs(left) / offset_std / math.sqrt(2)) < HOP_PROBABILITY:
        raise InputError(f"the phase steps across it by {left:+.3g} rad beyond whole turns "
                         f"({abs(left) / offset_std:.3g} sigma): something stepped it during the fade (a mode hop "
                         "of the laser)")
    slip = math.erfc((np.pi - abs(left)) / offset_std / math.sqrt(2)) if offset_std > 0 else 0.0   # two-sided
    if not slip < PHASE_SLIP_PROBABILITY:
        raise InputError(f"the phase cannot be carried across it (the turns there known to +-{offset_std:.3g} "
                         f"rad, a wrong turn {slip:.2g} likely)")
    out = phase.copy()
    out[hi:] -= 2 * np.pi * turns
    design = design[:, :-1]                              # the step whole: refit the series alone
    y = out[index]
    coef, *_ = np.linalg.lstsq(design * sw[:, None], y * sw, rcond=None)
    cov = np.linalg.inv((design * w[:, None]).T @ design) * scale
    inside = np.polynomial.legendre.legvander((np.arange(lo, hi) - 0.5 * (a + b)) / (0.5 * (b - a)), degree)
    out[lo:hi] = inside @ coef
    std = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", inside, cov, inside), 0.0))
    jitter = float(math.sqrt(max(chi2 / dof, 1.0) / np.median(w)))
    return out, dict(first=lo, stop=hi, degree=degree, std_rad=float(std.max()), jitter_rad=jitter,
                     slip_probability=slip)


def beat_runs(amplitude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grid runs ``[start, stop)`` where the beat is present (above :data:`DROPOUT_FRACTION` of its median)."""
    return _runs(amplitude > DROPOUT_FRACTION * np.median(amplitude))


NOISE_BLOCK = 256
"""Grid points of the blocks the band signal's local noise is read over (:func:`band_noise_sigma`)."""


def band_noise_sigma(amplitude: np.ndarray, width: float = 0.0) -> np.ndarray:
    """The band signal's local noise per component at each grid point: a robust std of its amplitude's
    grid-to-grid steps in blocks of :data:`NOISE_BLOCK` (the beat's own amplitude changes far slower than the
    grid), over ``sqrt(2 (1 - sinc(width)))``: the noise of neighbouring points is correlated by the band
    (``width``: its width in cycles per grid step)."""
    steps = np.abs(np.diff(amplitude, append=amplitude[-1:]))
    correlation = float(np.sinc(width)) if width > 0 else 0.0
    scale = 1.4826 / math.sqrt(2 * max(1 - correlation, 1e-6))
    sigma = scale * local_floor(steps, min(NOISE_BLOCK, max(steps.size, 1)))
    return np.maximum(sigma, NUMERIC_FLOOR * float(np.median(amplitude)))


def phase_floor(amplitude: np.ndarray, width: float = 0.0) -> np.ndarray:
    """The amplitude at each grid point below which the beat's phase may slip (:data:`PHASE_SLIP_PROBABILITY`
    over the record; ``width`` as :func:`band_noise_sigma`'s).

    At amplitude ``a`` and noise ``sigma`` per component the phase noise is ``sigma / a``; the phase of two
    neighbouring grid points (oversampled: less than a quarter turn apart) slips a turn when their noise
    difference, std ``sqrt(2) sigma / a``, exceeds ``pi / 2``. Bonferroni over the record's points."""
    z = bonferroni_sigmas(PHASE_SLIP_PROBABILITY, amplitude.size)
    return 2 * math.sqrt(2) / math.pi * z * band_noise_sigma(amplitude, width)


def _runs(present: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    edges = np.flatnonzero(np.diff(np.concatenate([[False], present, [False]]).astype(np.int8)))
    return edges[0::2], edges[1::2]


def resample_measurement(capture: Capture, *, clock: ClockPhase | None = None,
                         step: int | None = None, skew_s: float = 0.0) -> ReferenceResampled:
    """Stage 1: the measurement sampled at every peak and valley of the reference, or every ``step``-th
    (default: :func:`measurement_step`, from the two channels) with the box sampler over the step.

    ``skew_s``: a known lag of the measurement channel behind the reference (s: a longer cable, a digital
    filter's latency, an ADC's channel delay); the measurement is read that much later
    (:func:`calib.dsp.fourier.shift`, band-limited) before it is resampled. One capture cannot see a skew
    (docs/model.md, section 7)."""
    clock = clock or reference_phase(capture.reference, capture.fs, measurement=capture.measurement)
    skip = int(round(clock.offset * clock.spacing))          # raw samples before the (trimmed) clock
    if not (math.isfinite(skew_s) and abs(skew_s) * capture.fs < capture.n_samples / 4):
        raise InputError(f"channel skew {skew_s} s: it must be finite and under a quarter of the record "
                         f"({capture.n_samples / 4 / capture.fs:.6g} s)")
    measurement = capture.measurement[skip:] if not skew_s else \
        shift(capture.measurement, skew_s * capture.fs)[skip:]
    if step is None:
        step = measurement_step(measurement, clock, capture.fs)
    if not (isinstance(step, (int, np.integer)) and step >= 1):
        raise InputError(f"the resampling step must be a whole number of half cycles >= 1, got {step!r}")
    out = resample(measurement, clock.phase, np.pi * step, phase_spacing=clock.spacing, kind="box")
    if out.values.size < 64:
        raise InputError(f"the reference phase advances by only {out.values.size * step} half cycles: "
                         "no usable sweep in this capture")
    samples = np.asarray(out.values, dtype=np.float64)
    if capture.measurement_scale != 1.0:
        samples *= capture.measurement_scale
    return ReferenceResampled(samples=samples, positions=out.positions + skip, clock=clock,
                              tau_ref_s=capture.reference_delay_s, step=int(step), skew_s=float(skew_s))


SEGMENTS = 256
SEGMENT = 4096
BAND_HOLE = 8
"""Bins below the level that the band may step over: the segments sample a long record's sweep, and a fast
beat moves by more than a bin from one segment to the next (a record of several sweeps)."""


BEAT_KURTOSIS = 2.2
"""Kurtosis of a channel's samples below which a broadband channel is a beat, not noise: a sinusoid of any phase
history has samples of kurtosis 1.5 (the arcsine law), Gaussian noise 3."""


def sample_kurtosis(x: np.ndarray) -> float:
    """Kurtosis (Pearson's, 3 for Gaussian noise) of the samples of ``x``."""
    import scipy.stats

    return float(scipy.stats.kurtosis(np.asarray(x, dtype=np.float64), fisher=False))


def beat_band(reference: np.ndarray) -> tuple[float, float]:
    """Frequencies ``(lo, hi)`` (cycles per sample) of the reference beat.

    From the averaged periodogram of ``SEGMENTS`` Hann-windowed segments
    spread over the record (a swept beat shows each segment's instantaneous
    frequency, so together they cover the sweep): the band is where the
    power stands out of the floor (halfway, in dB, from the floor to the
    peak), widened by an eighth each side. It steps over holes narrower than
    what it spans so far: a fade of the beat leaves one at the frequencies it
    swept through meanwhile (10 bins for a 5 % fade of 60 ms on the test
    bench), where a fixed step of :data:`BAND_HOLE` bins cut the band and
    lost the last 30 % of the sweep.
    """
    length = min(SEGMENT, reference.size)
    power = averaged_power(reference, length, SEGMENTS)
    skip = 4  # DC, offsets and a slow envelope are never the beat
    body = power[skip:]
    if not np.isfinite(body).all() or body.max() <= 0:
        raise InputError("the reference channel is flat: no beat to take the clock from")
    peak = int(np.argmax(body)) + skip
    floor = float(np.percentile(body, 10))  # a beat may cover most of the spectrum: not the median
    level = float(power[peak])
    if level < 100 * floor:
        contrast = f"{10 * np.log10(level / max(floor, 1e-300)):.1f} dB"
        segments = [reference[s:s + length] for s in segment_starts(reference.size, length, SEGMENTS)]
        if sample_kurtosis(np.concatenate(segments)) < BEAT_KURTOSIS:
            raise InputError(
                f"the reference channel's beat is spread over the whole band (its peak only {contrast} over the "
                "floor), yet its samples are those of a sinusoid, not of noise: a beat whose frequency jitters "
                "faster than the sampling can "
                "follow, i.e. laser frequency noise too fast for this reference delay and sampling rate; no usable "
                "clock (sample faster, use a shorter reference delay or a narrower-linewidth laser)")
        raise InputError(
            "the reference channel shows no beat above its noise floor "
            f"(peak {contrast} over the floor): no usable clock")
    above = power > np.sqrt(level * floor)
    lo = hi = peak
    while lo > skip and above[max(skip, lo - max(BAND_HOLE, hi - lo)):lo].any():
        lo -= 1
    while hi + 1 < power.size and above[hi + 1:hi + 1 + max(BAND_HOLE, hi - lo)].any():
        hi += 1
    margin = max(4, (hi - lo) // 8)
    lo, hi = max(1, lo - margin), min(power.size - 2, hi + margin)
    return lo / length, hi / length


def averaged_power(x: np.ndarray, length: int, count: int, *, batch: int = 64) -> np.ndarray:
    """Mean periodogram of ``count`` Hann-windowed segments of ``length`` samples spread evenly over ``x`` (each
    less its mean), transformed ``batch`` at a time. A swept beat shows each segment's instantaneous frequency:
    together they cover the sweep."""
    weights = cast(np.ndarray, window("hann", length, periodic=True))    # not rectangular: weights
    power = np.zeros(length // 2 + 1)
    starts = segment_starts(x.size, length, count)
    for first in range(0, starts.size, batch):
        segments = np.stack([x[s:s + length] for s in starts[first:first + batch]]).astype(np.float64)
        segments -= segments.mean(axis=1, keepdims=True)
        spectra = rfft(segments * weights)
        power += np.sum(spectra.real**2 + spectra.imag**2, axis=0)
    return power / starts.size


def segment_starts(n: int, length: int, count: int) -> np.ndarray:
    """First samples of ``count`` segments of ``length`` spread evenly over ``n`` (fewer when they would overlap)."""
    return np.linspace(0, n - length, max(1, min(count, n // length))).astype(int)


# -- how many half cycles a resampled sample spans ----------------------------------------

STEP_FILL = 0.125
"""Highest frequency (cycles per resampled sample) a step leaves the measurement's beats at: the box
sampler keeps a tone there to 97.4 % (its sinc) and the band four times below the new Nyquist frequency."""
MAX_STEP = 64
MIN_STEP_SAMPLES = 1 << 16
"""A step leaves at least this many resampled samples."""
OCCUPIED_LEVEL = 2.0
"""A bin of the measurement's averaged periodogram holds a beat above this many times its floor (its 10th
percentile): with at least 128 segments averaged, noise alone stays below 1.4 times its mean (8 sigma)."""
STEP_SEGMENT = 1 << 14
STEP_SEGMENTS = 128
"""The second look's segments (2 M samples): a beat shows once ``A**2 / sigma**2 > 6 / STEP_SEGMENT`` in
the raw channel (-38 dB per sample), whatever their number beyond what keeps noise below the level."""


def measurement_step(measurement: np.ndarray, clock: ClockPhase, fs: float) -> int:
    """Reference half cycles per resampled sample: 1 (every peak and valley, the paper's clock) unless every
    beat of the measurement lies far below the resampled Nyquist frequency.

    A reflector at ``f`` cycles per half cycle beats at ``2 f f_ref(t)`` in
    the raw channel, ``f_ref`` the reference's beat frequency. The highest
    raw frequency where the measurement's averaged periodogram stands out of
    its floor (:data:`STEP_SEGMENTS` segments of :data:`STEP_SEGMENT`
    samples, after a first look at 256 of 4096 that settles most records at 1), over
    twice the slowest reference beat, bounds ``f``; the step is the largest
    power of two (at most :data:`MAX_STEP`) that keeps ``step * f`` at most
    :data:`STEP_FILL`. The box sampler over the step is the decimation's
    anti-alias filter (white noise keeps its density in the band). A
    reflector too weak to show in the periodogram aliases back attenuated by
    the box's response: by 17 dB or more into the band the beats occupy,
    by 4 dB or more above it, where :func:`calib.pipeline.preparation.prepare` looks
    for such a peak and then resamples at every half cycle. Only the
    physical inputs decide.
    """
    rate = np.abs(np.diff(clock.phase)) / (np.pi * clock.spacing)      # half cycles per raw sample
    slowest = float(rate.min()) if rate.size else 0.0
    half_cycles = abs(float(clock.phase[-1] - clock.phase[0])) / np.pi
    if not slowest > 0:
        return 1
    cheap = _occupied_top(measurement, SEGMENT, SEGMENTS)      # a first look, 256 short segments
    if _step_for(cheap / slowest, half_cycles) == 1:
        return 1
    length = min(STEP_SEGMENT, measurement.size)
    top = max(cheap, _occupied_top(measurement, length, STEP_SEGMENTS))
    return _step_for(top / slowest, half_cycles)


def _occupied_top(x: np.ndarray, length: int, count: int) -> float:
    """Upper edge (cycles per raw sample) of the highest bin of the averaged periodogram above
    :data:`OCCUPIED_LEVEL` times its floor and within :data:`calib.pipeline.peaks.ALIAS_RANGE_DB` of the strongest
    (a noise-free record's floor is rounding, far below its beats' window leakage; what aliases back from below
    that range is no peak the stepped spectrum keeps: :func:`calib.pipeline.peaks.range_floor`); Nyquist when the
    floor is not finite and positive."""
    power = averaged_power(x, length, count)
    floor = float(np.percentile(power, 10))
    if not (np.isfinite(power).all() and floor > 0):
        return 0.5
    level = max(OCCUPIED_LEVEL * floor, float(power.max()) * 10 ** (-ALIAS_RANGE_DB / 10))
    above = np.flatnonzero(power > level)
    return 0.5 if above.size == 0 else min(0.5, (int(above[-1]) + 1) / length)


def _step_for(top: float, half_cycles: float) -> int:
    """The step for beats up to ``top`` cycles per half cycle over a record of ``half_cycles``."""
    if not top > 0:
        return 1
    step = 2 ** int(math.floor(math.log2(max(1.0, STEP_FILL / top))))
    while step > 1 and half_cycles / step < MIN_STEP_SAMPLES:
        step //= 2
    return int(min(step, MAX_STEP))


# -- the beat band of a long record, blockwise ------------------------------------------

BLOCK = 1 << 16
BLOCK_MARGIN = 1 << 12
BLOCKS_PER_BATCH = 16


def blocked_band_signal(x: np.ndarray, lo: float, hi: float, *, oversample: float = 4.0, taper: float = BAND_TAPER,
                        block: int = BLOCK, margin: int = BLOCK_MARGIN) -> BandSignal:
    """The band ``lo..hi`` (cycles per sample) of a long real signal, decimated, without one long FFT.

    Overlap-save with the same zero-phase mask as :func:`band_signal`, applied
    to blocks of ``block`` samples that overlap by ``2 * margin`` (the mask's
    kernel is far shorter) and are transformed a batch at a time. Each block
    keeps only its band's bins and returns to the time domain on a grid
    ``D = block / grid`` times coarser; block phases are referred to one
    global carrier. The ends are zero-extended (linear, not circular, filtering).
    """
    size = x.shape[0]
    lo_bin, hi_bin = int(math.floor(lo * block)), int(math.ceil(hi * block))
    if not 0 < lo_bin < hi_bin < block // 2:
        raise InputError(f"band {lo:.4g}..{hi:.4g} cycles/sample does not fit blocks of {block} samples")
    width = hi_bin - lo_bin + 1
    decimation = max(1, 2 ** int(math.floor(math.log2(block / (oversample * width)))))
    decimation = min(decimation, margin)
    grid = block // decimation
    hop = block - 2 * margin
    blocks = -(-size // hop)
    carrier = (lo_bin + hi_bin) // 2
    bins = np.arange(lo_bin, hi_bin + 1)
    weights = band_mask(bins, lo_bin, hi_bin, taper) * (2.0 * grid / block)
    slots = (bins - carrier) % grid
    keep = slice(margin // decimation, (margin + hop) // decimation)
    starts = np.arange(blocks) * hop - margin                 # original index of each block's first sample
    rotation = np.exp(-2j * np.pi * carrier * (starts % block) / block)
    out = np.empty((blocks, hop // decimation), dtype=np.complex128)
    placed = np.zeros((BLOCKS_PER_BATCH, grid), dtype=np.complex128)
    with progress(-(-blocks // BLOCKS_PER_BATCH), "reference phase") as bar:
        _extract_blocks(x, starts, block, lo_bin, hi_bin, slots, weights, keep, rotation, placed, out, bar)
    values = out.reshape(-1)[: -(-size // decimation)]
    return BandSignal(values=values, carrier_bin=carrier, n_fft=block, spacing=float(decimation), bins=width)


def _extract_blocks(x: np.ndarray, starts: np.ndarray, block: int, lo_bin: int, hi_bin: int, slots: np.ndarray,
                    weights: np.ndarray, keep: slice, rotation: np.ndarray, placed: np.ndarray, out: np.ndarray,
                    bar: Any) -> None:
    blocks = len(starts)
    for first in range(0, blocks, BLOCKS_PER_BATCH):
        batch = _frames(x, starts[first:first + BLOCKS_PER_BATCH], block)
        spectra = rfft(batch)
        placed[: batch.shape[0]] = 0.0
        placed[: batch.shape[0], slots] = spectra[:, lo_bin:hi_bin + 1] * weights
        values = ifft(placed[: batch.shape[0]])
        out[first:first + batch.shape[0]] = values[:, keep] * rotation[first:first + batch.shape[0], None]
        bar.update()


def _frames(x: np.ndarray, starts: np.ndarray, block: int) -> np.ndarray:
    """Blocks ``x[s : s + block]`` for each start, zero beyond the record; a view when all lie inside."""
    if starts[0] >= 0 and starts[-1] + block <= x.shape[0]:
        hop = int(starts[1] - starts[0]) if len(starts) > 1 else block
        view = x[int(starts[0]):]
        return np.lib.stride_tricks.as_strided(view, shape=(len(starts), block),
                                               strides=(hop * view.strides[0], view.strides[0]), writeable=False)
    out = np.zeros((len(starts), block), dtype=np.float64)
    for row, start in enumerate(starts):
        lo, hi = max(0, int(start)), min(x.shape[0], int(start) + block)
        if hi > lo:
            out[row, lo - int(start):hi - int(start)] = x[lo:hi]
    return out


def optical_sweep(clock: ClockPhase, fs: float, tau_ref_s: float, k: float = 0.0, k2: float = 0.0, *,
                  frame_start: float = 0.0, direction: int = 1) -> tuple[float, float, float]:
    """A sweep's instant, speed and optical frequency as its distance sees them: the time (s, from its
    capture's start) of the clock's start, where the distance is read (the compensated air phase's slope at
    ``n = 0``); the sweep speed ``|d nu / dt|`` (Hz/s: the slope of a line fitted to the optical frequency over
    the clock's central 80 %, clear of a turn's ends; on a sweep whose speed changes, its mean; NaN on a clock
    too short); and how far its start's optical frequency lies above the frame's ``n = 0`` (Hz). The optical
    frequency is the reference's count ``n`` of half cycles (from ``frame_start``, counted ``direction``-wise)
    through the fibre's dispersion, ``n (1 - k n + k2 n**2) / (2 tau_ref)`` (the reference's own delay grows
    with the frequency: 2e-5 over the test bench's sweep)."""
    size = clock.phase.size
    start = clock.offset * clock.spacing / fs

    def optical(n: Any) -> Any:
        return n * (1 - k * n + k2 * n * n) / (2 * tau_ref_s)

    inner = np.arange(size // 10, size - size // 10, max(1, size // 8192))       # a smooth curve: a subset
    if inner.size <= 8:
        return start, math.nan, float(optical(frame_start))
    t = (clock.offset + inner) * clock.spacing / fs
    nu = optical(frame_start + direction * np.abs(clock.phase[inner] - clock.phase[0]) / math.pi)
    t = t - t.mean()
    speed = abs(float(np.dot(t, nu - nu.mean()) / np.dot(t, t)))        # the least-squares line's slope
    return start, speed, float(optical(frame_start))
