"""The distance spectrum of the reference-resampled record: windows, normalised amplitude, FFT settings.

Frequencies are in cycles per sample of the sequence at hand. On the
reference-resampled axis ``R = f * c * tau_ref`` (docs/model.md, section 2).
:func:`distance_spectrum` is the stage's entry: the zero-padded transform of
the record, and its normalised amplitude in the window asked for, from which
peaks are identified (:mod:`calib.pipeline.peaks`) and bands cut (:mod:`calib.pipeline.separation`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, cast

import numpy as np

from calib.core.errors import check_choice

from .fourier import fast_length, rfft

if TYPE_CHECKING:
    import numpy.typing as npt

WINDOWS = ("rectangular", "hann", "hamming", "blackman", "blackmanharris", "flattop")
ZERO_PAD = 1.25
"""Resampled measurement zero-padded by this factor: room for the band-pass kernels' tails."""
NOISE_WINDOW = "blackmanharris"
"""Window of the spectrum the noise is read from: sidelobes 92 dB down, so that strong peaks' leakage is not
counted as noise (a rectangular window's sidelobes, falling as 1/d, lie above the noise of a 10 dB target
hundreds of bins away)."""


# -- windows ---------------------------------------------------------------------------

COSINE_SUMS = {
    "hann": (0.5, 0.5),
    "hamming": (0.54, 0.46),
    "blackman": (0.42, 0.50, 0.08),
    "blackmanharris": (0.35875, 0.48829, 0.14128, 0.01168),
    "flattop": (0.21557895, 0.41663158, 0.277263158, 0.083578947, 0.006947368),
}
"""Every window but the rectangular is a cosine sum ``sum_k a_k cos(k x)``, ``x`` from ``-pi`` to ``pi``
over the record: ``scipy.signal.windows``' definitions (the test compares the weights with
``scipy.signal.get_window``)."""


def window(name: str, size: int, *, periodic: bool = False) -> np.ndarray | None:
    """Window weights, symmetric (``periodic``: of ``size + 1`` points less the last, for spectral
    estimation); ``None`` for the rectangular window (the paper's choice).

    Computed here rather than by ``scipy.signal``, whose import (with
    ``scipy.stats``) would be a large part of a fresh process's first
    calibration (docs/benchmarks.md): the cosine sum is a polynomial in
    ``c = cos x`` (``cos k x`` is the Chebyshev polynomial ``T_k(c)``),
    evaluated by Horner's rule in place.
    """
    check_window(name)
    if name == "rectangular":
        return None
    if size <= 1:
        return np.ones(size)
    points = size + 1 if periodic else size
    c = np.cos(np.linspace(-np.pi, np.pi, points))
    power = np.polynomial.chebyshev.cheb2poly(COSINE_SUMS[name])       # increasing powers of c
    out = np.full(points, power[-1])
    for coefficient in power[-2::-1]:
        out *= c
        out += coefficient
    return out[:size] if periodic else out


def check_window(name: str) -> None:
    """Refuse a window name not in :data:`WINDOWS`."""
    check_choice(name, WINDOWS, "window")


@functools.cache
def _sidelobe_table(name: str) -> tuple[np.ndarray, int, int]:
    size, zoom = 1024, 32
    w = np.ones(size) if name == "rectangular" else cast(np.ndarray, window(name, size))  # not rectangular: weights
    mag = np.abs(np.fft.rfft(w, size * zoom))
    mag /= mag[0]
    half = mag.size
    envelope = np.maximum.accumulate(mag[::-1])[::-1]  # max of |W| at this distance or farther
    return envelope, zoom, half


def sidelobe_envelope(name: str, distance_bins: npt.ArrayLike) -> np.ndarray:
    """Upper bound on the window's relative spectrum at ``distance_bins`` from its peak or farther."""
    envelope, zoom, half = _sidelobe_table(name)
    d = np.abs(np.asarray(distance_bins, dtype=float))
    last = (half - 1) / zoom / 2
    idx = np.minimum((d * zoom).astype(int), half - 1)
    return np.where(d <= last, envelope[idx], envelope[int(last * zoom)] * last / np.maximum(d, last))


def amplitude_spectrum(spectrum: np.ndarray, weights_sum: float) -> np.ndarray:
    """Normalised one-sided amplitude: a real tone ``A cos`` reads ``~A`` at its bin."""
    return np.abs(spectrum) * (2.0 / weights_sum)


@dataclass(frozen=True)
class DistanceSpectrum:
    """The zero-padded spectrum of a record and its normalised amplitude.

    Attributes
    ----------
    samples : numpy.ndarray
        The record ``y`` (``N`` samples).
    spectrum : numpy.ndarray (complex)
        ``rfft(y, n_fft)``, rectangular window: what bands are cut from.
    amplitude : numpy.ndarray
        Normalised amplitude in ``window`` (a tone ``A cos`` reads ``~A``): what peaks are found on.
    noise_amplitude : numpy.ndarray
        Amplitude in :data:`NOISE_WINDOW`, normalised so that white noise reads the mean square it has in the
        rectangular window, ``4 sigma**2 / N``: what the noise is read from
        (:func:`calib.pipeline.uncertainty.noise_power`).
    n_fft : int
    window : str
    weights : numpy.ndarray or None
        The window's weights over the record (``None``: rectangular).
    """

    samples: np.ndarray
    spectrum: np.ndarray
    amplitude: np.ndarray
    noise_amplitude: np.ndarray
    n_fft: int
    window: str
    weights: np.ndarray | None

    @property
    def size(self) -> int:
        """Samples of the record, ``N``."""
        return int(self.samples.size)


def distance_spectrum(y: np.ndarray, window_name: str = "rectangular", *,
                      zero_pad: float = ZERO_PAD) -> DistanceSpectrum:
    """Spectrum of the record ``y`` zero-padded by ``zero_pad`` (to a fast length), and its normalised amplitude."""
    size = y.size
    n_fft = fast_length(int(math.ceil(zero_pad * size)), real=True)
    spectrum = rfft(y, n_fft)
    weights = window(window_name, size)
    if weights is None:
        amplitude = amplitude_spectrum(spectrum, float(size))
    else:
        amplitude = amplitude_spectrum(rfft(y * weights, n_fft), float(weights.sum()))
    quiet = cast(np.ndarray, window(NOISE_WINDOW, size))   # not rectangular: weights
    noise = amplitude_spectrum(rfft(y * quiet, n_fft),
                               math.sqrt(size * float(np.sum(quiet * quiet))))
    return DistanceSpectrum(samples=y, spectrum=spectrum, amplitude=amplitude, noise_amplitude=noise, n_fft=n_fft,
                            window=window_name, weights=weights)
