"""The one resampling core: sample a signal where a monotone clock phase crosses equal steps.

Both clocks of the method are this operation (docs/model.md, sections 2 and 4):

* stage 1, the reference clock: sample the measurement where the reference
  phase crosses ``Phi_0 + pi*n`` (every peak and valley);
* stage 2, the modulated clock: sample the air signal where
  ``psi_k(n) = phase_fib(n) * (1 - k*n)`` crosses equal steps.

The code is written once against an array namespace ``xp`` (``numpy`` or
``jax.numpy``). Through ``jax.numpy`` it is differentiable in anything the
phase depends on (the coefficient ``k``): crossing indices are piecewise
constant, the fractional crossing positions and interpolation weights carry
the gradient. Use it with float64 arrays (JAX: inside ``calib.float64()``).
"""

from __future__ import annotations

from types import ModuleType
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from calib.core.errors import InputError

if TYPE_CHECKING:
    from calib.core.jaxtools import Array

KINDS = ("linear", "cubic", "box")


class Resampled(NamedTuple):
    """Samples of a signal at phase steps.

    Attributes
    ----------
    values : array
        The signal at the crossings (``kind="box"``: its mean over each step).
    positions : array
        Crossing positions in samples of the signal (fractional index); for
        ``kind="box"`` the centre of each step.
    """

    values: Array
    positions: Array


def resample(signal: Array, phase: Array, step: Array, *, phase_spacing: float = 1.0, count: int | None = None,
             kind: str = "cubic", xp: ModuleType = np) -> Resampled:
    """Sample ``signal`` where the monotone ``phase`` crosses ``phase[0] + m * step``.

    Parameters
    ----------
    signal : array, shape (n,)
        Real or complex samples on a uniform grid (index ``0 .. n-1``).
    phase : array, shape (p,)
        Clock phase (rad), strictly monotone (rising or falling), sampled on
        its own uniform grid at positions ``j * phase_spacing`` of the signal
        grid, ``j = 0 .. p-1``. Between its samples it is interpolated
        linearly.
    step : float
        Phase step between output samples (rad), positive. ``pi`` samples at
        every peak and valley of a clock ``cos(phase)``.
    phase_spacing : float
        Distance between phase samples, in signal samples.
    count : int, optional
        Number of output samples, ``m = 0 .. count-1``. Defaults to every
        crossing inside the phase record (numpy only: JAX needs it static).
    kind : {"cubic", "linear", "box"}
        How to read the signal between its samples: Catmull-Rom cubic, linear,
        or ``"box"``: the mean of the (Catmull-Rom interpolated) signal over each
        step ``[m - 1/2, m + 1/2]``, an integrate-and-dump sampler that is its
        own anti-alias filter (white noise keeps the variance of an ideal
        low-pass decimator) and scales every tone at ``f`` cycles per output
        sample by the same ``sinc(f)``.
    xp : module
        Array namespace, ``numpy`` (default) or ``jax.numpy``.

    Returns
    -------
    Resampled
        ``values`` (``count``) and ``positions`` (``count``, in signal samples).
    """
    if kind not in KINDS:
        raise InputError(f"unknown interpolation kind {kind!r}; choose one of {KINDS}")
    phase = xp.asarray(phase)
    direction = xp.sign(phase[-1] - phase[0])
    rising = phase * direction
    if xp is np:
        _check_clock(rising, step)
    if count is None:
        if xp is not np:
            raise TypeError("resample needs a static count under JAX")
        count = int(np.floor((rising[-1] - rising[0]) / step)) + 1
    if kind == "box":
        edges = crossings(rising, rising[0] - 0.5 * step, step, count + 1, xp=xp) * phase_spacing
        # Centre of each step: the phase is linear across one step to second order.
        return Resampled(box_means(signal, edges, xp=xp), 0.5 * (edges[1:] + edges[:-1]))
    positions = crossings(rising, rising[0], step, count, xp=xp) * phase_spacing
    return Resampled(interpolate(signal, positions, kind=kind, xp=xp), positions)


def crossings(rising: Array, start: Array, step: Array, count: int, *, xp: ModuleType = np) -> Array:
    """Fractional indices where the increasing sampled ``rising`` reaches ``start + m * step``.

    Linear inverse interpolation between phase samples, ``m = 0 .. count-1``;
    levels outside the record are clamped to its ends. Two kernels for the
    same numbers: numpy's ``interp`` (a C search that follows sorted
    queries), and under JAX a scatter-max and cumulative max over the
    uniform levels, ``O(p + count)`` without a search (JAX's searchsorted is
    slow on CPU).
    """
    size = rising.shape[0]
    if xp is np:
        levels = start + step * np.arange(count, dtype=rising.dtype)
        return np.interp(levels, rising, np.arange(size, dtype=rising.dtype))
    import jax

    # the first level each phase sample reaches; the last sample below level m is the
    # largest j whose first level is <= m
    first = xp.clip(xp.ceil((rising - start) / step), 0, count).astype(int)
    slots = xp.full(count + 1, -1).at[first].max(xp.arange(size))
    index = xp.clip(jax.lax.cummax(slots)[:count], 0, size - 2)
    levels = start + step * xp.arange(count, dtype=rising.dtype)
    lo = xp.take(rising, index)
    hi = xp.take(rising, index + 1)
    # clamp the position, not the fraction: where rounding puts a level on the neighbouring
    # segment, a fraction just outside [0, 1] keeps both the value and its gradient right
    return xp.clip(index + (levels - lo) / (hi - lo), 0.0, size - 1.0)


def _bracket(signal: Array, positions: Array, xp: ModuleType) -> tuple[Array, Array, Array, Array]:
    """Index ``i = floor(p)`` (clamped), fraction ``t = p - i``, and the samples ``x[i]``, ``x[i+1]``."""
    floor = xp.clip(xp.floor(positions), 0, signal.shape[0] - 2)
    i = floor.astype(int)
    # "* 1.0" lifts integer DAQ counts to float before any arithmetic can overflow.
    return i, positions - floor, xp.take(signal, i) * 1.0, xp.take(signal, i + 1) * 1.0


def interpolate(signal: Array, positions: Array, *, kind: str = "cubic", xp: ModuleType = np) -> Array:
    """Read ``signal`` at fractional ``positions`` (linear or Catmull-Rom cubic)."""
    size = signal.shape[0]
    i, t, x1, x2 = _bracket(signal, positions, xp)
    if kind == "linear":
        return x1 + (x2 - x1) * t
    x0 = xp.take(signal, xp.clip(i - 1, 0, size - 1)) * 1.0
    x3 = xp.take(signal, xp.clip(i + 2, 0, size - 1)) * 1.0
    # Catmull-Rom (Keys, a = -1/2): exact for quadratics, C1, four taps.
    return x1 + 0.5 * t * (x2 - x0 + t * (2 * x0 - 5 * x1 + 4 * x2 - x3 + t * (3 * (x1 - x2) + x3 - x0)))


def box_means(signal: Array, edges: Array, *, xp: ModuleType = np) -> Array:
    """Mean of the Catmull-Rom interpolant of ``signal`` (``interpolate(kind="cubic")``) between consecutive
    ``edges`` (samples).

    numpy sums the whole samples of each box with ``add.reduceat`` (one pass,
    no record-long temporary); other namespaces difference a running
    integral. Both add the same end terms at the box ends (:func:`_partial_trapezoids`).
    """
    width = xp.maximum(edges[1:] - edges[:-1], 1e-12)
    if xp is not np:
        running = running_integral(signal, edges, xp=xp)
        return (running[1:] - running[:-1]) / width
    base, local = _partial_trapezoids(signal, edges, np)
    whole = np.add.reduceat(signal, base + 1, dtype=np.float64 if np.isrealobj(signal) else np.complex128)[:-1]
    whole[base[1:] == base[:-1]] = 0.0   # a box inside one sample interval holds no whole sample
    return (whole + local[1:] - local[:-1]) / width


def running_integral(signal: Array, positions: Array, *, xp: ModuleType = np) -> Array:
    """``integral_0^p signal`` of the Catmull-Rom interpolant at positions ``p`` (samples), up to a constant."""
    cumulative = xp.cumsum(signal, dtype=xp.float64 if xp.isrealobj(signal) else xp.complex128)
    base, local = _partial_trapezoids(signal, positions, xp)
    # the trapezoid sum up to sample i is cumsum[i] - (x[0] + x[i]) / 2; `local` holds the -x[i]/2
    return xp.take(cumulative, base) - 0.5 * signal[0] + local


def _partial_trapezoids(signal: Array, positions: Array, xp: ModuleType) -> tuple[Array, Array]:
    """Sample index ``i = floor(p)`` and, at each position, what the Catmull-Rom interpolant's running integral
    adds to the plain sum of the samples ``x[0..i]``.

    The interpolant's integral over a whole interval ``[j, j+1]`` is ``(-x[j-1] + 13 x[j] + 13 x[j+1] -
    x[j+2]) / 24``: the trapezoid plus ``(x[j] - x[j-1] - (x[j+2] - x[j+1])) / 24``, which telescopes over a run
    of intervals, so the integral up to ``i`` is the sum ``x[0..i]`` less ``x[0]/2`` (added by the caller),
    ``x[i]/2`` and ``(x[i+1] - x[i-1]) / 24`` (up to a constant that cancels in every box), and the partial
    interval ``[i, p]`` is the cubic's integral in closed form. Reading the raw samples as the linear
    interpolant instead leaves images of every tone ~``(pi f)**2`` below it (``f`` cycles per raw sample), which
    on a nonlinear sweep spread a strong end face into a floor ~125 dB below it that a weak target feels.
    """
    size = signal.shape[0]
    base, t, x1, x2 = _bracket(signal, positions, xp)
    x0 = xp.take(signal, xp.clip(base - 1, 0, size - 1)) * 1.0
    x3 = xp.take(signal, xp.clip(base + 2, 0, size - 1)) * 1.0
    # integral_0^t of interpolate(kind="cubic") on [i, i+1]
    partial = t * (x1 + t * (0.25 * (x2 - x0) + t * ((2 * x0 - 5 * x1 + 4 * x2 - x3) / 6
                                                        + t * (3 * (x1 - x2) + x3 - x0) / 8)))
    return base, partial - 0.5 * x1 - (x2 - x0) / 24


def cubic_response(frequency: np.ndarray | float) -> np.ndarray:
    """Frequency response of the Catmull-Rom interpolant (:func:`interpolate`, ``kind="cubic"``) at ``frequency``
    cycles per sample: the Fourier transform of its kernel, ``sinc(f)**3 (3 sinc(f) - 2 cos(pi f))``.

    It is 1 at 0 and has triple zeros at every other whole frequency (the interpolant reproduces quadratics):
    the samples of a tone at ``f`` are read as that tone times ``H(f)`` plus images at ``f + m`` times
    ``H(f + m)``."""
    f = np.asarray(frequency, dtype=float)
    s = np.sinc(f)
    return s**3 * (3 * s - 2 * np.cos(np.pi * f))


def image_levels(frequency: float, samples_per_point: np.ndarray | float, orders: np.ndarray) -> np.ndarray:
    """Amplitude, relative to the tone's own, of the box resampler's images (``kind="box"``) of a tone that lands
    at ``frequency`` cycles per resampled point, where a box spans ``samples_per_point`` raw samples.

    The tone is at ``f = frequency / L`` cycles per raw sample (``L = samples_per_point``); the interpolant puts
    its image ``m`` at ``f + m`` with ``H(f + m)`` (:func:`cubic_response`), and the box mean over ``L`` samples
    weighs a component at ``nu`` by ``sinc(nu L)``. Image ``m`` therefore lands at ``frequency + m L`` cycles
    per point (folded into the band) with the relative amplitude ``|H(f + m) sinc(frequency + m L)| /
    |H(f) sinc(frequency)|``; a real tone's negative frequency gives the orders ``-m``. Shape
    ``(len(orders),) + shape(samples_per_point)``.
    """
    L = np.asarray(samples_per_point, dtype=float)
    f = frequency / L
    m = np.asarray(orders, dtype=float).reshape((-1,) + (1,) * L.ndim)
    own = np.abs(cubic_response(f) * np.sinc(frequency))
    return np.abs(cubic_response(f + m) * np.sinc(frequency + m * L)) / np.maximum(own, 1e-300)


def _check_clock(rising: np.ndarray, step: float) -> None:
    if not step > 0:
        raise InputError(f"phase step must be positive, got {step}")
    if rising.size < 2:
        raise InputError("the clock phase needs at least two samples")
    if not np.isfinite(rising).all():
        raise InputError("the clock phase holds NaN or inf")
    diffs = np.diff(rising)
    if not (diffs > 0).all():
        bad = int(np.flatnonzero(diffs <= 0)[0])
        raise InputError(
            f"the clock phase is not monotone (it turns back after sample {bad} of {rising.size}): "
            "the clock has no usable beat there (dropout, or noise stronger than the beat)")
