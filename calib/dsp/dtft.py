"""The exact DTFT in a narrow band: true (sub-bin) peaks and half-maximum points.

The objective of the search is flat near its optimum, so the peak must be the
true maximum of the discrete-time Fourier transform (DTFT), not the largest
FFT bin: scalloping of a bin maximum would bias the coefficient by percents.
:func:`local_spectrum` evaluates the exact DTFT anywhere in a narrow band for
the cost of one pass over the data (block moments), and :func:`refine_peak`
and :func:`half_max_points` find the peak and its half-maximum points on it.
The functions take an array namespace ``xp`` so the objective can run them
through ``jax.numpy`` and be differentiated.
"""

from __future__ import annotations

import math
from types import ModuleType
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

if TYPE_CHECKING:
    from calib.core.jaxtools import Array

TAYLOR_ORDER = 12
"""Taylor order of the block-moment DTFT: terms below 0.5**13/13! ~ 2e-14 are dropped."""


class LocalSpectrum(NamedTuple):
    """Block moments that give the DTFT of a sequence anywhere in ``center +/- half_width``.

    ``X(f) = scale * sum_n w[n] x[n] exp(-2j*pi*f*n)``, normalised so that a
    tone of amplitude ``A`` reads ``A`` at its frequency (real input: ``A cos``;
    complex input: ``A exp(i...)``).
    """

    moments: Array        # (blocks, TAYLOR_ORDER + 1) complex
    block_centers: Array  # (blocks,) sample index of each block centre
    center: float
    half_width: float
    scale: float


def local_spectrum(x: Array, center: float, half_width: float, *, weights: Array | None = None,
                   xp: ModuleType = np) -> LocalSpectrum:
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


def evaluate(spec: LocalSpectrum, freqs: Array, *, xp: ModuleType = np) -> Array:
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


def refine_peak(spec: LocalSpectrum, guess: Array, spacing: float, *, points: int = 1, rounds: int = 5,
                shrink: float = 8.0, xp: ModuleType = np) -> tuple[Array, Array]:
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

    freqs: Array        # the bins kept, ascending
    magnitudes: Array   # their normalised |X|


def coarse_peak(x: Array, weights: Array | None, search: float, *, zoom: int = 4, xp: ModuleType = np) -> Coarse:
    """The ``zoom``-times zero-padded spectrum within ``+/- search`` (cycles per sample).

    Its largest bin lands within ``1 / (2 * zoom)`` bin of the largest maximum
    there: a guess for :func:`refine_peak` with ``spacing = 1 / (zoom * len(x))``.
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
    return Coarse(freqs, magnitudes)


def half_max_points(spec: LocalSpectrum, peak: Array, amplitude: Array, spacing: float, *, points: int = 0,
                    walk: tuple[Array, Array] | None = None, split: int = 8, rounds: int = 3,
                    xp: ModuleType = np) -> tuple[Array, Array]:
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

    def take(a: Array, i: Array) -> Array:
        return xp.take_along_axis(a, i[:, None], axis=1)[:, 0]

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


def _power(spec: LocalSpectrum, freqs: Array, xp: ModuleType) -> Array:
    values = evaluate(spec, freqs, xp=xp)
    return values.real**2 + values.imag**2
