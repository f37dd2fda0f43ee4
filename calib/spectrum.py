"""Distance spectra: windows, band signals, true (sub-bin) peaks, FWHM and peak detection.

Frequencies are in cycles per sample of the sequence at hand. On the
reference-resampled axis ``R = f * c * tau_ref`` (physics.md, section 2).

The objective of the search is flat near its optimum, so the peak must be the
true maximum of the discrete-time Fourier transform (DTFT), not the largest
FFT bin: scalloping of a bin maximum would bias the coefficient by percents.
:func:`local_spectrum` evaluates the exact DTFT anywhere in a narrow band for
the cost of one pass over the data (block moments), and :func:`refine_peak`
and :func:`half_max_points` find the peak and its half-maximum points on it.
The evaluation functions take an array namespace ``xp`` so the objective can
run them through ``jax.numpy`` and be differentiated.
"""

from __future__ import annotations

import functools
import math
import os
from typing import NamedTuple

import numpy as np
import scipy.fft
import scipy.signal

from .errors import InputError
from .progress import progress

WINDOWS = ("rectangular", "hann", "hamming", "blackman", "blackmanharris", "flattop")
TAYLOR_ORDER = 12
"""Taylor order of the block-moment DTFT: terms below 0.5**13/13! ~ 2e-14 are dropped."""


def fft_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


# -- windows ---------------------------------------------------------------------------

def window(name: str, size: int) -> np.ndarray | None:
    """Window weights; ``None`` for the rectangular window (the paper's choice)."""
    check_window(name)
    if name == "rectangular":
        return None
    return scipy.signal.get_window(name, size, fftbins=False)


def check_window(name: str) -> None:
    if name not in WINDOWS:
        raise InputError(f"unknown window {name!r}; choose one of {', '.join(WINDOWS)}")


@functools.lru_cache(maxsize=None)
def _sidelobe_table(name: str):
    size, zoom = 1024, 32
    w = np.ones(size) if name == "rectangular" else scipy.signal.get_window(name, size, fftbins=False)
    mag = np.abs(np.fft.rfft(w, size * zoom))
    mag /= mag[0]
    half = mag.size
    envelope = np.maximum.accumulate(mag[::-1])[::-1]  # max of |W| at this distance or farther
    return envelope, zoom, half


def sidelobe_envelope(name: str, distance_bins):
    """Upper bound on the window's relative spectrum at ``distance_bins`` from its peak or farther."""
    envelope, zoom, half = _sidelobe_table(name)
    d = np.abs(np.asarray(distance_bins, dtype=float))
    last = (half - 1) / zoom / 2
    idx = np.minimum((d * zoom).astype(int), half - 1)
    return np.where(d <= last, envelope[idx], envelope[int(last * zoom)] * last / np.maximum(d, last))


# -- band signals ----------------------------------------------------------------------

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
    """

    values: np.ndarray
    carrier_bin: int
    n_fft: int
    spacing: float

    @property
    def carrier(self) -> float:
        """Demodulation frequency (cycles per sample)."""
        return self.carrier_bin / self.n_fft

    @property
    def positions(self) -> np.ndarray:
        return np.arange(self.values.size) * self.spacing


def band_mask(bins, lo: int, hi: int, taper: float = 0.125):
    """Zero-phase band-pass weights on ``bins``: 1 inside ``lo..hi``, raised-cosine edges over ``taper`` of the width."""
    width = hi - lo + 1
    edge = max(1.0, taper * width)
    distance = np.minimum(bins - lo, hi - bins) + 0.5
    return np.where(distance >= edge, 1.0, 0.5 - 0.5 * np.cos(np.pi * np.clip(distance, 0, None) / edge))


def band_signal(spectrum, n_fft: int, lo: int, hi: int, *, oversample: float = 4.0, size: int | None = None,
                taper: float = 0.125, subtract=None) -> BandSignal:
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
    size = int(size or scipy.fft.next_fast_len(int(math.ceil(oversample * width))))
    if size < width:
        raise InputError(f"band of {width} bins does not fit a grid of {size} points")
    carrier = (lo + hi) // 2
    bins = np.arange(lo, hi + 1)
    placed = np.zeros(size, dtype=np.complex128)
    content = spectrum[lo:hi + 1] if subtract is None else spectrum[lo:hi + 1] - subtract(bins)
    placed[(bins - carrier) % size] = content * band_mask(bins, lo, hi, taper)
    values = scipy.fft.ifft(placed, workers=fft_workers()) * (2.0 * size / n_fft)
    return BandSignal(values=values, carrier_bin=carrier, n_fft=int(n_fft), spacing=n_fft / size)


def tone_spectrum(frequency: float, phasor: complex, size: int, n_fft: int, bins) -> np.ndarray:
    """``rfft`` bins of the real tone ``Re(phasor * exp(2j pi f n))``, ``n = 0 .. size-1``, zero-padded to ``n_fft``.

    Both the tone and its image: ``(c/2) D(b/n_fft - f) + (conj(c)/2) D(b/n_fft + f)``
    with the Dirichlet sum ``D(x) = sum_n exp(-2j pi x n)``.
    """
    def dirichlet(x):
        x = np.asarray(x, dtype=float)
        denominator = np.sin(np.pi * x)
        safe = np.where(np.abs(denominator) > 1e-300, denominator, 1.0)
        ratio = np.where(np.abs(denominator) > 1e-300, np.sin(np.pi * x * size) / safe, float(size))
        return np.exp(-1j * np.pi * x * (size - 1)) * ratio

    b = np.asarray(bins, dtype=float) / n_fft
    return 0.5 * phasor * dirichlet(b - frequency) + 0.5 * np.conj(phasor) * dirichlet(b + frequency)


BLOCK = 1 << 16
BLOCK_MARGIN = 1 << 12
BLOCKS_PER_BATCH = 16


def blocked_band_signal(x, lo: float, hi: float, *, oversample: float = 4.0, taper: float = 0.125,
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
    return BandSignal(values=values, carrier_bin=carrier, n_fft=block, spacing=float(decimation))


def _extract_blocks(x, starts, block, lo_bin, hi_bin, slots, weights, keep, rotation, placed, out, bar):
    blocks = len(starts)
    for first in range(0, blocks, BLOCKS_PER_BATCH):
        batch = _frames(x, starts[first:first + BLOCKS_PER_BATCH], block)
        spectra = scipy.fft.rfft(batch, axis=-1, workers=fft_workers())
        placed[: batch.shape[0]] = 0.0
        placed[: batch.shape[0], slots] = spectra[:, lo_bin:hi_bin + 1] * weights
        values = scipy.fft.ifft(placed[: batch.shape[0]], axis=-1, workers=fft_workers())
        out[first:first + batch.shape[0]] = values[:, keep] * rotation[first:first + batch.shape[0], None]
        bar.update()


def _frames(x, starts, block):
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


# -- the exact DTFT in a narrow band ---------------------------------------------------

class LocalSpectrum(NamedTuple):
    """Block moments that give the DTFT of a sequence anywhere in ``center +/- half_width``.

    ``X(f) = scale * sum_n w[n] x[n] exp(-2j*pi*f*n)``, normalised so that a
    tone of amplitude ``A`` reads ``A`` at its frequency (real input: ``A cos``;
    complex input: ``A exp(i...)``).
    """

    moments: object       # (blocks, TAYLOR_ORDER + 1) complex
    block_centers: object  # (blocks,) sample index of each block centre
    center: float
    half_width: float
    scale: float


def local_spectrum(x, center: float, half_width: float, *, weights=None, xp=np) -> LocalSpectrum:
    """Moments of ``x`` (times ``weights``) for the DTFT within ``center +/- half_width``.

    Cost: one pass over ``x`` (a small matrix product), after which each
    frequency costs ``O(blocks)``, with ``blocks ~ 6 * half_width * len(x)``.
    Exact to ~1e-13 relative within the band.
    """
    size = x.shape[0]
    real = not xp.iscomplexobj(x)
    block = int(max(1, min(size, math.floor(0.5 / (math.pi * max(half_width, 1e-300))))))
    blocks = -(-size // block)
    pad = blocks * block - size
    weighted = x if weights is None else x * weights
    total = float(size) if weights is None else weights.sum()
    if pad:
        weighted = xp.concatenate([weighted * 1.0, xp.zeros(pad, dtype=weighted.dtype)])
    offsets = np.arange(block) - (block - 1) / 2.0
    orders = np.arange(TAYLOR_ORDER + 1)
    taylor = (-2j * np.pi * half_width * offsets[:, None]) ** orders / np.array(
        [math.factorial(p) for p in orders], dtype=float)
    basis = np.exp(-2j * np.pi * center * offsets)[:, None] * taylor  # (block, order+1)
    shaped = xp.reshape(weighted, (blocks, block))
    if real:
        moments = shaped @ xp.asarray(basis.real) + 1j * (shaped @ xp.asarray(basis.imag))
    else:
        moments = shaped @ xp.asarray(basis)
    centers = xp.asarray(np.arange(blocks) * block + (block - 1) / 2.0)
    scale = (2.0 if real else 1.0) / total
    return LocalSpectrum(moments, centers, float(center), float(half_width), scale)


def evaluate(spec: LocalSpectrum, freqs, *, xp=np):
    """DTFT (normalised, see :class:`LocalSpectrum`) at ``freqs`` (cycles/sample, inside the band)."""
    freqs = xp.asarray(freqs)
    u = ((freqs - spec.center) / spec.half_width)[..., None]
    if xp is np:   # one matrix product: fewest numpy calls
        per_block = (u ** np.arange(TAYLOR_ORDER + 1)) @ spec.moments.T
    else:          # Horner, which XLA fuses (and u**p has a NaN derivative at u = 0 for p = 0)
        per_block = spec.moments[:, TAYLOR_ORDER]
        for order in range(TAYLOR_ORDER - 1, -1, -1):
            per_block = per_block * u + spec.moments[:, order]    # (..., blocks)
    phases = xp.exp(-2j * np.pi * freqs[..., None] * spec.block_centers)
    return spec.scale * xp.sum(per_block * phases, axis=-1)


def refine_peak(spec: LocalSpectrum, guess, spacing: float, *, points: int = 1, rounds: int = 5,
                shrink: float = 8.0, xp=np):
    """True peak of ``|X(f)|`` near ``guess``.

    Optionally a grid of ``points`` at ``spacing`` around ``guess`` first; then
    ``rounds`` parabolas through ``|X|**2`` at the best point and two
    neighbours, the stencil shrinking by ``shrink`` each round (5 rounds of 8:
    ``spacing / 32768``). A parabola through a sinc-like peak at +/- half a
    bin is off by a few hundredths of a bin: the next, eight times smaller,
    stencil still brackets the peak (sixteen would not).
    ``guess`` must lie within ``spacing`` of the peak when ``points == 1``.

    Returns
    -------
    frequency, amplitude
    """
    best = guess
    if points > 1:
        grid = guess + spacing * (xp.arange(points) - (points - 1) / 2)
        best = grid[xp.argmax(_power(spec, grid, xp))]
    h = spacing
    for _ in range(rounds):
        p = _power(spec, best + h * xp.asarray([-1.0, 0.0, 1.0]), xp)
        curvature = p[0] - 2 * p[1] + p[2]
        shift = xp.where(curvature < 0, 0.5 * (p[0] - p[2]) / xp.where(curvature < 0, curvature, -1.0), 0.0)
        best = best + h * xp.clip(shift, -1.0, 1.0)
        h = h / shrink
    return best, xp.abs(evaluate(spec, best, xp=xp))


class Coarse(NamedTuple):
    """The zero-padded spectrum near a peak: a start for :func:`refine_peak` and a walk for :func:`half_max_points`."""

    frequency: object    # of the largest bin
    freqs: object        # the bins kept, ascending
    magnitudes: object   # their normalised |X|


def coarse_peak(x, weights, search: float, *, zoom: int = 4, xp=np) -> Coarse:
    """Largest bin of the ``zoom``-times zero-padded spectrum within ``+/- search`` (cycles per sample).

    Lands within ``1 / (2 * zoom)`` bin of the largest maximum there: a guess
    for :func:`refine_peak` with ``spacing = 1 / (zoom * len(x))``.
    Magnitudes are normalised like :func:`evaluate` (complex input).
    """
    size = x.shape[0]
    n_fft = zoom * size
    reach = int(math.ceil(search * n_fft))
    weighted = x if weights is None else x * weights
    total = float(size) if weights is None else xp.sum(weights)
    spectrum = xp.fft.fft(weighted, n_fft)
    window = xp.concatenate([spectrum[n_fft - reach:], spectrum[:reach + 1]])
    magnitudes = xp.abs(window) / total
    freqs = (xp.arange(2 * reach + 1) - reach) / n_fft
    return Coarse(freqs[xp.argmax(magnitudes)], freqs, magnitudes)


def half_max_points(spec: LocalSpectrum, peak, amplitude, spacing: float, *, points: int = 0, walk=None,
                    split: int = 8, rounds: int = 3, xp=np):
    """Frequencies left and right of ``peak`` where ``|X|`` first falls to ``amplitude / 2``.

    Walks outwards over ``walk = (freqs, magnitudes)`` (ascending; e.g. a
    :class:`Coarse` spectrum), or over ``points`` steps of ``spacing`` on
    each side; splits the first bracketing step into ``split`` parts
    ``rounds`` times; ends with linear interpolation of ``|X|`` across the
    last bracket (``spacing / split**rounds`` wide). NaN on a side that stays
    above half within the walk.
    """
    half = amplitude / 2
    if walk is None:
        offsets = spacing * (xp.arange(points) + 1.0)
        freqs = xp.concatenate([peak - offsets[::-1], peak + offsets])
        magnitudes = xp.abs(evaluate(spec, freqs, xp=xp))
    else:
        freqs, magnitudes = walk
    below = magnitudes < half
    count = freqs.shape[0]
    right = below & (freqs > peak)
    left = below & (freqs < peak)
    found = xp.stack([xp.any(left), xp.any(right)])
    first_right = xp.argmax(right)
    last_left = count - 1 - xp.argmax(left[::-1])
    outer = xp.stack([freqs[last_left], freqs[first_right]])
    outer_value = xp.stack([magnitudes[last_left], magnitudes[first_right]])
    neighbour = xp.stack([xp.minimum(last_left + 1, count - 1), xp.maximum(first_right - 1, 0)])
    neighbour_f = xp.take(freqs, neighbour)
    sides = xp.asarray([-1.0, 1.0])
    beyond_peak = (neighbour_f - peak) * sides > 0               # the neighbour lies between peak and crossing
    inner = xp.where(beyond_peak, neighbour_f, peak)
    inner_value = xp.where(beyond_peak, xp.take(magnitudes, neighbour), amplitude)
    step = outer - inner
    fractions = (xp.arange(split) + 1.0) / split                 # (split,)
    take = lambda a, i: xp.take_along_axis(a, i[:, None], axis=1)[:, 0]
    for _ in range(rounds):
        step = step / split
        trial = inner[:, None] + step[:, None] * split * fractions[None, :]
        values = xp.abs(evaluate(spec, trial, xp=xp))
        trial_below = values < half
        above = xp.argmax(xp.concatenate([trial_below, xp.ones((2, 1), dtype=bool)], axis=1), axis=1)
        outer_value = xp.where(above < split, take(values, xp.minimum(above, split - 1)), outer_value)
        inner_value = xp.where(above > 0, take(values, xp.maximum(above - 1, 0)), inner_value)
        inner = inner + step * above
    fraction = (inner_value - half) / xp.where(inner_value > outer_value, inner_value - outer_value, 1.0)
    edge = xp.where(found, inner + step * xp.clip(fraction, 0.0, 1.0), xp.nan)
    return edge[0], edge[1]


def _power(spec, freqs, xp):
    values = evaluate(spec, freqs, xp=xp)
    return values.real**2 + values.imag**2


# -- peaks in a whole spectrum ---------------------------------------------------------

def local_floor(values: np.ndarray, block: int) -> np.ndarray:
    """Median of each block of ``block`` values, spread back over the block (a step-wise local floor)."""
    blocks = -(-values.size // block)
    padded = np.concatenate([values, np.full(blocks * block - values.size, np.nan)])
    medians = np.nanmedian(padded.reshape(blocks, block), axis=1)
    return np.repeat(medians, block)[: values.size]


class Peak(NamedTuple):
    """A peak of the reference-resampled spectrum."""

    bin: int          # bin of the zero-padded transform
    frequency: float  # cycles per sample (bin centre)
    amplitude: float  # normalised amplitude at that bin


def amplitude_spectrum(spectrum, weights_sum: float) -> np.ndarray:
    """Normalised one-sided amplitude: a real tone ``A cos`` reads ``~A`` at its bin."""
    return np.abs(spectrum) * (2.0 / weights_sum)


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
