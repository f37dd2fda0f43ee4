"""An emcee posterior over the coefficient(s) and the distance, of the model of the clock the result reports.

The likelihood is the one the objective carries
(:meth:`calib.pipeline.objective.Objective.posterior_model`, :mod:`calib.pipeline.likelihood`):
with the synthetic clock the joint model, the end face a tone whose
frequency is a nuisance parameter, the target a chirped tone, both in white
Gaussian noise, amplitudes and phases maximised out (the squared peak
amplitude over the noise power, Bretthorst 1988); with the end-face clock
the target term on that clock, which is data held fixed, and the end face's
noise that the clock carries added to the covariance and the intervals from
its closed form. Flat priors inside the bounds. The walkers start in a small
ball around a point estimate (distinct points, scaled by the Fisher errors),
the log-probability is vectorised (``vectorize=True``) over a jitted
``jax.vmap``, the sampler is seeded explicitly, and burn-in and thinning
follow from the autocorrelation time. A chain shorter than 50
autocorrelation times is reported as such. The moves are emcee's
differential-evolution mix (80 % DEMove, 20 % DESnookerMove), which on this
nearly Gaussian, strongly correlated posterior decorrelates in fewer steps
than the default stretch move (docs/benchmarks.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from calib.core.errors import InputError
from calib.core.jaxtools import float64
from calib.core.physics import tied_coefficient2
from calib.core.progress import progress
from calib.core.result import Status, search_result
from calib.pipeline.likelihood import batched_log_likelihood
from calib.pipeline.uncertainty import fisher_uncertainty, tone_frequency_std

from .base import Estimator
from .sweep import dense_sweep

if TYPE_CHECKING:
    from calib.core.result import CalibrationResult
    from calib.pipeline.objective import Objective

    from .base import Bounds

MIN_AUTOCORR_TIMES = 50


@dataclass(frozen=True)
class Emcee:
    """Affine-invariant ensemble sampling of the joint posterior.

    Parameters
    ----------
    walkers : int
        Ensemble size (even, at least twice the dimension plus two).
    steps : int
        Steps per walker.
    seed : int
        Seeds the walkers' start and the sampler's own random state.
    start : estimator, optional
        Point estimator for the start (default: the dense sweep, :func:`estimators.sweep.dense_sweep`).
    """

    walkers: int = 32
    steps: int = 800
    seed: int = 0
    start: Estimator | None = field(default=None, metadata={"estimator": True})
    name: ClassVar[str] = "emcee"
    max_order: ClassVar[int] = 2

    def minimize(self, objective: Objective, bounds: Bounds) -> CalibrationResult:
        """Sample the posterior inside ``bounds``: the median as ``x``, the posterior's covariance and intervals
        (:meth:`estimators.base.Estimator.minimize`)."""
        import emcee
        import jax.numpy as jnp

        order = len(bounds)
        ndim = order + 2
        if self.walkers < 2 * ndim + 2 or self.walkers % 2:     # ndim with the nuisance: either clock
            raise InputError(f"emcee needs an even number of walkers, at least {2 * ndim + 2}")
        if self.steps < 10:
            raise InputError("emcee needs at least 10 steps")
        posterior = objective.posterior_model(order)
        nuisance = posterior.fiber_frequency is not None     # the synthetic clock's end-face frequency
        ndim = order + 1 + nuisance
        start_estimator = self.start if self.start is not None else dense_sweep(order)
        first = objective.nfev
        point = start_estimator.minimize(objective, bounds)
        guess = objective.evaluate(point.x[0], point.x[1] if order == 2 else None)
        model = posterior.model

        # scales of the start ball: Fisher errors of the model (its clock is the fitted tone, or the end face)
        size = posterior.size
        fisher = fisher_uncertainty(posterior.noise, guess.distance_m, guess.amplitude, order=order)
        center = np.array([*point.x[:order], guess.distance_m])
        scales = np.sqrt(np.diag(fisher.covariance))
        lows = np.array([*(b[0] for b in bounds), center[-1] - 5e3 * scales[-1]])
        highs = np.array([*(b[1] for b in bounds), center[-1] + 5e3 * scales[-1]])
        if nuisance:
            f_f = posterior.fiber_frequency
            center, lows, highs = (np.concatenate([[v], a]) for v, a in
                                   ((f_f, center), (f_f - 5.0 / size, lows), (f_f + 5.0 / size, highs)))
            scales = np.concatenate([[tone_frequency_std(fisher.snr_fiber, size)], scales])

        with float64():
            jmodel = model.as_xp(jnp)

            def log_prob(thetas: np.ndarray) -> np.ndarray:
                inside = np.all((thetas > lows) & (thetas < highs), axis=1)   # flat priors inside the box
                with float64():
                    values = np.asarray(batched_log_likelihood(jmodel, jnp.asarray(thetas)))
                return np.where(inside & np.isfinite(values), values, -np.inf)

            rng = np.random.default_rng(self.seed)
            start = center + 0.1 * scales * rng.standard_normal((self.walkers, ndim))
            start = np.clip(start, lows + 1e-3 * (highs - lows), highs - 1e-3 * (highs - lows))
            moves = [(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)]
            sampler = emcee.EnsembleSampler(self.walkers, ndim, log_prob, vectorize=True, moves=moves)
            sampler.random_state = np.random.RandomState(self.seed).get_state()
            with progress(self.steps, "emcee") as bar:
                for _ in sampler.sample(start, iterations=self.steps):
                    bar.update()

        tau = np.asarray(sampler.get_autocorr_time(tol=0), dtype=float)
        tau_max = float(np.nanmax(tau)) if np.all(np.isfinite(tau)) else float(self.steps)
        burn = min(int(math.ceil(3 * tau_max)), self.steps // 2)
        thin = max(1, int(0.5 * np.nanmin(tau))) if np.all(np.isfinite(tau)) else 1
        chain = sampler.get_chain(discard=burn, thin=thin, flat=True)
        short = self.steps < MIN_AUTOCORR_TIMES * tau_max
        status = Status.CHAIN_SHORT if short else Status.CONVERGED
        names = ("fiber_frequency",) * nuisance + ("coefficient",) + (("coefficient2",) if order == 2 else ()) \
            + ("distance_m",)
        quantities = chain[:, int(nuisance):]          # the nuisance f_f is marginalised out
        median = np.median(quantities, axis=0)
        sampled = np.atleast_2d(np.cov(quantities, rowvar=False))
        # the end-face clock is data held fixed: its noise's share comes from the closed form
        clocked = 0.0 if nuisance else fisher_uncertainty(posterior.noise, guess.distance_m, guess.amplitude,
                                                          order=order, part="fiber").covariance
        covariance = sampled + clocked
        widen = np.sqrt(np.diag(covariance) / np.diag(sampled))
        intervals = {}
        for i, name in enumerate(names[int(nuisance):]):
            q = median[i] + widen[i] * (np.percentile(quantities[:, i], [2.5, 16, 84, 97.5]) - median[i])
            intervals[name] = {"68": [float(q[1]), float(q[2])], "95": [float(q[0]), float(q[3])]}
        n_effective = (self.steps - burn) * self.walkers / tau_max
        summary = {"walkers": self.walkers, "steps": self.steps, "burn_in": burn, "thin": thin,
                   "autocorr_time": {n: float(t) for n, t in zip(names, tau)}, "effective_samples": n_effective,
                   "acceptance": float(np.mean(sampler.acceptance_fraction)), "seed": self.seed,
                   "start": point.method}
        nfev = (objective.nfev - first) + self.walkers * (self.steps + 1)
        std = np.sqrt(np.diag(covariance))
        return search_result(
            x=median[:order], fun=-guess.amplitude, status=status, nfev=nfev, nit=self.steps, method=self.name,
            note=f"{n_effective:.0f} effective samples, autocorrelation {tau_max:.1f} steps",
            coefficient=float(median[0]),
            coefficient2=float(median[1]) if order == 2 else tied_coefficient2(float(median[0])),
            distance_m=float(median[-1]), coefficient_std=float(std[0]),
            coefficient2_std=float(std[1]) if order == 2 else math.nan, distance_std_m=float(std[-1]),
            covariance=covariance, covariance_names=names[int(nuisance):], intervals=intervals, chain=summary,
            samples=quantities)
