"""Band signals: a band of a one-sided spectrum as a decimated analytic signal at baseband.

The band-pass is zero-phase: the band's bins are kept untouched in the
middle and roll off with a raised cosine at its edges, so the kernel is short
and the content near the band's centre is exact. Used to cut the end face and
the targets out of the distance spectrum (:mod:`calib.pipeline.separation`), to test a
peak for chirp (:mod:`calib.pipeline.peaks`), and, blockwise, to follow the reference
beat (:mod:`calib.pipeline.reference`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from calib.core.errors import InputError

from .fourier import fast_length, ifft

if TYPE_CHECKING:
    import numpy.typing as npt


class BandSignal(NamedTuple):
    """A band of a one-sided spectrum as a decimated analytic signal at baseband.

    ``values[j] = z(j * spacing) * exp(-2j*pi*carrier*j*spacing)``, where ``z``
    is the analytic signal of the band (a real tone ``A cos`` gives ``|z| = A``).

    Attributes
    ----------
    values : numpy.ndarray (complex)
    carrier_bin : int
        Demodulation frequency in bins of ``n_fft``.
    n_fft : int
        Transform length of the spectrum (the signal zero-padded to it).
    spacing : float
        Grid step in samples of the signal, ``n_fft / values.size``.
    bins : int
        Width of the band (bins of ``n_fft``): its independent samples over ``n`` samples of the signal are
        ``bins * n / n_fft`` (the grid oversamples it).
    """

    values: np.ndarray
    carrier_bin: int
    n_fft: int
    spacing: float
    bins: int = 0

    @property
    def carrier(self) -> float:
        """Demodulation frequency (cycles per sample)."""
        return self.carrier_bin / self.n_fft

    @property
    def positions(self) -> np.ndarray:
        """Grid positions in samples of the signal, ``j * spacing``."""
        return np.arange(self.values.size) * self.spacing


def phase_fit(band: BandSignal, size: int, degree: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least-squares polynomial of the unwrapped baseband phase of ``band``, in ``x = n / N``.

    Only grid points up to ``N - 1 = size - 1`` count; weights ``|z|**2`` (the
    band-pass transients at the ends weigh little). Returns the coefficients
    ``c[0] + c[1] x + ...`` (rad) and their covariance, the phase noise
    estimated from the fit's residuals. The grid oversamples the band (its
    neighbouring points are not independent): the covariance is scaled by the
    grid points per independent sample of the band (:attr:`BandSignal.bins`).
    """
    inside = band.positions <= size - 1
    z, x = band.values[inside], band.positions[inside] / size
    weights = np.abs(z) ** 2
    phase = np.unwrap(np.angle(z))
    basis = np.vander(x, degree + 1, increasing=True)
    gram = basis.T @ (weights[:, None] * basis)
    coef = np.linalg.solve(gram, basis.T @ (weights * phase))
    residual = phase - basis @ coef
    independent = band.bins * (1 - BAND_TAPER) * size / band.n_fft if band.bins else x.size
    variance = float(np.sum(weights * residual**2) / max(1, x.size - degree - 1))
    return coef, variance * max(1.0, x.size / independent) * np.linalg.inv(gram)


BAND_TAPER = 0.125
"""Fraction of a band's width over which each edge of its mask rolls off."""


def band_mask(bins: np.ndarray, lo: int, hi: int, taper: float = BAND_TAPER) -> np.ndarray:
    """Zero-phase band-pass weights on ``bins``: 1 inside ``lo..hi``, raised-cosine edges over ``taper`` of the
    width."""
    width = hi - lo + 1
    edge = max(1.0, taper * width)
    distance = np.minimum(bins - lo, hi - bins) + 0.5
    return np.where(distance >= edge, 1.0, 0.5 - 0.5 * np.cos(np.pi * np.clip(distance, 0, None) / edge))


def band_signal(spectrum: np.ndarray, n_fft: int, lo: int, hi: int, *, oversample: float = 4.0,
                size: int | None = None, taper: float = BAND_TAPER,
                subtract: Callable[[np.ndarray], np.ndarray] | None = None) -> BandSignal:
    """Zero-phase band-pass of bins ``lo..hi`` of ``spectrum = rfft(x, n_fft)``, decimated.

    The band keeps its bins untouched in the middle and rolls off with a
    raised cosine over a fraction ``taper`` of its width at each edge, so the
    filter kernel is short and the band's content near its centre is exact.
    ``subtract(bins)``, if given, is removed from those bins first (a known
    neighbour's spectrum: its sidelobes then leave no tail in the band).
    """
    lo, hi = int(lo), int(hi)
    if not 0 < lo < hi < len(spectrum):
        raise InputError(f"band {lo}..{hi} does not fit a spectrum of {len(spectrum)} bins")
    width = hi - lo + 1
    size = int(size or fast_length(int(math.ceil(oversample * width))))
    if size < width:
        raise InputError(f"band of {width} bins does not fit a grid of {size} points")
    carrier = (lo + hi) // 2
    bins = np.arange(lo, hi + 1)
    placed = np.zeros(size, dtype=np.complex128)
    content = spectrum[lo:hi + 1] if subtract is None else spectrum[lo:hi + 1] - subtract(bins)
    placed[(bins - carrier) % size] = content * band_mask(bins, lo, hi, taper)
    values = ifft(placed) * (2.0 * size / n_fft)
    return BandSignal(values=values, carrier_bin=carrier, n_fft=int(n_fft), spacing=n_fft / size, bins=width)


def tone_spectrum(frequency: float, phasor: complex, size: int, n_fft: int, bins: npt.ArrayLike) -> np.ndarray:
    """``rfft`` bins of the real tone ``Re(phasor * exp(2j pi f n))``, ``n = 0 .. size-1``, zero-padded to ``n_fft``.

    Both the tone and its image: ``(c/2) D(b/n_fft - f) + (conj(c)/2) D(b/n_fft + f)``
    with the Dirichlet sum ``D(x) = sum_n exp(-2j pi x n)``.
    """
    def dirichlet(x: npt.ArrayLike) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        denominator = np.sin(np.pi * x)
        safe = np.where(np.abs(denominator) > 1e-300, denominator, 1.0)
        ratio = np.where(np.abs(denominator) > 1e-300, np.sin(np.pi * x * size) / safe, float(size))
        return np.exp(-1j * np.pi * x * (size - 1)) * ratio

    b = np.asarray(bins, dtype=float) / n_fft
    return 0.5 * phasor * dirichlet(b - frequency) + 0.5 * np.conj(phasor) * dirichlet(b + frequency)
