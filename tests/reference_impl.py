"""Slow, obvious implementations the fast paths are checked against (scipy's test_czt.py habit)."""

import math

import numpy as np
import scipy.interpolate
import scipy.optimize

from calib.pipeline.separation import START_DEGREE


def dtft(x, freqs, weights=None):
    """Direct DTFT sum, one frequency at a time."""
    x = np.asarray(x) if weights is None else np.asarray(x) * weights
    n = np.arange(x.size)
    return np.array([np.sum(x * np.exp(-2j * np.pi * f * n)) for f in np.atleast_1d(freqs)])


def crossing_positions(phase, step, count):
    """Where the piecewise-linear phase reaches phase[0] + m*step: a root search per crossing."""
    grid = np.arange(phase.size, dtype=float)
    out = []
    for m in range(count):
        level = phase[0] + m * step
        j = 0
        while j + 1 < phase.size and phase[j + 1] < level:
            j += 1
        j = min(j, phase.size - 2)
        out.append(scipy.optimize.brentq(lambda u: np.interp(u, grid, phase) - level, grid[j], grid[j + 1])
                   if phase[j] < level else float(j))
    return np.array(out)


def catmull_rom(signal, position):
    """Catmull-Rom cubic at one position, written out tap by tap."""
    i = int(math.floor(position))
    i = min(max(i, 0), signal.size - 2)
    t = position - i
    taps = [signal[min(max(i + d, 0), signal.size - 1)] for d in (-1, 0, 1, 2)]
    p0, p1, p2, p3 = taps
    return 0.5 * ((2 * p1) + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t**2 + (-p0 + 3 * p1 - 3 * p2 + p3) * t**3)


def peak_of(x, guess, span):
    """True DTFT peak by bounded scalar search on the direct sum."""
    found = scipy.optimize.minimize_scalar(lambda f: -abs(dtft(x, [f])[0]), bounds=(guess - span, guess + span),
                                           method="bounded", options={"xatol": 1e-12 / x.size})
    return found.x, abs(dtft(x, [found.x])[0])


def literal_compensation(y, n_fft, fiber_bin, target_bin, half_bins, k):
    """The paper's method, literally: full-length band-pass, phase operation, modulated clock,
    every-pi resampling (cubic spline), and the peak of the new spectrum.

    Returns (amplitude, air range in units of the end-face range, record length M).
    """
    size = y.size
    spectrum = np.fft.rfft(y, n_fft)

    def band(center, half):
        bins = np.arange(center - half, center + half + 1)
        edge = max(1.0, 0.125 * bins.size)
        distance = np.minimum(bins - bins[0], bins[-1] - bins) + 0.5
        mask = np.where(distance >= edge, 1.0, 0.5 - 0.5 * np.cos(np.pi * distance / edge))
        full = np.zeros(n_fft, dtype=complex)
        full[bins] = spectrum[bins] * mask
        return (2 * np.fft.ifft(full))[:size]

    z_fib, z_tgt = band(fiber_bin, half_bins[0]), band(target_bin, half_bins[1])
    z_air = z_tgt * np.conj(z_fib) / np.abs(z_fib)
    phase = np.unwrap(np.angle(z_fib))
    phase -= phase[0]
    n = np.arange(size, dtype=float)
    psi = phase * (1 - k * n)
    count = int(psi[-1] // np.pi) + 1
    at = np.interp(np.pi * np.arange(count), psi, n)
    spline = scipy.interpolate.CubicSpline(n, z_air)
    w = spline(at)
    guess = (target_bin - fiber_bin) / (2 * fiber_bin)  # cycles per every-pi sample
    coarse = np.abs(np.fft.fft(w, 8 * count))
    lo, hi = int((guess - 30 / count) * 8 * count), int((guess + 30 / count) * 8 * count)
    best = (lo + int(np.argmax(coarse[lo:hi]))) / (8 * count)
    f, a = peak_of(w, best, 1 / count)
    return a / count, 2 * f, count


def fisher_covariance(*, size, order, kappa, carrier, range_per_cycle_m, phase_var_fiber, phase_var_target,
                      clock, weights=None, start_degree=START_DEGREE):
    """calib.pipeline.uncertainty.fisher_covariance with every least-squares row formed over the whole record:
    ``P_X = (B_X^T W B_X)^-1 B_X^T W`` as an explicit (columns, N) matrix, and the covariance as sums over n."""
    x = np.arange(size, dtype=float) / size
    basis = np.vander(x, max(order + 1, start_degree) + 1, increasing=True)
    w = np.ones(size) if weights is None else np.asarray(weights, dtype=float)

    def rows(columns):
        b = basis[:, columns]
        return np.linalg.solve(b.T @ (w[:, None] * b), (w[:, None] * b).T)

    deg = order + 1
    fit, line, start = rows(list(range(deg + 1))), rows([0, 1]), rows(list(range(start_degree + 1)))
    pr = 2 * math.pi * carrier
    to_range = range_per_cycle_m / (2 * math.pi) / size
    end_face = clock == "end-face"
    zero = np.zeros(size)
    rows_t = [-fit[2] / (pr * size**2)]
    rows_f = [(1 + kappa) * fit[2] / (pr * size**2) if end_face else zero]
    if order == 2:
        rows_t.append(fit[3] / (pr * size**3))
        rows_f.append(-(1 + kappa) * fit[3] / (pr * size**3) if end_face else zero)
    rows_t.append(fit[1] * to_range)
    rows_f.append((-(1 + kappa) * fit[1] + kappa * start[1]) * to_range if end_face else -line[1] * to_range)
    a_t, a_f = np.array(rows_t), np.array(rows_f)
    return phase_var_target * a_t @ a_t.T + phase_var_fiber * a_f @ a_f.T
