"""Band separation and the phase operation (docs/model.md, section 4, steps 3 and 4).

Each of the two peaks (fibre end face, target) is cut out of the spectrum of
the reference-resampled measurement by a zero-phase (linear-phase, delay
removed) band-pass, giving analytic signals ``z_fib(n)`` and ``z_tgt(n)``.
Both are kept decimated at baseband on one coarse grid (a band of a few
hundred bins needs a few thousand points, not a million).

The phase operation removes the end face's phase from the target:
``z_air = z_tgt * conj(z_fib) / |z_fib|`` has the phase
``pi*(tau_air/tau_ref)*n*(1 - k*n)`` of the air path alone. Dividing by
``|z_fib|`` removes only the end face's phase, so the air signal keeps the
target's amplitude and its noise stays additive and white.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from calib.core.errors import InputError
from calib.dsp.bands import BandSignal, band_signal, phase_fit, tone_spectrum
from calib.dsp.fourier import fast_length

MAX_HALF_WIDTH_BINS = 128
"""Default cap on each band's half width (bins of the unpadded spectrum).

Edge transients of the band-pass shorten the record by ~``N / W`` samples at
each end: a wider band leaves the peak closer to the end face's width, but the
output record, and each evaluation, grows with W (docs/benchmarks.md).
"""
MIN_HALF_WIDTH_BINS = 8
START_DEGREE = 4
"""Degree of the polynomial of the end-face phase whose slope at ``n = 0`` is the end-face clock's scale
(:meth:`Separated.fiber_start_frequency`). A delay fibre unlike the reference leaves ``n**2`` (and ``n**3``
with beta3); a drifting reference leaves ``a n t(n)``, which a nonlinear sweep makes more than cubic. A lower
degree biases the scale under drift, each higher one costs precision: 4 is the compromise (docs/benchmarks.md,
figures behind the defaults)."""
START_EXCESS_THRESHOLD = 3.84
"""The move of the start frequency with one more degree is model error when its square exceeds this many times
its variance (chi-squared with one degree of freedom, p < 0.05). Counting any positive excess
(``shift**2 - noise > 0``) would put a noise-sized systematic term on many clean captures and overstate their
std (docs/benchmarks.md)."""
GRID_OVERSAMPLE = 4.0


@dataclass(frozen=True)
class Separated:
    """End-face and air signals on one coarse grid.

    Attributes
    ----------
    fiber : BandSignal
        End-face band ``z_fib`` (baseband at ``fiber.carrier``).
    target : BandSignal
        Target band ``z_tgt`` (baseband at ``target.carrier``).
    air : numpy.ndarray
        ``z_air`` at baseband, carrier :attr:`air_carrier`.
    fiber_phase : numpy.ndarray
        Unwrapped end-face phase on the grid with its value at ``n = 0``
        removed (rad).
    size : int
        Number of reference-resampled samples ``N`` (valid grid: ``n <= N-1``).
    half_widths_bins : tuple of float
        Half widths of the end-face and target bands (bins of ``N``).
    """

    fiber: BandSignal
    target: BandSignal
    air: np.ndarray
    fiber_phase: np.ndarray
    size: int
    half_widths_bins: tuple[float, float]

    @property
    def spacing(self) -> float:
        """Grid step (reference-resampled samples)."""
        return self.fiber.spacing

    @property
    def positions(self) -> np.ndarray:
        """Grid positions (reference-resampled samples)."""
        return self.fiber.positions

    @property
    def air_carrier(self) -> float:
        """Carrier of ``z_air`` (cycles per reference-resampled sample)."""
        return self.target.carrier - self.fiber.carrier

    @property
    def valid_points(self) -> int:
        """Grid points up to sample ``N - 1`` and the two past it that cubic reads need."""
        return min(self.air.size, int(math.floor((self.size - 1) / self.spacing)) + 3)

    def fiber_phase_at(self, n: float | np.ndarray) -> np.ndarray:
        """End-face phase at sample positions ``n`` (linear between grid points)."""
        return np.interp(n, self.positions, self.fiber_phase)

    def fiber_start_frequency(self, degree: int = START_DEGREE) -> float:
        """End-face frequency at the sweep start ``n = 0`` (cycles per sample), from a polynomial fit of its phase.

        A pure tone's is its peak's; an end face chirped by a drifting reference
        or a delay fibre unlike the reference has its peak at the record's mean
        frequency, ``1 + a T`` (drift) or ``1 + eps k N`` (fibres) of the start's,
        where ``tau_ref`` is known: 2e-6 of 6.5 m is 13 um.
        """
        coef, _ = phase_fit(self.fiber, self.size, degree=degree)     # at baseband
        return float(self.fiber.carrier + coef[1] / (2 * np.pi * self.size))

    def fiber_start_frequency_std(self, degree: int = START_DEGREE) -> float:
        """Standard deviation of :meth:`fiber_start_frequency` from the fit's noise (cycles per sample)."""
        _, cov = phase_fit(self.fiber, self.size, degree=degree)
        return float(math.sqrt(max(cov[1, 1], 0.0)) / (2 * np.pi * self.size))

    def fiber_start_excess(self, degree: int = START_DEGREE) -> float:
        """How far the start frequency moves with one more degree, beyond the noise of that move (relative).

        The fits are nested: the difference of their slopes at ``n = 0`` has
        the variance of the difference of theirs. What exceeds it is model
        error (a drift stronger than the degree follows): a systematic part of
        the end-face clock's scale, as a fraction of the start frequency,
        counted when the move is significant (:data:`START_EXCESS_THRESHOLD`).
        """
        fits = [phase_fit(self.fiber, self.size, degree=d) for d in (degree, degree + 1)]
        shift = fits[0][0][1] - fits[1][0][1]
        noise = max(fits[1][1][1, 1] - fits[0][1][1, 1], 0.0)
        if not shift**2 > START_EXCESS_THRESHOLD * noise:
            return 0.0
        excess = math.sqrt(shift**2 - noise) / (2 * np.pi * self.size)
        return float(excess / self.fiber_start_frequency(degree))


def default_half_width(own_bin: int, other_bins: Iterable[int], zoom: float) -> float:
    """Band half width (bins of ``N``) around ``own_bin``: 0.45 of the distance to the nearest of
    ``other_bins`` (bins of the padded spectrum, ``zoom`` per bin of ``N``), at most :data:`MAX_HALF_WIDTH_BINS`."""
    gaps = [abs(int(own_bin) - int(b)) / zoom for b in other_bins if int(b) != int(own_bin)]
    return min([MAX_HALF_WIDTH_BINS] + [0.45 * g for g in gaps])


def separate(spectrum: np.ndarray, n_fft: int, size: int, fiber_bin: int, target_bin: int, *,
             neighbours_bins: Iterable[int] = (), half_width_bins: float | None = None,
             fiber_tone: tuple[float, complex] | None = None) -> Separated:
    """Cut the end face and the target out of ``spectrum = rfft(y, n_fft)`` and form ``z_air``.

    Parameters
    ----------
    spectrum : numpy.ndarray
        One-sided spectrum of the reference-resampled measurement, zero-padded to ``n_fft``.
    size : int
        Length ``N`` of the resampled measurement.
    fiber_bin, target_bin : int
        Peak bins (of ``n_fft``) of the end face and the target.
    neighbours_bins : sequence of int
        Bins of every other detected peak: each band stops short of its neighbours.
    half_width_bins : float, optional
        Band half width in bins of ``N``; default: 0.45 of the distance to the
        nearest other peak, at most :data:`MAX_HALF_WIDTH_BINS`.
    fiber_tone : (float, complex), optional
        The fitted end face ``Re(c exp(2j pi f n))``: its spectrum is taken out
        of the target's band, so the end face's sidelobes leave no tail there
        (what matters for a target close behind it).
    """
    zoom = n_fft / size
    others = sorted(set(int(b) for b in neighbours_bins) | {int(fiber_bin), int(target_bin)})
    others += [0, spectrum.size - 1]  # the DC and Nyquist ends bound a band too
    if half_width_bins is None:
        widths = [default_half_width(own, others, zoom) for own in (fiber_bin, target_bin)]
    else:
        widths = [float(half_width_bins)] * 2
    if min(widths) < MIN_HALF_WIDTH_BINS:
        raise InputError(
            f"the end face and the target (or a neighbouring peak) are only {2 * min(widths) / 0.45:.0f} bins "
            f"apart: too close to separate (need > {2 * MIN_HALF_WIDTH_BINS / 0.45:.0f} bins, "
            f"{MIN_HALF_WIDTH_BINS} bins half width per band)")
    half = [int(math.floor(w * zoom)) for w in widths]
    grid = fast_length(int(math.ceil(GRID_OVERSAMPLE * 2 * (half[0] + half[1] + 2))))
    fiber = band_signal(spectrum, n_fft, fiber_bin - half[0], fiber_bin + half[0], size=grid)
    subtract = None
    if fiber_tone is not None:
        subtract = functools.partial(tone_spectrum, fiber_tone[0], fiber_tone[1], size, n_fft)
    target = band_signal(spectrum, n_fft, target_bin - half[1], target_bin + half[1], size=grid, subtract=subtract)
    magnitude = np.abs(fiber.values)
    floor = 1e-9 * magnitude.max()
    unit = np.where(magnitude > floor, np.conj(fiber.values) / np.maximum(magnitude, floor), 0.0)
    air = target.values * unit
    phase = np.unwrap(np.angle(fiber.values)) + 2 * np.pi * fiber.carrier * fiber.positions
    phase = phase - phase[0]
    return Separated(fiber=fiber, target=target, air=air, fiber_phase=phase, size=int(size),
                     half_widths_bins=(half[0] / zoom, half[1] / zoom))
