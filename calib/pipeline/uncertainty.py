"""Uncertainty of a calibration: noise level, and the Fisher covariance of (k, [k2], distance).

The model (docs/model.md, sections 4 and 6): after reference resampling the data
are white Gaussian noise of variance ``sigma**2`` per sample plus an end-face
tone ``A_f cos(2 pi f_f n + phi_f)`` and a target whose phase is
``2 pi f_f n + pi r n (1 - k n [+ k2 n**2]) + phi_t`` (``r = tau_air/tau_ref``).
With amplitudes and phases maximised out, the log-likelihood is the sum of the
two peaks' squared amplitudes over the noise power of a normalised spectrum
(Bretthorst 1988), and at the optimum its curvature is the Fisher information
of that joint model.

At high SNR every estimator here is linear in the phase noise of the two
bands, ``p_f(n)`` and ``p_t(n)``: white, of variance ``1/eta = 2 sigma**2 / A**2``
per sample. The estimates are least-squares fits of those phases on
polynomials in ``n`` (the peak of a spectrum is the weighted LS fit of a phase
slope, the best ``k`` is the fit of its curvature), so their covariance is
exact in closed form from small Gram matrices:

* ``synthetic`` clock (the fitted end-face tone replaces the end face): the
  air phase error is ``p_t - slope(p_f) n``; the covariance is the inverse
  Fisher information of the joint model, the honest bound for a
  self-calibrated distance (four times the pure-tone error; docs/model.md, 6);
* ``end-face`` clock (the paper): the measured end-face phase also clocks the
  air signal, which adds ``-(1 + kappa) p_f`` to its phase; the covariance
  carries that term as well (the clock is data, not model).

Distances refer to the sweep start (``n = 0``), where ``tau_ref`` is known.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from calib.dsp.spectrum import window as window_weights

from .separation import START_DEGREE

LN2 = math.log(2.0)
MAX_SNR_PER_SAMPLE = 1e5
"""The method's own accuracy, as a per-sample SNR no tone is credited beyond (50 dB).

Noise-free captures leave only the processing's errors (band-pass edges,
interpolation, the truncated series of the reference inversion), which a
noise-free spectrum's floor would understate. The Fisher information of a
50 dB tone covers them (docs/uncertainty.md); real captures, 30 dB per
sample and below, are not touched."""
PROCESSING_FLOOR = "processing floor (no tone credited beyond 50 dB per sample)"
"""The budget's row of what :data:`MAX_SNR_PER_SAMPLE` adds to the measured noise (:func:`floor_share`)."""


@dataclass(frozen=True)
class Uncertainty:
    """Standard deviations and covariance of the calibrated quantities.

    Attributes
    ----------
    covariance : numpy.ndarray
        Covariance of ``(k, [k2], distance_m)``.
    names : tuple of str
    noise_sigma : float
        Estimated noise per reference-resampled sample (measurement units).
    snr_fiber, snr_target : float
        Per-sample SNR ``A**2 / (2 sigma**2)`` of the end face and the target.
    """

    covariance: np.ndarray
    names: tuple[str, ...]
    noise_sigma: float
    snr_fiber: float
    snr_target: float

    def std(self, name: str) -> float:
        """Standard deviation of the quantity ``name`` (one of :attr:`names`)."""
        i = self.names.index(name)
        return float(math.sqrt(max(self.covariance[i, i], 0.0)))


@dataclass(frozen=True)
class NoiseModel:
    """The white-noise model of the end face and one target, as the Fisher covariance needs it.

    Attributes
    ----------
    size : int
        Reference-resampled samples ``N``.
    noise_fiber, noise_target : float
        ``P = 4 sigma**2 / N`` near the end face and near the target (:func:`noise_power`).
    fiber_amplitude : float
        Fitted end-face amplitude.
    fiber_range_m : float
        End-face range on the reference-resampled axis (m).
    air_carrier : float
        Air-signal frequency of the target band (cycles per sample).
    range_per_cycle_m : float
        ``c * tau_ref``.
    window : str
        Spectral window over the record (the least-squares weights).
    clock : {"end-face", "synthetic"}
        The modulated clock the estimate was made with.
    """

    size: int
    noise_fiber: float
    noise_target: float
    fiber_amplitude: float
    fiber_range_m: float
    air_carrier: float
    range_per_cycle_m: float
    window: str
    clock: str


def fisher_uncertainty(noise: NoiseModel, distance_m: float, amplitude: float, *, order: int = 1,
                       part: str = "both", floor: bool = True) -> Uncertainty:
    """Fisher covariance of ``(k, [k2], distance)`` at an estimate: the target's air range and compensated amplitude.

    The per-sample phase-noise variance of each tone is ``2 sigma**2 / A**2``
    (:func:`fisher_covariance`), ``sigma`` no less than :data:`MAX_SNR_PER_SAMPLE`
    allows; the target's amplitude is the estimate's. The reported noise and
    SNR are the measured ones. ``part="fiber"`` keeps only what the end face's
    noise contributes (the covariance is the sum of the two bands' terms). ``floor=False``: the measured noise
    alone, without the method's floor (:func:`floor_share`).
    """
    if part not in ("both", "fiber"):
        raise ValueError(f"part must be 'both' or 'fiber', got {part!r}")
    size = noise.size
    sigma2_f = noise_variance(noise.noise_fiber, size)
    sigma2_t = noise_variance(noise.noise_target, size)
    amplitude_f = noise.fiber_amplitude
    amplitude_t = max(amplitude, 1e-300)
    credited_f = noise_variance(effective_noise_power(noise.noise_fiber, amplitude_f, size), size) if floor \
        else sigma2_f
    credited_t = noise_variance(effective_noise_power(noise.noise_target, amplitude_t, size), size) if floor \
        else sigma2_t
    cov = fisher_covariance(size=size, order=order, kappa=distance_m / noise.fiber_range_m,
                            carrier=noise.air_carrier, range_per_cycle_m=noise.range_per_cycle_m,
                            phase_var_fiber=2 * credited_f / amplitude_f**2,
                            phase_var_target=2 * credited_t / amplitude_t**2 if part == "both" else 0.0,
                            clock=noise.clock, weights=window_weights(noise.window, size))
    names = ("coefficient",) + (("coefficient2",) if order == 2 else ()) + ("distance_m",)
    return Uncertainty(covariance=cov, names=names, noise_sigma=math.sqrt(sigma2_t),
                       snr_fiber=amplitude_f**2 / (2 * sigma2_f), snr_target=amplitude_t**2 / (2 * sigma2_t))


def noise_power(amplitude: np.ndarray, *, size: int, n_fft: int, center_bin: int, exclude_bins: Iterable[int],
                half_width_bins: float, reach_bins: float = 2048.0) -> float:
    """Mean squared normalised amplitude of the noise near ``center_bin`` (robust: median / ln 2).

    Bins within ``half_width_bins`` of every peak in ``exclude_bins`` (and DC)
    are left out; the rest within ``reach_bins`` of the centre are used. For
    white noise of variance ``sigma**2`` per sample this is ``4 sigma**2 / size``.
    """
    zoom = n_fft / size
    lo = max(1, int(center_bin - reach_bins * zoom))
    hi = min(amplitude.size - 1, int(center_bin + reach_bins * zoom))
    bins = np.arange(lo, hi)
    keep = bins > 8 * zoom
    for b in exclude_bins:
        keep &= np.abs(bins - b) > half_width_bins * zoom
    values = amplitude[bins[keep]] ** 2
    if values.size < 64:
        values = np.sort(amplitude[int(8 * zoom):] ** 2)[: max(64, amplitude.size // 2)]
    return float(np.median(values) / LN2)


def floor_share(noise: NoiseModel, distance_m: float, amplitude: float, order: int = 1) -> float:
    """The share of the distance's Fisher variance that is the method's floor (:data:`MAX_SNR_PER_SAMPLE`), not
    the measured noise: ``1 - var(measured) / var(credited)``, 0 on a capture whose tones lie below 50 dB per
    sample, near 1 on a noise-free one (a budget's "processing floor" row, :func:`calib.core.budget.budget`)."""
    credited = fisher_uncertainty(noise, distance_m, amplitude, order=order).covariance[-1, -1]
    measured = fisher_uncertainty(noise, distance_m, amplitude, order=order, floor=False).covariance[-1, -1]
    return float(min(max(1.0 - measured / credited, 0.0), 1.0)) if credited > 0 else 0.0


def raw_noise_sigma(channel: np.ndarray, *, above: float, segment: int = 4096) -> float:
    """Standard deviation of a raw channel's white noise, from its spectrum above ``above`` (cycles per sample).

    Welch's median-averaged periodogram (Hann segments): for white noise of
    variance ``sigma**2`` the one-sided density is ``2 sigma**2``. Above every
    beat only noise (detector, ADC) is left; NaN when less than 32 bins of the
    spectrum lie between ``above`` and Nyquist.
    """
    import scipy.signal

    x = np.asarray(channel, dtype=np.float64)
    freqs, density = scipy.signal.welch(x - x.mean(), fs=1.0, nperseg=min(segment, x.size), average="median")
    band = (freqs > above) & (freqs < 0.49)
    if np.count_nonzero(band) < 32:
        return math.nan
    return float(math.sqrt(np.median(density[band]) / 2))


def noise_variance(power: float, size: int) -> float:
    """Noise variance ``sigma**2`` per sample from the mean squared normalised amplitude ``P = 4 sigma**2 / N``."""
    return power * size / 4


def effective_noise_power(power: float, amplitude: float, size: int) -> float:
    """``P``, but no less than a tone of ``amplitude`` at :data:`MAX_SNR_PER_SAMPLE` leaves: ``2 A**2 / (eta N)``."""
    return max(power, 2 * amplitude**2 / (MAX_SNR_PER_SAMPLE * size))


def tone_frequency_std(snr: float, size: int) -> float:
    """Cramer-Rao bound on a real tone's frequency (cycles per sample) at per-sample SNR ``A**2/(2 sigma**2)``."""
    return math.sqrt(12 / ((2 * math.pi) ** 2 * snr * size * (size**2 - 1)))


def _least_squares_rows(size: int, degree: int, weights: np.ndarray | None,
                        blocks: dict[str, list[int]]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Weighted least squares on the polynomial basis ``(n/N)**j``, ``j = 0..degree``, as small matrices.

    The rows mapping white noise to the coefficients of a fit on the columns
    ``X`` are ``P_X = G_X^-1 B_X^T W`` (``G = B^T W B``). Each such row, and any
    combination of them, is ``v^T B^T W`` for a vector ``v`` over the
    ``degree + 1`` columns; two rows' product is then ``v^T H v'`` with
    ``H = B^T W**2 B``. Returns ``H`` and, for each block, the matrix whose
    column ``i`` is the ``v`` of its fit's coefficient ``i``: no
    record-long rows are formed (``tests/reference_impl.py`` forms them).
    """
    x = np.arange(size, dtype=float) / size
    basis = np.vander(x, degree + 1, increasing=True)   # (N, degree+1)
    w = np.ones(size) if weights is None else np.asarray(weights, dtype=float)
    gram = basis.T @ (w[:, None] * basis)
    second = basis.T @ ((w * w)[:, None] * basis)
    vectors = {}
    for name, columns in blocks.items():
        lifted = np.zeros((degree + 1, len(columns)))
        lifted[columns] = np.linalg.inv(gram[np.ix_(columns, columns)])
        vectors[name] = lifted
    return second, vectors


def fisher_covariance(*, size: int, order: int, kappa: float, carrier: float, range_per_cycle_m: float,
                      phase_var_fiber: float, phase_var_target: float, clock: str, weights: np.ndarray | None = None,
                      max_points: int = 1 << 16) -> np.ndarray:
    """Covariance of ``(k, [k2], R_air)`` from white phase noise on the end face and the target.

    Parameters
    ----------
    size : int
        Reference-resampled samples ``N``.
    order : {1, 2}
    kappa : float
        ``tau_air / tau_fib`` (air range over end-face range).
    carrier : float
        Air-signal frequency ``r / 2`` (cycles per sample).
    range_per_cycle_m : float
        ``c * tau_ref``.
    phase_var_fiber, phase_var_target : float
        Phase-noise variance per sample, ``2 sigma**2 / A**2``.
    clock : {"end-face", "synthetic"}
    weights : array, optional
        Spectral window over the record (the LS weights).
    max_points : int
        The phase noise is white: the Gram matrices are exact on a subsampled
        record (variances scale with the sample count, restored below).
    """
    stride = max(1, size // max_points)
    points = -(-size // stride)
    w = None if weights is None else np.asarray(weights)[::stride][:points]
    deg = order + 1
    second, vectors = _least_squares_rows(points, max(order + 1, START_DEGREE), w, {
        "fit": list(range(deg + 1)),            # target / air phase: 1, x, x^2 (, x^3)
        "line": [0, 1],                          # a pure tone's frequency: 1, x
        "start": list(range(START_DEGREE + 1))})  # the end face's frequency at n = 0
    # fit[i] below is the i-th coefficient's row as its vector over the basis (see _least_squares_rows)
    fit, line, start = vectors["fit"].T, vectors["line"].T, vectors["start"].T
    n_scale = size                                            # x = n / N
    # Linear functionals of the estimates' errors, each as its vector over the basis.
    # R_air: (c tau / 2 pi) * slope of the air phase per sample at n = 0.
    to_range = range_per_cycle_m / (2 * math.pi) / n_scale
    slope_f = line[1]
    rows_t, rows_f = [], []
    # coefficient errors: k from the x^2 term, k2 from the x^3 term (phase pi r n (1 - k n + k2 n^2))
    pr = math.pi * 2 * carrier
    k_row_t = -fit[2] / (pr * n_scale**2)
    rows_t.append(k_row_t)
    if clock == "end-face":
        rows_f.append((1 + kappa) * fit[2] / (pr * n_scale**2))
    else:
        rows_f.append(np.zeros_like(fit[0]))
    if order == 2:
        rows_t.append(fit[3] / (pr * n_scale**3))
        rows_f.append(-(1 + kappa) * fit[3] / (pr * n_scale**3) if clock == "end-face" else np.zeros_like(fit[0]))
    rows_t.append(fit[1] * to_range)
    if clock == "end-face":      # the scale: the end face's own frequency at n = 0
        rows_f.append((-(1 + kappa) * fit[1] + kappa * start[1]) * to_range)
    else:
        rows_f.append(-slope_f * to_range)
    a_t, a_f = np.array(rows_t), np.array(rows_f)
    # each subsampled point stands for `stride` samples of white noise: variance / stride
    scale = 1.0 / stride
    return scale * (phase_var_target * a_t @ second @ a_t.T + phase_var_fiber * a_f @ second @ a_f.T)


def finite_hessian(f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, h: np.ndarray) -> np.ndarray:
    """The Hessian of ``f`` at ``x`` by central differences of steps ``h`` (one per coordinate): ``f`` takes a
    batch of points ``(m, d)`` and returns their values ``(m,)``, so that every point is evaluated in one call
    (``1 + 2 d**2`` of them). What Laplace's approximation reads the curvature of a log-likelihood from
    (:func:`calib.calibration.order.order_evidence`, the emcee estimator's proposal)."""
    x = np.asarray(x, dtype=float)
    h = np.asarray(h, dtype=float)
    d = x.size
    eye = np.diag(h)
    points = [x]
    for i in range(d):
        points += [x + eye[i], x - eye[i]]
        for j in range(i):
            points += [x + eye[i] + eye[j], x + eye[i] - eye[j], x - eye[i] + eye[j], x - eye[i] - eye[j]]
    values = np.asarray(f(np.array(points)), dtype=float)
    f0, at = values[0], 1
    hessian = np.empty((d, d))
    for i in range(d):
        hessian[i, i] = (values[at] - 2 * f0 + values[at + 1]) / h[i] ** 2
        at += 2
        for j in range(i):
            pp, pm, mp, mm = values[at:at + 4]
            hessian[i, j] = hessian[j, i] = (pp - pm - mp + mm) / (4 * h[i] * h[j])
            at += 4
    return hessian
