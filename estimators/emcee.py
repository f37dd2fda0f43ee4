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
autocorrelation times is reported as such. The moves: an independence proposal from Laplace's approximation
of the posterior at the start (the log-likelihood's Hessian by finite differences over every parameter, the
nuisance included: :func:`calib.pipeline.uncertainty.finite_hessian`), a multivariate Student t
(:data:`PROPOSAL_DOF` degrees of freedom, :data:`PROPOSAL_SCALE` times its scale), for
:data:`INDEPENDENCE_SHARE` of the steps, and emcee's differential-evolution mix (80 % DEMove, 20 %
DESnookerMove) for the rest. On this nearly Gaussian posterior the independence proposal is accepted most of
the time and each walker's successive samples are nearly independent: the autocorrelation time falls from
~20-40 steps (DE alone) to a few (docs/benchmarks.md). The proposal is fixed, so the chain is a valid
Metropolis-Hastings chain whatever the approximation's quality; its tails are heavier than a Gaussian's, and
where the posterior is not the approximation the DE moves do the work and the autocorrelation time says so.
The walkers start from draws of the approximation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from calib.core.errors import InputError
from calib.core.jaxtools import float64
from calib.core.physics import tied_coefficient2
from calib.core.progress import progress
from calib.core.result import Status, search_result
from calib.pipeline.likelihood import batched_log_likelihood
from calib.pipeline.uncertainty import finite_hessian, fisher_uncertainty, tone_frequency_std

from .base import Estimator, bounded
from .sweep import dense_sweep

if TYPE_CHECKING:
    from calib.core.result import CalibrationResult
    from calib.pipeline.objective import Objective

    from .base import Bounds

MIN_AUTOCORR_TIMES = 50
INDEPENDENCE_SHARE = 0.7
"""The share of the moves that are independence proposals (the rest DE)."""
TUNE_FRACTION = 0.15
"""The share of the steps that DE moves alone take first (burn-in, from the approximation's draws): their
second half's mean centres the independence proposal (a point estimate of the objective sits a few posterior
stds off the joint posterior's centre, the end face's frequency being fitted apart)."""
HESSIAN_STEP = 0.5
"""The finite differences' steps for the proposal's Hessian, in the start ball's scales (Fisher stds)."""
PROPOSAL_DOF = 5.0
"""Degrees of freedom of the Student-t independence proposal (heavier tails than the posterior's Gaussian)."""
PROPOSAL_SCALE = 1.2
"""The proposal's scale over the first phase's covariance (a little wider: the ratio of the densities then
stays bounded where the posterior is nearly Gaussian)."""


def laplace_covariance(log_prob: Any, center: np.ndarray, steps: np.ndarray) -> np.ndarray | None:
    """Laplace's approximation of the posterior's covariance at ``center``: the inverse of minus the
    log-probability's Hessian (:func:`calib.pipeline.uncertainty.finite_hessian`, ``log_prob`` vectorised over
    points); ``None`` where it is not positive definite (no maximum there)."""
    hessian = finite_hessian(log_prob, center, steps)
    if not np.all(np.isfinite(hessian)):
        return None
    try:
        covariance = np.linalg.inv(-hessian)
        np.linalg.cholesky(covariance)
    except np.linalg.LinAlgError:
        return None
    return 0.5 * (covariance + covariance.T)


def independence_move(mean: np.ndarray, covariance: np.ndarray, *, dof: float = PROPOSAL_DOF,
                      scale: float = PROPOSAL_SCALE) -> Any:
    """An emcee Metropolis-Hastings move proposing each walker's next point from a multivariate Student t
    around ``mean`` with shape ``scale**2 covariance``, independent of where it is; ``None`` where the
    covariance is not positive definite."""
    import emcee

    try:
        chol = scale * np.linalg.cholesky(np.asarray(covariance, dtype=float))
    except np.linalg.LinAlgError:
        return None
    d = mean.size

    def log_q(x: np.ndarray) -> np.ndarray:
        z = np.linalg.solve(chol, (x - mean).T)
        return -0.5 * (dof + d) * np.log1p(np.sum(z * z, axis=0) / dof)

    def proposal(coords: np.ndarray, random: np.random.RandomState) -> tuple[np.ndarray, np.ndarray]:
        n = coords.shape[0]
        z = random.standard_normal((n, d)) / np.sqrt(random.chisquare(dof, n) / dof)[:, None]
        new = mean + z @ chol.T
        return new, log_q(coords) - log_q(new)      # ln q(x) - ln q(x') for an independence proposal

    return emcee.moves.MHMove(proposal)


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

    walkers: int = bounded(32, 2, 1024)
    steps: int = bounded(800, 1, 100_000)
    seed: int = bounded(0, 0, 2**63 - 1)
    start: Estimator | None = field(default=None, metadata={"estimator": True})
    name: ClassVar[str] = "emcee"
    max_order: ClassVar[int] = 2
    max_evaluations: ClassVar[int] = 4_000_000
    """The most likelihood evaluations a run may ask for (``walkers * steps``): about an hour on one core."""

    def __post_init__(self) -> None:
        if self.walkers * self.steps > self.max_evaluations:
            raise InputError(f"method 'emcee': walkers x steps = {self.walkers * self.steps:,} evaluations, over "
                             f"{self.max_evaluations:,}: fewer steps (the chain's effective samples say how many "
                             "it needs)")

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
        model = posterior.credited(guess.amplitude)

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
            # the end face's tone as the model credits it (no more than the method's floor: PosteriorModel.credited)
            credited_snr = 2 * posterior.noise.fiber_amplitude ** 2 / (model.noise_fiber * posterior.noise.size)
            scales = np.concatenate([[tone_frequency_std(credited_snr, size)], scales])

        with float64():
            jmodel = model.as_xp(jnp)

            def log_prob(thetas: np.ndarray) -> np.ndarray:
                inside = np.all((thetas > lows) & (thetas < highs), axis=1)   # flat priors inside the box
                with float64():
                    values = np.asarray(batched_log_likelihood(jmodel, jnp.asarray(thetas)))
                return np.where(inside & np.isfinite(values), values, -np.inf)

            rng = np.random.default_rng(self.seed)
            laplace = laplace_covariance(log_prob, center, HESSIAN_STEP * scales)
            if laplace is None:
                start = center + 0.1 * scales * rng.standard_normal((self.walkers, ndim))
            else:
                start = rng.multivariate_normal(center, laplace, size=self.walkers, method="cholesky")
            start = np.clip(start, lows + 1e-3 * (highs - lows), highs - 1e-3 * (highs - lows))
            de = [(emcee.moves.DEMove(), 0.8), (emcee.moves.DESnookerMove(), 0.2)]
            tune = max(2, int(TUNE_FRACTION * self.steps)) if laplace is not None else 0
            steps = self.steps - tune
            random = np.random.RandomState(self.seed)
            move = None
            with progress(self.steps, "emcee") as bar:
                if tune and laplace is not None:        # DE from the approximation's draws: the posterior's centre
                    tuning = emcee.EnsembleSampler(self.walkers, ndim, log_prob, vectorize=True, moves=de)
                    tuning.random_state = random.get_state()
                    for _ in tuning.sample(start, iterations=tune):
                        bar.update()
                    middle = tuning.get_chain(discard=tune // 2, flat=True).mean(axis=0)
                    move = independence_move(middle, laplace)
                    start, random = tuning.get_last_sample(), tuning.random_state
                moves = de if move is None else [(move, INDEPENDENCE_SHARE)] + [
                    (m, w * (1 - INDEPENDENCE_SHARE)) for m, w in de]
                sampler = emcee.EnsembleSampler(self.walkers, ndim, log_prob, vectorize=True, moves=moves)
                sampler.random_state = random if isinstance(random, tuple) else random.get_state()
                for _ in sampler.sample(start, iterations=steps):
                    bar.update()

        tau = np.asarray(sampler.get_autocorr_time(tol=0), dtype=float)
        tau_max = float(np.nanmax(tau)) if np.all(np.isfinite(tau)) else float(steps)
        burn = min(int(math.ceil(3 * tau_max)), steps // 2)
        thin = max(1, int(0.5 * np.nanmin(tau))) if np.all(np.isfinite(tau)) else 1
        chain = sampler.get_chain(discard=burn, thin=thin, flat=True)
        short = steps < MIN_AUTOCORR_TIMES * tau_max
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
        n_effective = (steps - burn) * self.walkers / tau_max
        summary = {"walkers": self.walkers, "steps": self.steps, "tuning_steps": tune, "burn_in": tune + burn,
                   "thin": thin,
                   "independence_proposal": move is not None,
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
