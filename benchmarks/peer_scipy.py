"""The peer: the paper's method as a careful user would write it with plain NumPy/SciPy.

Kept here as the baseline of the benchmark suite, deliberately independent of
``calib``'s internals (it reads a :class:`calib.Capture` and nothing else):

1. Hilbert phase of the whole reference (``scipy.signal.hilbert``), unwrapped;
   the measurement read at every peak and valley with a cubic spline
   (``scipy.interpolate.CubicSpline``) through all its samples;
2. the distance spectrum (rectangular window), the two farthest strong peaks
   (``scipy.signal.find_peaks``) as end face and target;
3. zero-phase band-pass of each (FFT mask), analytic signals (Hilbert), phase
   operation ``z_tgt * conj(z_fib)``;
4. for every coefficient of a grid: the modulated clock
   ``phase_fib * (1 - k n)``, the air signal read at every ``pi`` of it (cubic
   spline), a full 8x zero-padded FFT, the peak by parabolic interpolation;
5. the best grid point (the paper's criterion: the highest peak).
"""

from __future__ import annotations

import time

import numpy as np
import scipy.fft
import scipy.interpolate
import scipy.signal

C = 299_792_458.0
ZERO_PAD = 8


def _peak(magnitude, lo, hi):
    """Parabolic interpolation of the largest bin in ``lo..hi``: (fractional bin, height)."""
    i = lo + int(np.argmax(magnitude[lo:hi]))
    a, b, c = magnitude[i - 1], magnitude[i], magnitude[i + 1]
    shift = 0.5 * (a - c) / (a - 2 * b + c)
    return i + shift, b - 0.25 * (a - c) * shift


def _fwhm(magnitude, center, height):
    """Half-maximum width (bins) by linear interpolation walking out from ``center``."""
    half = height / 2
    i = int(round(center))
    right = i
    while right + 1 < magnitude.size and magnitude[right + 1] >= half:
        right += 1
    left = i
    while left > 0 and magnitude[left - 1] >= half:
        left -= 1
    r = right + (magnitude[right] - half) / (magnitude[right] - magnitude[right + 1])
    l_ = left - (magnitude[left] - half) / (magnitude[left] - magnitude[left - 1])
    return r - l_


class PeerPipeline:
    """The one-off stages (1-3) of the plain-SciPy method; :meth:`evaluate` is step 4 for one ``k``."""

    def __init__(self, capture):
        tau_ref = capture.reference_delay_s
        reference = np.asarray(capture.reference, dtype=float)
        measurement = np.asarray(capture.measurement, dtype=float)
        t = np.arange(reference.size, dtype=float)
        phase = np.unwrap(np.angle(scipy.signal.hilbert(reference - reference.mean())))
        if phase[-1] < phase[0]:
            phase = -phase
        count = int((phase[-1] - phase[0]) // np.pi) + 1
        at = np.interp(phase[0] + np.pi * np.arange(count), phase, t)
        y = scipy.interpolate.CubicSpline(t, measurement)(at)
        del phase, t
        self.size = y.size
        self.range_per_cycle = C * tau_ref
        spectrum = np.fft.rfft(y)
        magnitude = np.abs(spectrum) * 2 / y.size
        peaks, _ = scipy.signal.find_peaks(magnitude, height=0.05 * magnitude[8:].max(), distance=64)
        peaks = peaks[peaks > 8]
        fiber_bin, target_bin = int(peaks[-2]), int(peaks[-1])
        padded = np.abs(np.fft.rfft(y, ZERO_PAD * y.size)) * 2 / y.size
        f_bin, f_height = _peak(padded, ZERO_PAD * fiber_bin - ZERO_PAD, ZERO_PAD * fiber_bin + ZERO_PAD)
        t_bin, t_height = _peak(padded, ZERO_PAD * target_bin - ZERO_PAD, ZERO_PAD * target_bin + ZERO_PAD)
        self.fiber_range_m = f_bin / (ZERO_PAD * y.size) * self.range_per_cycle
        self.reference_fwhm_m = _fwhm(padded, f_bin, f_height) / (ZERO_PAD * y.size) * self.range_per_cycle
        self.uncompensated_distance_m = (t_bin - f_bin) / (ZERO_PAD * y.size) * self.range_per_cycle
        half = max(8, (target_bin - fiber_bin) // 3)

        def analytic(center):
            masked = np.zeros_like(spectrum)
            masked[center - half:center + half + 1] = spectrum[center - half:center + half + 1]
            return scipy.signal.hilbert(np.fft.irfft(masked, y.size))

        z_fib, z_tgt = analytic(fiber_bin), analytic(target_bin)
        self.z_air = z_tgt * np.conj(z_fib)
        self.fiber_phase = np.unwrap(np.angle(z_fib))
        self.fiber_phase -= self.fiber_phase[0]
        self.n = np.arange(y.size, dtype=float)
        self.spline = scipy.interpolate.CubicSpline(self.n, self.z_air)
        self.expected = (target_bin - fiber_bin) / (2.0 * fiber_bin)   # cycles per every-pi sample

    def evaluate(self, k):
        """Peak height, air range (m) and FWHM (m) of the compensated spectrum at ``k``."""
        psi = self.fiber_phase * (1 - k * self.n)
        count = int(psi[-1] // np.pi) + 1
        w = self.spline(np.interp(np.pi * np.arange(count), psi, self.n))
        magnitude = np.abs(np.fft.fft(w, ZERO_PAD * count)) / count
        center = int(self.expected * ZERO_PAD * count)
        reach = 40 * ZERO_PAD
        b, height = _peak(magnitude, center - reach, center + reach)
        f = b / (ZERO_PAD * count)
        width = _fwhm(magnitude, b, height) / (ZERO_PAD * count)
        return height, 2 * f * self.fiber_range_m, 2 * width * self.fiber_range_m


def peer_calibrate(capture, coefficients) -> dict:
    """The whole plain-SciPy calibration over a grid of coefficients; the best grid point wins."""
    start = time.perf_counter()
    pipeline = PeerPipeline(capture)
    prepared = time.perf_counter() - start
    rows = [(k, *pipeline.evaluate(k)) for k in coefficients]
    k, height, distance, fwhm = max(rows, key=lambda r: r[1])
    return {"coefficient": k, "distance_m": distance, "fwhm_m": fwhm, "reference_fwhm_m": pipeline.reference_fwhm_m,
            "nfev": len(rows), "elapsed_s": time.perf_counter() - start, "prepare_s": prepared,
            "uncompensated_distance_m": pipeline.uncompensated_distance_m}
