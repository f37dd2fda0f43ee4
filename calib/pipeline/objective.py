"""The objective of the search: the compensated target peak as a function of the coefficient.

For a coefficient ``k`` (and ``k2`` for second-order scenes) the air signal
is resampled on the modulated clock (:mod:`calib.pipeline.compensation`) and its
distance spectrum examined at the true peak: its amplitude (the paper's
peak-variation criterion, maximised), its FWHM (the second criterion) and the
air range it gives. Every evaluation reports all three.

One implementation serves every estimator: :func:`evaluate_peak` takes an
array namespace; :meth:`Objective.evaluate` runs it through numpy, and
:meth:`Objective.jax_amplitude` through ``jax.numpy`` for gradient-based
solvers (the derivative of the true peak amplitude: the peak frequency is a
stationary point, so its own dependence on ``k`` drops out).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from calib.core.errors import InputError
from calib.core.jaxtools import float64, jit
from calib.core.physics import tied_coefficient2
from calib.dsp.dtft import coarse_peak, evaluate, half_max_points, local_spectrum, refine_peak

from .compensation import SEARCH_HALF_WIDTH_BINS, AirProblem, compensate

if TYPE_CHECKING:
    import numpy.typing as npt

    from calib.core.jaxtools import Array
    from calib.dsp.dtft import LocalSpectrum

COARSE_ZOOM = 2
FWHM_REACH_BINS = 12.0
CRITERIA = ("amplitude", "fwhm")
"""What a coefficient is judged by (the paper's two): the compensated peak's amplitude (maximised, the
default: the likelihood's own, with a closed-form uncertainty) or its FWHM (minimised)."""
FWHM_REPORT_ROUNDS = 3
"""Refinements of the half-maximum points for the FWHM an evaluation reports (right to ~1e-7 of itself)."""
FWHM_CRITERION_ROUNDS = 5
"""Refinements of the half-maximum points when the FWHM is the criterion: over a few standard deviations of
``k`` it changes by about the accuracy of 3 rounds (:data:`FWHM_REPORT_ROUNDS`), whose linear interpolation
leaves kinks and false local minima there (docs/benchmarks.md, figures behind the defaults;
docs/figures.md)."""
SPECTRUM_REACH_BINS = SEARCH_HALF_WIDTH_BINS + FWHM_REACH_BINS
"""Half width (bins of the compensated record) of the local spectrum read at each evaluation: the band the peak
is searched in, and room for its half-maximum points."""


@dataclass(frozen=True)
class Evaluation:
    """One evaluation of the objective.

    Attributes
    ----------
    coefficient : float
        ``k`` (1/sample).
    coefficient2 : float
        ``k2`` (1/sample**2), 0 for a first-order search.
    amplitude : float
        Peak amplitude of the compensated target (the target's beat amplitude units).
    fwhm_m : float
        FWHM of the compensated target peak (m); NaN if wider than the search band. Worked out when first
        read (a search by the amplitude reads it at one point only).
    distance_m : float
        Air range of the compensated target peak (m).
    """

    coefficient: float
    coefficient2: float
    amplitude: float
    fwhm: Any = field(repr=False, compare=False)      # the FWHM (m), or a function that works it out
    distance_m: float

    @property
    def fwhm_m(self) -> float:
        """FWHM of the compensated target peak (m), worked out on first read."""
        if callable(self.fwhm):
            object.__setattr__(self, "fwhm", float(self.fwhm()))
        return self.fwhm

    def score(self, criterion: str = "amplitude") -> float:
        """Higher is better: the amplitude, or minus the FWHM (``-inf`` where the peak has no FWHM in the band)."""
        if criterion == "amplitude":
            return self.amplitude
        return -self.fwhm_m if math.isfinite(self.fwhm_m) else -math.inf


def compensated_spectrum(problem: AirProblem, k: Array, k2: Array = 0.0, *,
                         xp: ModuleType = np) -> tuple[Array, LocalSpectrum, Array]:
    """The compensated record at ``(k, k2)`` and its local spectrum around the target.

    Returns
    -------
    output : array (complex)
        The compensated record (:func:`calib.pipeline.compensation.compensate`).
    spec : LocalSpectrum
        Its DTFT within :data:`SPECTRUM_REACH_BINS` of baseband (cycles per output sample).
    step : float
        Clock phase per output sample (rad): frequency ``nu`` is the air range
        :func:`air_range` gives.
    """
    output, step = compensate(problem, k, k2, xp=xp)
    spec = local_spectrum(output, 0.0, spectrum_reach(problem) / problem.count, weights=problem.weights, xp=xp)
    return output, spec, step


def spectrum_reach(problem: AirProblem) -> float:
    """Half width (bins) of the local spectrum an evaluation reads: the search band and room for the
    half-maximum points (:data:`SPECTRUM_REACH_BINS` for the default band)."""
    return float(problem.search_bins) + FWHM_REACH_BINS


def air_range(problem: AirProblem, nu: Array, step: Array) -> Array:
    """Air range (m) of frequency ``nu`` (cycles per output sample) of the compensated record."""
    return (problem.kappa0 + 2 * math.pi * nu / step) * problem.range_per_radian_m


def air_frequency(problem: AirProblem, distance_m: Array, step: Array) -> Array:
    """Frequency (cycles per output sample) of the compensated record at air range ``distance_m``: the inverse
    of :func:`air_range`."""
    return (distance_m / problem.range_per_radian_m - problem.kappa0) * step / (2 * math.pi)


def evaluate_peak(problem: AirProblem, k: Array, k2: Array = 0.0, *, xp: ModuleType = np,
                  with_fwhm: bool | str = True, fwhm_rounds: int = FWHM_REPORT_ROUNDS) -> tuple[Array, Any, Array]:
    """Amplitude, FWHM (m) and air range (m) of the compensated peak at ``(k, k2)``.

    ``with_fwhm``: ``False`` leaves the FWHM out (``None``); ``"later"`` gives
    a function that works it out when called.

    ``xp`` is ``numpy`` or ``jax.numpy``; under JAX, the amplitude is
    differentiable in ``k`` and ``k2``. ``fwhm_rounds`` refinements of the
    half-maximum points (:func:`calib.dsp.dtft.half_max_points`): 3 leave the
    FWHM right to ~1e-7 of itself, enough to report it; as the criterion
    (:data:`CRITERIA`) it needs :data:`FWHM_CRITERION_ROUNDS`.
    """
    output, spec, step = compensated_spectrum(problem, k, k2, xp=xp)
    count = problem.count
    coarse = coarse_peak(output, problem.weights, spectrum_reach(problem) / count, zoom=COARSE_ZOOM, xp=xp)
    inside = xp.abs(coarse.freqs) <= problem.search_bins / count      # the peak is searched within
    guess = coarse.freqs[xp.argmax(xp.where(inside, coarse.magnitudes, -1.0))]
    peak, _ = refine_peak(spec, guess, 1.0 / (COARSE_ZOOM * count), xp=xp)
    if xp is not np:
        import jax

        peak = jax.lax.stop_gradient(peak)
    amplitude = xp.abs(evaluate(spec, peak, xp=xp))
    to_range = 2 * math.pi / step * problem.range_per_radian_m
    distance = air_range(problem, peak, step)
    if not with_fwhm:
        return amplitude, None, distance

    def fwhm() -> Array:
        left, right = half_max_points(spec, peak, amplitude, 0.0, walk=(coarse.freqs, coarse.magnitudes),
                                      rounds=fwhm_rounds, xp=xp)
        return (right - left) * to_range

    return amplitude, (fwhm if with_fwhm == "later" else fwhm()), distance


@dataclass
class Objective:
    """The objective of one prepared capture; counts and keeps every evaluation.

    Estimators minimise :meth:`__call__` (minus the criterion's score:
    ``-amplitude`` or the FWHM, scipy's convention), rank by :meth:`score`,
    or ask :meth:`evaluate` for the whole :class:`Evaluation`.

    Attributes
    ----------
    problem : AirProblem
    order : int
        Number of coefficients searched.
    posterior : callable, optional
        ``posterior(order)`` builds the capture's joint posterior model
        (:class:`calib.pipeline.likelihood.PosteriorModel`) for the estimators that
        sample it; :meth:`calib.Prepared.objective` sets it (and so keeps the
        capture's record, which the model is built from, alive).
    criterion : {"amplitude", "fwhm"}
        What a coefficient is judged by (:data:`CRITERIA`).
    offset : float
        What a one-coefficient model adds to its tied second coefficient, ``k2 = 2 k**2 + offset``: 0, or a named
        fibre's ``beta3`` (:func:`calib.core.physics.coefficient2_offset`).
    history : list of Evaluation
    elapsed_s : float
        Time spent in :meth:`evaluate`.
    """

    problem: AirProblem
    order: int = 1
    posterior: Callable[[int], object] | None = None
    criterion: str = "amplitude"
    offset: float = 0.0
    history: list[Evaluation] = field(default_factory=list)
    elapsed_s: float = 0.0

    def __post_init__(self) -> None:
        if self.criterion not in CRITERIA:
            raise InputError(f"unknown criterion {self.criterion!r}; choose one of {', '.join(CRITERIA)}")

    @property
    def nfev(self) -> int:
        """Evaluations so far."""
        return len(self.history)

    def evaluate(self, k: float, k2: float | None = None) -> Evaluation:
        """The objective at ``(k, k2)``; ``k2`` omitted: the one-coefficient model's, ``2 k**2`` (and the
        :attr:`offset`)."""
        start = time.perf_counter()
        k = float(k)
        k2 = tied_coefficient2(k) + self.offset if k2 is None else float(k2)
        rounds = FWHM_REPORT_ROUNDS if self.criterion == "amplitude" else FWHM_CRITERION_ROUNDS
        amplitude, fwhm, distance = evaluate_peak(self.problem, k, k2, fwhm_rounds=rounds,
                                                  with_fwhm="later" if self.criterion == "amplitude" else True)
        result = Evaluation(float(k), float(k2), float(amplitude), fwhm if callable(fwhm) else float(fwhm),
                            float(distance))
        self.elapsed_s += time.perf_counter() - start
        self.history.append(result)
        return result

    def __call__(self, x: npt.ArrayLike) -> float:
        """Minus the criterion's score at the coefficients ``x = [k]`` or ``[k, k2]`` (scipy's convention)."""
        x = np.atleast_1d(np.asarray(x, dtype=float))
        return -self.score(float(x[0]), float(x[1]) if x.size > 1 else None)

    def score(self, k: float, k2: float | None = None) -> float:
        """The criterion's score at ``(k, k2)``, higher better (:meth:`Evaluation.score`)."""
        return self.evaluate(k, k2).score(self.criterion)

    def best(self, since: int = 0) -> Evaluation | None:
        """The evaluation with the best finite score among those from number ``since`` on (``None`` if none)."""
        finite = (e for e in self.history[since:] if math.isfinite(e.score(self.criterion)))
        return max(finite, key=lambda e: e.score(self.criterion), default=None)

    def posterior_model(self, order: int | None = None) -> Any:
        """The joint posterior model of the capture with ``order`` coefficients (default the objective's): a
        :class:`calib.pipeline.likelihood.PosteriorModel`, which imports this module."""
        if self.posterior is None:
            raise InputError("this objective has no posterior model: build it with calib.prepare(...).objective()")
        return self.posterior(self.order if order is None else order)

    def jax_amplitude(self) -> Callable[..., Array]:
        """A jitted JAX function ``(k, k2) -> amplitude``, differentiable, in float64.

        The arrays are moved to JAX and the function is traced under
        :func:`calib.float64`; call it (and its ``jax.grad``) inside that
        context too, or with JAX's float64 switched on.
        """
        import jax.numpy as jnp

        with float64():
            problem = self.problem.as_xp(jnp)
        single = _jitted_amplitude()
        offset = self.offset
        return lambda k, k2=None: single(problem, k, tied_coefficient2(k) + offset if k2 is None else k2)


def jax_amplitude(problem: AirProblem, k: Array, k2: Array = 0.0) -> Array:
    """Peak amplitude through ``jax.numpy`` (not jitted: for use inside jitted or vmapped code).

    ``problem`` may hold traced arrays: a capture, or one of a batch under ``jax.vmap``.
    """
    import jax.numpy as jnp

    return evaluate_peak(problem, k, k2, xp=jnp, with_fwhm=False)[0]


def batched_amplitude(problem: AirProblem, ks: Array, k2s: Array | None = None) -> Array:
    """Peak amplitude at many coefficients in one jitted ``vmap`` (compiled once per shape)."""
    import jax.numpy as jnp

    ks = jnp.asarray(ks)
    return _jitted_batch()(problem, ks, jnp.zeros_like(ks) if k2s is None else jnp.asarray(k2s))


@functools.cache
def _jitted_amplitude() -> Callable[..., Array]:
    return jit(jax_amplitude)


@functools.cache
def _jitted_batch() -> Callable[..., Array]:
    import jax

    return jit(lambda problem, ks, k2s: jax.vmap(lambda k, k2: jax_amplitude(problem, k, k2))(ks, k2s))
