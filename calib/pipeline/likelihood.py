"""The joint log-likelihood of a prepared capture: end-face tone and chirped target in white noise.

For a tone in white Gaussian noise, with its amplitude and phase maximised
(or marginalised: Bretthorst 1988, *Bayesian Spectrum Analysis*), the
log-likelihood of its frequency is the periodogram at that frequency over
the noise variance: with ``a_hat(f) = (2/N) sum y[n] exp(-2j pi f n)``,

    log L(f) = N |a_hat(f)|**2 / (4 sigma**2) = |a_hat(f)|**2 / P,

``P = 4 sigma**2 / N`` being the mean squared normalised amplitude of the
noise, which the spectrum shows away from its peaks. The end face and the
target occupy separate bands, so their terms add:

    log L(f_f, k, [k2], R) = |a_f(f_f)|**2 / P_f + |a_t(f_f, k, k2, R)|**2 / P_t,

where ``a_t`` is the target band demodulated by the end-face tone ``f_f`` and
read on the clock ``pi * 2 f_f * n * (1 - k n [+ k2 n**2])`` (the synthetic
clock of :mod:`calib.pipeline.compensation`) at the frequency of air range ``R``: the
normalised amplitude of the chirped-tone model. The compensated record is
integrated over the clock, whose Jacobian ``1 - 2 k n`` differs from 1 by
``~1e-5``.

The function is written against an array namespace: under ``jax.numpy`` it
is differentiable and ``vmap``-able over parameter sets (emcee walkers).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from types import ModuleType
from typing import TYPE_CHECKING, Protocol

import numpy as np

from calib.core.jaxtools import jit, pytree
from calib.core.physics import tied_coefficient2
from calib.dsp.dtft import LocalSpectrum, evaluate, local_spectrum

from .compensation import AirProblem, air_problem
from .objective import air_frequency, compensated_spectrum
from .uncertainty import NoiseModel

if TYPE_CHECKING:
    from calib.core.jaxtools import Array

    from .peaks import PeakFit
    from .reference import ReferenceResampled
    from .separation import Separated

FIBER_REACH_BINS = 16.0
"""Half width (bins) of the local DTFT the end-face term is read on."""


@pytree
@dataclass(frozen=True)
class JointModel:
    """Everything the joint log-likelihood needs (arrays numpy or JAX).

    Attributes
    ----------
    fiber_spectrum : LocalSpectrum
        DTFT of the reference-resampled record near the end face (in its samples, ``step`` half cycles each).
    template : AirProblem
        The synthetic-clock problem at the fitted end-face frequency; its
        carrier, clock and scale are rebuilt for each ``f_f``.
    target_carrier : float
        Baseband frequency of the target band (cycles per half cycle, as ``f_f`` and the problem).
    range_per_cycle_m : float
        ``c * tau_ref``: range of one cycle per half cycle.
    step : float
        Half cycles per sample of the record ``fiber_spectrum`` was read on.
    noise_fiber, noise_target : float
        ``P`` near each peak (mean squared normalised noise amplitude).
    order : int
    """

    fiber_spectrum: LocalSpectrum
    template: AirProblem
    target_carrier: float
    range_per_cycle_m: float
    noise_fiber: float
    noise_target: float
    order: int = 1
    step: float = 1.0

    STATIC = ("order",)

    def problem_at(self, fiber_frequency: Array, xp: ModuleType = np) -> AirProblem:
        """The synthetic-clock problem for an end-face frequency ``f_f`` (density ``2 f_f``)."""
        density = 2 * fiber_frequency
        carrier = self.target_carrier - fiber_frequency
        n = xp.arange(self.template.clock_base.shape[0]) * self.template.spacing
        return replace(self.template, carrier=carrier, clock_base=math.pi * density * n,
                       clock_end=math.pi * density * self.template.last, kappa0=2 * carrier / density,
                       range_per_radian_m=density * self.range_per_cycle_m / 2)

    def log_likelihood(self, theta: Array, xp: ModuleType = np) -> Array:
        """``log L`` at ``theta = (f_f, k, [k2], R_air)`` (``f_f`` in cycles per half cycle)."""
        f_f, k = theta[0], theta[1]
        k2 = theta[2] if self.order == 2 else tied_coefficient2(k)
        distance = theta[-1]
        fiber = evaluate(self.fiber_spectrum, f_f * self.step, xp=xp)
        problem = self.problem_at(f_f, xp)
        _, spec, step = compensated_spectrum(problem, k, k2, xp=xp)
        target = evaluate(spec, air_frequency(problem, distance, step), xp=xp)
        return (_power(fiber) / self.noise_fiber) + (_power(target) / self.noise_target)

    def as_xp(self, xp: ModuleType) -> JointModel:
        """The same model with its arrays in namespace ``xp``."""
        spec = self.fiber_spectrum
        return replace(self, fiber_spectrum=spec._replace(moments=xp.asarray(spec.moments),
                                                          block_centers=xp.asarray(spec.block_centers)),
                       template=self.template.as_xp(xp))


@pytree
@dataclass(frozen=True)
class TargetModel:
    """The target term alone, on a clock that is data: the end-face clock (arrays numpy or JAX).

    The end-face clock is the measured end-face phase, not a model with a
    frequency to fit: ``log L(k, [k2], R) = |a_t(k, k2, R)|**2 / P_t`` with
    the clock held at the data. The end face's own noise, which the clock
    carries into every estimate, is added to the posterior's covariance from
    its closed form (:func:`calib.pipeline.uncertainty.fisher_uncertainty`, ``part="fiber"``).

    Attributes
    ----------
    problem : AirProblem
        The end-face-clock problem of the capture.
    noise_target : float
    order : int
    """

    problem: AirProblem
    noise_target: float
    order: int = 1

    STATIC = ("order",)

    def log_likelihood(self, theta: Array, xp: ModuleType = np) -> Array:
        """``log L`` at ``theta = (k, [k2], R_air)``."""
        k = theta[0]
        k2 = theta[1] if self.order == 2 else tied_coefficient2(k)
        problem = self.problem
        _, spec, step = compensated_spectrum(problem, k, k2, xp=xp)
        return _power(evaluate(spec, air_frequency(problem, theta[-1], step), xp=xp)) / self.noise_target

    def as_xp(self, xp: ModuleType) -> TargetModel:
        """The same model with its arrays in namespace ``xp``."""
        return replace(self, problem=self.problem.as_xp(xp))


def _power(z: Array) -> Array:
    return z.real**2 + z.imag**2


def batched_log_likelihood(model: JointModel | TargetModel, thetas: Array) -> Array:
    """``log L`` at each row of ``thetas`` through JAX (jitted once per shape; inside ``calib.float64()``)."""
    return _batched_log_likelihood()(model, thetas)


@functools.cache
def _batched_log_likelihood() -> Callable[[JointModel | TargetModel, Array], Array]:
    import jax
    import jax.numpy as jnp

    return jit(lambda model, thetas: jax.vmap(lambda theta: model.log_likelihood(theta, xp=jnp))(thetas))


@dataclass(frozen=True)
class PosteriorModel:
    """What a posterior sampler needs of one capture.

    Attributes
    ----------
    model : JointModel or TargetModel
        The log-likelihood: the joint model (synthetic clock, the end-face
        frequency a nuisance parameter) or the target term on the end-face clock.
    noise : NoiseModel
        Its white-noise model, of the model's clock: the Fisher covariance
        there scales a sampler's start (and, for the end-face clock, gives
        what the clock's own noise adds).
    fiber_frequency : float or None
        Fitted end-face frequency (cycles per sample), the nuisance parameter's
        estimate; ``None`` for the end-face clock (no nuisance parameter).
    size : int
        Reference-resampled samples ``N``.
    """

    model: JointModel | TargetModel
    noise: NoiseModel
    fiber_frequency: float | None
    size: int

    @property
    def clock(self) -> str:
        """The model's clock, ``"synthetic"`` (joint model) or ``"end-face"`` (target term)."""
        return self.noise.clock

    def credited(self, amplitude: float) -> JointModel | TargetModel:
        """The log-likelihood with each tone credited no more than the method's own accuracy, as the Fisher
        covariance credits it (:data:`calib.pipeline.uncertainty.MAX_SNR_PER_SAMPLE`; the target at
        ``amplitude``, its compensated one): a noise-free capture's posterior is then the processing floor's,
        not a width the processing cannot reach, and its log-likelihood ~``5e4 N`` rather than ~``1e15``,
        whose float64 rounding (~0.5) is the posterior's own scale."""
        from .uncertainty import effective_noise_power

        size = self.noise.size
        target = effective_noise_power(self.model.noise_target, max(amplitude, 1e-300), size)
        if isinstance(self.model, JointModel):
            fiber = effective_noise_power(self.model.noise_fiber, self.noise.fiber_amplitude, size)
            return replace(self.model, noise_fiber=fiber, noise_target=target)
        return replace(self.model, noise_target=target)


class _Prepared(Protocol):
    """What the models read of a :class:`calib.pipeline.preparation.Prepared` (which imports this module)."""

    @property
    def problem(self) -> AirProblem: ...
    @property
    def noise_target(self) -> float: ...
    @property
    def noise_fiber(self) -> float: ...
    @property
    def separated(self) -> Separated: ...
    @property
    def resampled(self) -> ReferenceResampled: ...
    @property
    def fiber(self) -> PeakFit: ...
    @property
    def range_per_cycle_m(self) -> float: ...


def target_model(prepared: _Prepared, *, order: int = 1) -> TargetModel:
    """The target term of a :class:`calib.Prepared` capture on its end-face clock."""
    if prepared.problem.clock != "end-face":
        raise ValueError("the target model is the end-face clock's; the synthetic clock has the joint model")
    return TargetModel(problem=prepared.problem, noise_target=prepared.noise_target, order=order)


def joint_model(prepared: _Prepared, *, order: int = 1) -> JointModel:
    """The joint model of a :class:`calib.Prepared` capture."""
    sep = prepared.separated
    step = prepared.resampled.step
    template = air_problem(sep, fiber_frequency=prepared.fiber.frequency,
                           range_per_cycle_m=prepared.range_per_cycle_m, clock="synthetic", step=step)
    size = prepared.resampled.size
    fiber_spectrum = local_spectrum(prepared.resampled.samples, prepared.fiber.frequency, FIBER_REACH_BINS / size)
    return JointModel(fiber_spectrum=fiber_spectrum, template=template, target_carrier=sep.target.carrier / step,
                      range_per_cycle_m=prepared.range_per_cycle_m * step, noise_fiber=prepared.noise_fiber,
                      noise_target=prepared.noise_target, order=order, step=float(step))
