"""The number of coefficients, chosen by the data: a likelihood-ratio test of two against one.

:func:`choose_order` fits both models by the dense sweep and reports an :class:`OrderTest`: the statistic,
its p-value, both fits, the weights that average the two models' distances and what the choice leaves open
on the coefficients.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from calib.core.fibres import FIBRES, fibre
from calib.core.physics import NOMINAL_VG_M_PER_S, coefficient, coefficient2_offset, default_bounds, tied_coefficient2
from calib.core.result import CalibrationResult
from calib.pipeline.preparation import CLOCK_DISTANCE_FLOOR, Prepared
from calib.pipeline.uncertainty import effective_noise_power, finite_hessian, fisher_uncertainty

from .settings import check_bounds

if TYPE_CHECKING:
    from calib.pipeline.objective import Evaluation

ORDER_THRESHOLD = 2.0
"""Two coefficients when they raise the joint log-likelihood by more than 1 (the likelihood-ratio statistic
``2 dlogL`` above 2, Akaike's criterion for one more parameter). A cubic residual left in the data biases the
one-coefficient distance; the criterion errs towards the larger, unbiased model, whose uncertainty says what
it costs."""


AVERAGE_PENALTY = 0.0
"""The penalty on the likelihood ratio in the averaging weights (:meth:`OrderTest.weight`): none, where
Akaike's weights take 2. The two-coefficient fit is unbiased with or without ``beta3``, the one-coefficient
fit only without; a penalty pulls the average towards the fit that may be biased.
The order reported stays Akaike's (:data:`ORDER_THRESHOLD`)."""


ORDER_DISTANCE_FLOOR = CLOCK_DISTANCE_FLOOR
"""...and when they move the distance by more than this fraction of the range resolution ``c tau_ref / N``
(22 nm in the paper's scene). Noise-free captures leave processing residuals (band edges, interpolation) that
a second coefficient absorbs by a large likelihood ratio while moving the distance by a few nm (the hard
cases of tests/cases.py); a second coefficient that moves nothing a user can see is not taken."""


EVIDENCE_STEP = 0.5
"""The steps of the finite differences that read the log-likelihood's curvature at each fit, in the Fisher
stds of its coefficients (:func:`order_evidence`)."""


FIBRE_FALSE_ALARM = 1e-3
"""The false-alarm probability of the test that a capture's coefficients contradict the fibre named
(:func:`fibre_test`): a named fibre's priors are dropped, and a warning says so, when either coefficient lies
further from its prior than a Gaussian's two-sided 0.05 % (3.48 sigma of the prior and the data together; two
tests, so that the fibre is refused wrongly at most 0.1 % of the time)."""


@dataclass(frozen=True)
class FibrePrior:
    """The priors a named fibre gives the coefficients (:data:`calib.core.fibres.FIBRES`, its tolerances as
    standard uncertainties): on ``|k|`` from ``beta2`` (:func:`calib.core.physics.coefficient`; the sign follows
    the sweep direction, which the prior leaves to the data) and on ``delta = k2 - 2 k**2`` from ``beta3``
    (:func:`calib.core.physics.coefficient2_offset`)."""

    name: str
    k: tuple[float, float]
    delta: tuple[float, float]

    @classmethod
    def of(cls, name: str, tau_ref_s: float, vg_m_per_s: float = NOMINAL_VG_M_PER_S) -> FibrePrior:
        """The priors of the table's fibre ``name`` on a reference of delay ``tau_ref_s``."""
        f = fibre(name)
        (_, mean, std), = coefficient2_prior(tau_ref_s, vg_m_per_s, [f.name])
        return cls(name=f.name, k=k_prior(f.name, tau_ref_s, vg_m_per_s), delta=(mean, std))


def k_prior(name: str, tau_ref_s: float, vg_m_per_s: float = NOMINAL_VG_M_PER_S) -> tuple[float, float]:
    """The prior on ``|k|`` the table's fibre ``name`` gives: its ``beta2`` and that tolerance's std through
    :func:`calib.core.physics.coefficient`."""
    f = FIBRES[name]
    return (abs(coefficient(f.beta2_s2_per_m, vg_m_per_s, tau_ref_s)),
            abs(coefficient(f.beta2_std_s2_per_m, vg_m_per_s, tau_ref_s)))


def _two_sided(z: float) -> float:
    return math.erfc(abs(z) / math.sqrt(2))


def fibre_test(prior: FibrePrior, k: float, var_k: float, delta: float, var_delta: float) -> dict[str, Any]:
    """Whether a capture's coefficients agree with the fibre named: ``|k|`` (variance ``var_k``) against the
    prior on ``|k|``, ``delta`` (``var_delta``: the two-coefficient fit's) against the prior on ``delta``, each by
    its two-sided normal p-value. The fibre stands where both p-values are at least half
    :data:`FIBRE_FALSE_ALARM`; then both priors are ``used``, else neither (the reference is not that fibre),
    and a ``warnings`` line says which coefficient refused it."""
    out: dict[str, Any] = {"name": prior.name, "false_alarm": FIBRE_FALSE_ALARM, "warnings": []}
    what = {"k": "k (the fibre's beta2)", "delta": "k2 - 2 k**2 (the fibre's beta3)"}
    for key, value, var in (("k", abs(k), var_k), ("delta", delta, var_delta)):
        mean, std = getattr(prior, key)
        z = (value - mean) / math.sqrt(std**2 + max(var, 0.0))
        p = _two_sided(z) if math.isfinite(z) else 0.0
        out[key] = {"prior_mean": mean, "prior_std": std, "value": value, "data_var": max(var, 0.0), "z": z,
                    "p_value": p}
        if p < FIBRE_FALSE_ALARM / 2:
            out["warnings"].append(
                f"{what[key]} = {value:.4g} lies {z:+.1f} sigma from fibre {prior.name}'s prior {mean:.4g} "
                f"+/- {std:.2g} (p = {p:.2g} < {FIBRE_FALSE_ALARM / 2:g}): the reference is not that fibre, or not "
                "within its datasheet's tolerance; its priors are not used (the order by the table's evidence)")
    for key in ("k", "delta"):
        out[key]["used"] = not out["warnings"]
    return out


def within_fibre(x: np.ndarray, covariance: np.ndarray, test: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """``(k, k2, distance)`` and their covariance under a named fibre's priors (those :func:`fibre_test` kept).

    ``x`` and ``covariance`` are a two-coefficient fit and its (Fisher) covariance, at ``delta`` anywhere (the
    free fit's, or a fit with ``delta`` held at the prior's mean). With ``delta`` known, ``(k, distance)`` are
    the fit's moved along their regression on ``delta`` to it, with the conditional covariance; ``delta``'s
    posterior is its prior times the data's Gaussian (the free fit's ``test["delta"]``), and its variance
    returns through the regression. The prior on ``|k|`` is a Gaussian update of the result. Linear in ``delta``
    about ``x``: exact for a Gaussian likelihood."""
    x = np.asarray(x, dtype=float).copy()
    c = np.asarray(covariance, dtype=float)
    k, k2 = float(x[0]), float(x[1])
    row = test["delta"]
    if row["used"]:
        delta_x, var_x, with_delta = delta_of(c, k, k2)
        prior_mean, prior_std = row["prior_mean"], row["prior_std"]
        data_var = row["data_var"] if math.isfinite(row["data_var"]) else 0.0
        precision = 1 / prior_std**2 + (1 / data_var if data_var > 0 else 0.0)
        post_var = 1 / precision
        post = (prior_mean / prior_std**2 + (row["value"] / data_var if data_var > 0 else 0.0)) / precision
        beta = with_delta / var_x if var_x > 0 else np.zeros_like(with_delta)
        moved = x + beta * (post - delta_x)
        conditional = c - np.outer(with_delta, with_delta) / var_x if var_x > 0 else c
        keep = [0] + list(range(2, len(x)))       # (k, distance): k2 follows from k and delta
        cov_kd = conditional[np.ix_(keep, keep)] + np.outer(beta[keep], beta[keep]) * post_var
        k = float(moved[0])
        x = moved
        x[1] = tied_coefficient2(k) + post
        # (k, delta, d) -> (k, k2 = 2 k**2 + delta, d)
        n = len(x)
        full = np.zeros((n, n))
        full[np.ix_(keep, keep)] = cov_kd
        full[1, 1] = post_var
        full[1, keep] = full[keep, 1] = beta[keep] * post_var
        jacobian = np.eye(n)
        jacobian[1, 0] = 4 * k
        c = jacobian @ full @ jacobian.T
    row = test["k"]
    if row["used"]:
        mean = math.copysign(row["prior_mean"], x[0])
        gain = c[:, 0] / (c[0, 0] + row["prior_std"] ** 2)
        x = x + gain * (mean - x[0])
        c = c - np.outer(gain, c[0, :])
    return x, 0.5 * (c + c.T)


def coefficient2_prior(tau_ref_s: float, vg_m_per_s: float = NOMINAL_VG_M_PER_S,
                       fibres: Sequence[str] | None = None, *, k: float | None = None,
                       var_k: float = 0.0) -> tuple[tuple[float, float, float], ...]:
    """The prior on ``delta = k2 - 2 k**2`` the fibre table gives (:data:`calib.core.fibres.FIBRES`, through
    :func:`calib.core.physics.coefficient2_offset`): ``(weight, mean, std)`` of a Gaussian per fibre, the fibres
    ``fibres`` (default: every one in the table) at equal odds before the data; given the capture's ``k``
    (variance ``var_k``), each fibre's odds times the likelihood of ``|k|`` under its ``beta2``
    (:class:`FibrePrior`): ``beta2`` says which fibre the reference is, and so which ``beta3`` it has. Where no
    fibre's ``beta2`` is within reach of ``k`` (every likelihood below 1e-300 of the best's), equal odds."""
    names = list(FIBRES) if fibres is None else list(fibres)
    scale = abs(coefficient2_offset(1.0, vg_m_per_s, tau_ref_s))
    weights = np.ones(len(names))
    if k is not None and len(names) > 1:
        logs = []
        for n in names:
            mean, std = k_prior(n, tau_ref_s, vg_m_per_s)
            var = std ** 2 + max(var_k, 0.0)
            logs.append(-0.5 * (abs(k) - mean) ** 2 / var - 0.5 * math.log(var) if var > 0 else -math.inf)
        top = max(logs)
        if math.isfinite(top):
            weights = np.exp(np.array(logs) - top)
    weights = weights / weights.sum()
    return tuple((float(w), coefficient2_offset(FIBRES[n].beta3_s3_per_m, vg_m_per_s, tau_ref_s),
                  scale * FIBRES[n].beta3_std_s3_per_m) for w, n in zip(weights, names))


def _normal(x: float, mean: float, std: float) -> float:
    return math.exp(-0.5 * ((x - mean) / std) ** 2) / (math.sqrt(2 * math.pi) * std)


def prior_posterior(delta: float, spread: float,
                    prior: Sequence[tuple[float, float, float]]) -> tuple[float, list[float], float, float]:
    """A Gaussian likelihood ``N(delta, spread)`` of ``delta = k2 - 2 k**2`` under the mixture ``prior``
    (:func:`coefficient2_prior`): the log of ``integral likelihood x prior`` (per unit ``delta``: the evidence's
    factor), each component's posterior weight, and the posterior's mean and variance."""
    joint = [w * _normal(m, delta, math.hypot(spread, s)) for w, m, s in prior]
    total = sum(joint)
    if not total > 0:
        nearest = min(range(len(prior)), key=lambda j: abs(prior[j][1] - delta) / math.hypot(spread, prior[j][2]))
        joint = [float(j == nearest) for j in range(len(prior))]
        total, log_total = 1.0, -0.5 * ((prior[nearest][1] - delta) / math.hypot(spread, prior[nearest][2])) ** 2
    else:
        log_total = math.log(total)
    weights = [j / total for j in joint]
    means, variances = [], []
    for _, m, s in prior:
        precision = 1 / spread**2 + 1 / max(s, 1e-300) ** 2
        variances.append(1 / precision)
        means.append((delta / spread**2 + m / max(s, 1e-300) ** 2) / precision)
    mean = sum(r * m for r, m in zip(weights, means))
    variance = sum(r * (v + m * m) for r, v, m in zip(weights, variances, means)) - mean * mean
    return log_total, weights, mean, max(variance, 0.0)


def delta_of(covariance: np.ndarray, k: float, k2: float) -> tuple[float, float, np.ndarray]:
    """``delta = k2 - 2 k**2`` at ``(k, k2)``, its variance under ``covariance`` (of ``(k, k2, ...)``, to first
    order in ``k``) and the covariance of every entry with it."""
    c = np.asarray(covariance, dtype=float)
    g = np.zeros(c.shape[0])
    g[:2] = -4 * k, 1.0
    return k2 - tied_coefficient2(k), float(g @ c @ g), c @ g


@dataclass(frozen=True)
class Evidence:
    """Each model's marginal likelihood (Laplace), and the models' posterior probabilities (even prior odds).

    Attributes
    ----------
    log_evidence : dict
        ``log Z`` of the one- and two-coefficient models, up to a constant they share (the likelihood's
        normalisation and the prior on ``k``).
    probabilities : dict
        ``Z_m / (Z_1 + Z_2)``.
    covariances : dict
        Each model's covariance of its coefficients from the log-likelihood's own curvature at its fit.
    fibres : dict
        Each fibre's posterior probability under the two-coefficient model (:func:`prior_posterior`).
    curvature : str
        ``"likelihood"``, or ``"fisher"`` where the finite differences gave no maximum (the Fisher covariance
        stands in).
    scale : float
        The log-likelihood per squared compensated amplitude, ``log L = scale A**2`` (:func:`model_evidence`).
    """

    log_evidence: dict[int, float]
    probabilities: dict[int, float]
    covariances: dict[int, np.ndarray]
    fibres: dict[str, float]
    curvature: str = "likelihood"
    scale: float = math.nan

    def record(self) -> dict[str, Any]:
        """The JSON part of a result's ``order_test``."""
        return {"log_evidence": {str(o): v for o, v in self.log_evidence.items()},
                "probability": {str(o): v for o, v in self.probabilities.items()},
                "fibres": self.fibres, "curvature": self.curvature}


def order_evidence(log_likelihood: dict[int, Any], fits: dict[int, np.ndarray], fisher: dict[int, np.ndarray],
                   prior: Sequence[tuple[float, float, float]], names: Sequence[str] = ()) -> Evidence:
    """Both models' evidence by Laplace's approximation around their fits, under the fibre table's prior on
    ``k2 - 2 k**2`` (:func:`coefficient2_prior`; ``names``: its fibres, for the record).

    ``log_likelihood[m](x)`` is the model's log-likelihood at its coefficients ``x`` (its amplitudes and
    phases maximised out); ``fits[m]`` its maximum; ``fisher[m]`` the Fisher covariance there, which sets the
    finite differences' steps (:data:`EVIDENCE_STEP`). ``log Z_m = log L_m + (d_m / 2) log 2 pi + 1/2 log det
    Sigma_m + log prior``, ``Sigma_m`` the inverse of minus the log-likelihood's Hessian; the prior on ``k`` is
    the same in both and cancels; the two-coefficient model's integral over ``k2`` is its Gaussian in
    ``delta = k2 - 2 k**2`` (to first order in ``k``) integrated against the prior (:func:`prior_posterior`):
    the Occam factor a second coefficient pays. One coefficient is ``delta = 0``, which no real fibre has.
    """
    covariances: dict[int, np.ndarray] = {}
    logs: dict[int, float] = {}
    curvature = "likelihood"
    for order in (1, 2):
        x = np.asarray(fits[order], dtype=float)[:order]
        f = log_likelihood[order]
        f0 = float(f(x))
        h = EVIDENCE_STEP * np.sqrt(np.diag(np.atleast_2d(fisher[order]))[:order])
        def batch(points: np.ndarray, f: Any = f) -> np.ndarray:
            return np.array([f(p) for p in points])

        hessian = finite_hessian(batch, x, h)
        try:
            covariance = np.linalg.inv(-hessian)
            np.linalg.cholesky(covariance)
        except np.linalg.LinAlgError:
            covariance, curvature = np.atleast_2d(np.asarray(fisher[order], dtype=float))[:order, :order], "fisher"
        covariances[order] = covariance
        logs[order] = f0 + 0.5 * order * math.log(2 * math.pi) + 0.5 * math.log(max(np.linalg.det(covariance),
                                                                                     1e-300))
    delta, var_delta, _ = delta_of(covariances[2], *(float(v) for v in np.asarray(fits[2], dtype=float)[:2]))
    log_prior, fibres, _, _ = prior_posterior(delta, math.sqrt(max(var_delta, 1e-300)), prior)
    logs[2] += log_prior        # 2 pi sqrt(det) times the prior's mean over the Gaussian of delta
    top = max(logs.values())
    weights = {o: math.exp(v - top) for o, v in logs.items()}
    total = sum(weights.values())
    return Evidence(log_evidence=logs, probabilities={o: w / total for o, w in weights.items()},
                    covariances=covariances, curvature=curvature,
                    fibres={str(n): float(w) for n, w in zip(names or range(len(prior)), fibres)})


def within_prior(covariance: np.ndarray, k: float, k2: float,
                 prior: Sequence[tuple[float, float, float]]) -> dict[str, float]:
    """The two-coefficient model's ``k`` and distance under the fibre table's prior on ``delta = k2 - 2 k**2``
    (:func:`coefficient2_prior`): the Gaussian of ``(k, k2, distance)`` (``covariance``, at the fit ``(k, k2)``)
    times the prior in ``delta`` (:func:`prior_posterior`). Returns the shifts of ``k`` and of the distance from
    the fit's and the variances removed from each (``beta**2 (var_delta - var_posterior)``, ``beta`` the
    regression of each on ``delta``)."""
    delta, var_delta, with_delta = delta_of(covariance, k, k2)
    if not var_delta > 0:
        return dict(shift_k=0.0, shift_d=0.0, less_var_k=0.0, less_var_d=0.0)
    _, _, mean, var = prior_posterior(delta, math.sqrt(var_delta), prior)
    beta = with_delta / var_delta
    return dict(shift_k=float(beta[0] * (mean - delta)), shift_d=float(beta[2] * (mean - delta)),
                less_var_k=float(beta[0] ** 2 * (var_delta - var)), less_var_d=float(beta[2] ** 2 * (var_delta - var)))


@dataclass(frozen=True)
class OrderTest:
    """The nested-model test that chooses the number of coefficients from the data.

    Both models are fitted by the dense sweep (:func:`estimators.dense_sweep`;
    two coefficients along the ``k``-``k2`` ridge through the one-coefficient
    optimum). With amplitudes and phases maximised out the joint
    log-likelihood is ``|a_f|**2 / P_f + |a_t|**2 / P_t`` (:mod:`calib.pipeline.likelihood`);
    the end-face term is the same in both, so the likelihood-ratio statistic
    is ``2 (A_2**2 - A_1**2) / P_t`` with ``A`` the compensated target peaks,
    ``chi**2`` with one degree of freedom when one coefficient suffices.

    Attributes
    ----------
    order : int
        The order chosen: 2 when ``statistic > threshold`` and the two distances differ by more than
        :data:`ORDER_DISTANCE_FLOOR` of the resolution.
    statistic, threshold, p_value : float
    fits : dict
        Each order's search result (``1`` and ``2``).
    """

    order: int
    statistic: float
    threshold: float
    p_value: float
    fits: dict[int, CalibrationResult]
    distances_m: dict[int, float]
    distance_stds_m: dict[int, float]
    coefficient_stds: dict[int, float] = field(default_factory=dict)
    """Each model's Fisher std of ``k`` at its fit (conditional on the model)."""
    coefficient_covariance_2: np.ndarray | None = None
    """The two-coefficient model's Fisher covariance of ``(k, k2)`` at its fit."""
    evidence: Evidence | None = None
    """Both models' marginal likelihoods and posterior probabilities (:func:`order_evidence`)."""
    prior: dict[str, float] = field(default_factory=dict)
    """The two-coefficient model within the fibres' prior (:func:`within_prior`; the distance's in metres of the
    reported distance)."""
    fibre: dict[str, Any] = field(default_factory=dict)
    """With a fibre named: :func:`fibre_test` of its priors against the fits."""
    fibre_fit: CalibrationResult | None = None
    """With a fibre named and its ``beta3`` prior kept: the fit of ``k`` with ``k2 = 2 k**2 + delta`` held at the
    prior's mean (``x = [k, k2]``): the two-coefficient model within a tight prior, searched in one coefficient."""

    @property
    def fibre_used(self) -> bool:
        """Whether the named fibre's prior on ``delta`` decides the model (:func:`within_fibre`): two
        coefficients, the second within the fibre's tolerance."""
        return bool(self.fibre) and bool(self.fibre["delta"]["used"])

    def weight(self, order: int) -> float:
        """Weight of the model with ``order`` coefficients in the average: its posterior probability
        (:attr:`evidence`); without one, ``1 / (1 + exp(-/+ (statistic - c) / 2))``, ``c`` =
        :data:`AVERAGE_PENALTY`. With a named fibre's prior (:attr:`fibre_used`) the two-coefficient model
        alone: no real fibre has ``delta = 0``, and the prior says where it is."""
        if self.fibre_used:
            return float(order == 2)
        if self.evidence is not None:
            return self.evidence.probabilities[order]
        log_odds = (self.statistic - AVERAGE_PENALTY) / 2.0     # log(w2 / w1) = dlogL - penalty / 2
        w2 = 1.0 / (1.0 + math.exp(-log_odds)) if math.isfinite(log_odds) else float(log_odds > 0)
        return w2 if order == 2 else 1.0 - w2

    def averaged(self, distance_m: float, distance_std_m: float) -> tuple[float, float]:
        """The distance and its std averaged over both models (after Burnham and Anderson 2002, eq. 4.9).

        ``distance_m`` and ``distance_std_m`` are the chosen model's (its own
        search and uncertainty); the other model's come from the test. With
        the weights ``w`` of :meth:`weight`: ``d = w_1 d_1 + w_2 d_2`` and
        ``std = w_1 sqrt(std_1**2 + (d_1 - d)**2) + w_2 std_2``: the
        two-coefficient distance is unbiased with or without ``beta3``, so only
        the one-coefficient distance's departure from the mean is model
        uncertainty (eq. 4.9 adds ``(d_2 - d)**2`` to the second term too,
        which overstates the std without ``beta3``). A choice of order is uncertain near the
        threshold: noise alone raises the likelihood ratio above it one time in
        six, and a real cubic residual that biases the one-coefficient distance
        by several sigma stays below it now and then. Averaging carries that
        uncertainty, and nothing where the data are decisive.

        Parameters
        ----------
        distance_m, distance_std_m : float
            The chosen model's distance and std (m).

        Returns
        -------
        tuple of (float, float)
            The averaged distance and its std (m).
        """
        if self.fibre_used:     # one model: its posterior is the result's (calib.calibration.single)
            return distance_m, distance_std_m
        d = dict(self.distances_m)
        std = dict(self.distance_stds_m)
        d[self.order], std[self.order] = distance_m, distance_std_m
        w = {o: self.weight(o) for o in d}
        if self.prior:      # the evidence's average: the two-coefficient model within the fibres' prior
            d[2] += self.prior["shift_d"]
            std[2] = math.sqrt(max(std[2] ** 2 - self.prior["less_var_d"], 0.0))
            mean = sum(w[o] * d[o] for o in d)
            return mean, math.sqrt(sum(w[o] * (std[o] ** 2 + (d[o] - mean) ** 2) for o in d))
        mean = sum(w[o] * d[o] for o in d)
        return mean, w[1] * math.sqrt(std[1] ** 2 + (d[1] - mean) ** 2) + w[2] * std[2]

    def coefficient_spread(self, order: int) -> np.ndarray:
        """What the choice of order adds to the covariance of the chosen model's ``order`` coefficients (an
        ``order x order`` matrix), beyond that model's own (Fisher, or posterior) covariance.

        The two-coefficient ``k`` is unbiased with or without ``beta3``; the
        one-coefficient ``k`` is unbiased only without: a cubic residual that
        the test cannot see (its ``k2`` within a standard deviation or so of
        ``2 k**2``) still moves the one-coefficient ``k`` by ``RIDGE * N * dk2``, up to the
        two-coefficient model's spread along the ``k``-``k2`` ridge, which is many times the
        one-coefficient std. And the noise that makes the test choose two coefficients moves them along the
        ridge.
        So the chosen fit's coefficients, from the data, are as uncertain as
        the two-coefficient model's, plus the other model's weight times the outer product of the
        two fits' difference ``delta`` (the choice's own uncertainty): ``w_1 delta delta^T`` when two
        were chosen; ``var_2(k) - var_1(k) + w_2 delta_k**2`` on ``k`` when one was (its ``k2`` is tied).
        The chosen model's std alone understates the error with ``beta3``; with the spread it does not.
        Without ``beta3`` (no real fibre) the std is then cautious where one coefficient was chosen: a user
        who knows the fibre has none says so with ``order=1``.
        """
        delta = self.fits_difference()
        if order == 2:
            return self.weight(1) * np.outer(delta, delta)
        stds = self.coefficient_stds
        if self.prior and stds:     # the mixture of one coefficient and two within the fibres' prior
            w2 = self.weight(2)
            var2 = max(stds.get(2, 0.0) ** 2 - self.prior["less_var_k"], 0.0)
            gap = delta[0] + self.prior["shift_k"]
            return np.array([[w2 * max(var2 - stds.get(1, 0.0) ** 2, 0.0) + w2 * (1 - w2) * gap ** 2]])
        excess = max(stds.get(2, 0.0) ** 2 - stds.get(1, 0.0) ** 2, 0.0) if stds else 0.0
        return np.array([[excess + self.weight(2) * delta[0] ** 2]])

    def coefficient_mixture(self) -> tuple[float, float] | None:
        """``k``'s mean and variance over both models with their posterior probabilities: the one-coefficient
        fit and the two-coefficient model within the fibres' prior (:attr:`prior`), what the distance's average
        (:meth:`averaged`) goes with. The chosen fit's ``k`` is one of the mixture's components: where the
        models are near even, ``k`` of a fibre with ``beta3`` lies beyond the one-coefficient fit's by the
        ridge's shift, and the mixture's centre is nearer it. ``None`` without the evidence's prior, or within a
        named fibre's (one model)."""
        if not self.prior or len(self.coefficient_stds) < 2 or self.fibre_used:
            return None
        w1, w2 = self.weight(1), self.weight(2)
        k1 = float(self.fits[1].x[0])
        k2 = float(self.fits[2].x[0]) + self.prior["shift_k"]
        v1 = self.coefficient_stds[1] ** 2
        v2 = max(self.coefficient_stds[2] ** 2 - self.prior["less_var_k"], 0.0)
        mean = w1 * k1 + w2 * k2
        return mean, w1 * (v1 + (k1 - mean) ** 2) + w2 * (v2 + (k2 - mean) ** 2)

    def fits_difference(self) -> np.ndarray:
        """``delta``: the two-coefficient fit's ``(k, k2)`` less the one-coefficient fit's ``(k_1, 2 k_1**2)``."""
        k1, (k, k2) = float(self.fits[1].x[0]), (float(v) for v in self.fits[2].x[:2])
        return np.array([k - k1, k2 - tied_coefficient2(k1)])

    def open_covariance(self) -> np.ndarray | None:
        """Where one coefficient was chosen: how uncertain ``(k, k2)`` are in the two-coefficient model, the
        one-coefficient fit ``(k_1, 2 k_1**2)`` being one of its points: its covariance plus ``w_2 delta
        delta^T`` (:meth:`coefficient_spread`). What a distance measured with that fit carries
        (:func:`calib.pipeline.distance.measure_target`, through the two-coefficient slopes): a ``beta3`` the test
        missed leaves a cubic residual whose effect on the distance grows with the target's range, which the
        one-coefficient slope does not see. ``None`` where two were chosen or the covariance is unknown."""
        if self.order != 1 or self.coefficient_covariance_2 is None:
            return None
        delta = self.fits_difference()
        return np.asarray(self.coefficient_covariance_2, dtype=float) + self.weight(2) * np.outer(delta, delta)

    def record(self) -> dict[str, Any]:
        """What a result reports of the test: the statistic, and both fits."""
        return {"chosen": self.order, "statistic": self.statistic, "threshold": self.threshold,
                "p_value": self.p_value,
                "fits": {str(order): {"coefficient": float(r.x[0]),
                                      "coefficient2": float(r.x[1]) if r.x.size > 1
                                      else tied_coefficient2(float(r.x[0])),
                                      "peak_amplitude": -r.fun, "distance_m": self.distances_m[order],
                                      "distance_std_m": self.distance_stds_m[order],
                                      "weight": self.weight(order), "status": r.status.name.lower()}
                         for order, r in self.fits.items()},
                **({"evidence": self.evidence.record()} if self.evidence is not None else {}),
                **({"fibre": self.fibre} if self.fibre else {})}


def target_share(prepared: Prepared, evaluation: Evaluation) -> float:
    """The target's share of the second coefficient's variance, ``Var_t(k2) / Var(k2)`` (Fisher, order 2).

    ``2 (A_2**2 - A_1**2) / P_t`` counts the target's white noise alone. The
    end-face clock carries the end face's phase noise into the air phase as
    well (``(1 + kappa)`` times it: :func:`calib.pipeline.uncertainty.fisher_covariance`),
    so under one coefficient the statistic is that share's inverse times
    ``chi**2(1)``. Scaled by the share it is ``chi**2(1)`` again; 1 on the
    synthetic clock, whose coefficients the end face's noise does not reach.
    """
    fisher = functools.partial(fisher_uncertainty, prepared.noise_model(), evaluation.distance_m,
                               evaluation.amplitude, order=2)
    total = fisher().covariance[1, 1]
    fiber = fisher(part="fiber").covariance[1, 1]
    return float(min(max(1.0 - fiber / total, 0.0), 1.0)) if total > 0 else 1.0


def choose_order(prepared: Prepared, bounds: Sequence[tuple[float, float]] | None = None, *,
                 threshold: float = ORDER_THRESHOLD, fiber: str | None = None) -> OrderTest:
    """Choose one or two coefficients for ``prepared`` by the models' evidence (:func:`model_evidence`).

    ``bounds``: one pair, the first coefficient's (default :func:`calib.core.physics.default_bounds`); the second's
    are the default. ``fiber``: the reference fibre's name in the table (:data:`calib.core.fibres.FIBRES`):
    its priors (:class:`FibrePrior`), tested against the fits (:func:`fibre_test`), replace the table's mixture;
    where its ``beta3`` prior holds, the model is two coefficients within it (:attr:`OrderTest.fibre_used`).
    """
    from estimators import dense_sweep
    from estimators.base import RIDGE

    both = default_bounds(prepared.resampled.tau_ref_s, 2)
    if bounds is not None:
        both = check_bounds(bounds, 1) + both[1:]
    first = dense_sweep(1).minimize(prepared.objective(1), both[:1])
    # the second fit along the ridge through the first: k within RIDGE * N * |k2| of it
    (lo, hi), (lo2, hi2) = both
    reach = RIDGE * prepared.resampled.half_cycles * max(abs(lo2), abs(hi2)) \
        + 4 * prepared.problem.coefficient_resolution(1)
    k1 = float(first.x[0])
    second = dense_sweep(2).minimize(prepared.objective(2), ((max(lo, k1 - reach), min(hi, k1 + reach)), (lo2, hi2)))
    noise = effective_noise_power(prepared.noise_target, -first.fun, prepared.resampled.half_cycles)
    evaluations = {1: prepared.objective(1).evaluate(k1), 2: prepared.objective(2).evaluate(*second.x)}
    share = target_share(prepared, evaluations[2])
    statistic = 2 * (second.fun**2 - first.fun**2) / noise * share
    p_value = math.erfc(math.sqrt(max(statistic, 0.0) / 2))          # chi-squared(1)'s survival function
    scale = prepared.distance_scale(k1)
    scales = {1: scale, 2: prepared.distance_scale(second.x[0])}
    distances = {o: e.distance_m * scales[o] for o, e in evaluations.items()}
    uncertainties = {o: fisher_uncertainty(prepared.noise_model(), e.distance_m, e.amplitude, order=o)
                     for o, e in evaluations.items()}
    stds = {o: u.std("distance_m") * scales[o] for o, u in uncertainties.items()}
    resolution = prepared.range_per_cycle_m / prepared.resampled.size
    visible = abs(distances[2] - distances[1]) > ORDER_DISTANCE_FLOOR * resolution
    order = 2 if second.success and statistic > threshold and visible else 1     # NaN: 1
    tau_ref = prepared.resampled.tau_ref_s
    var_k1 = uncertainties[1].std("coefficient") ** 2
    fibre_prior, names = coefficient2_prior(tau_ref, k=k1, var_k=var_k1), tuple(FIBRES)
    tested: dict[str, Any] = {}
    fibre_fit = None
    if fiber is not None:
        named = FibrePrior.of(fiber, tau_ref)
        offset = named.delta[0]
        near = RIDGE * prepared.resampled.half_cycles * (abs(offset) + 6 * named.delta[1]) \
            + 4 * prepared.problem.coefficient_resolution(1)      # the ridge's k at delta within the prior
        held_objective = prepared.objective(1, offset=offset)
        fibre_fit = dense_sweep(1).minimize(held_objective, ((max(lo, k1 - near), min(hi, k1 + near)),))
        k_m = float(fibre_fit.x[0])
        held = held_objective.evaluate(k_m)
        var_k = fisher_uncertainty(prepared.noise_model(), held.distance_m, held.amplitude,
                                   order=1).std("coefficient") ** 2
        delta, var_delta, _ = delta_of(np.asarray(uncertainties[2].covariance), *(float(v) for v in second.x[:2]))
        tested = fibre_test(named, k_m, var_k, delta, var_delta)
        fibre_fit = fibre_fit.replace(x=np.array([k_m, tied_coefficient2(k_m) + offset]))
        if tested["delta"]["used"]:
            fibre_prior, names = coefficient2_prior(tau_ref, fibres=[named.name]), (named.name,)
    evidence = model_evidence(prepared, {1: first.x, 2: second.x}, noise / share,
                              {o: np.asarray(u.covariance) for o, u in uncertainties.items()}, fibre_prior, names)
    prior: dict[str, float] = {}
    if evidence is not None:
        prior = within_prior(np.asarray(uncertainties[2].covariance), float(second.x[0]), float(second.x[1]),
                             fibre_prior)
        prior = dict(prior, shift_d=prior["shift_d"] * scales[2], less_var_d=prior["less_var_d"] * scales[2] ** 2)
        # the order whose fit lies nearer the models' average k: the two-coefficient fit where the data tell k2
        # (its model probable), the one-coefficient fit where they cannot (the two-coefficient fit then wanders
        # along the ridge, and the model within the fibres' prior is the one-coefficient fit moved a little)
        p2 = evidence.probabilities[2]
        mean = (1 - p2) * k1 + p2 * (float(second.x[0]) + prior["shift_k"])
        nearer = abs(float(second.x[0]) - mean) < abs(k1 - mean)
        order = 2 if second.success and p2 > 0.5 and nearer and visible else 1
    if tested and tested["delta"]["used"]:
        order = 2 if fibre_fit is not None and fibre_fit.success else order
    return OrderTest(order=order, statistic=float(statistic), threshold=threshold, p_value=p_value,
                     fits={1: first, 2: second}, distances_m=distances, distance_stds_m=stds,
                     coefficient_stds={o: u.std("coefficient") for o, u in uncertainties.items()},
                     coefficient_covariance_2=np.asarray(uncertainties[2].covariance)[:2, :2], evidence=evidence,
                     prior=prior, fibre=tested, fibre_fit=fibre_fit if tested and tested["delta"]["used"] else None)


def model_evidence(prepared: Prepared, fits: dict[int, np.ndarray], noise: float, fisher: dict[int, np.ndarray],
                   prior: Sequence[tuple[float, float, float]],
                   names: Sequence[str] = tuple(FIBRES)) -> Evidence | None:
    """:func:`order_evidence` of ``prepared``: each model's log-likelihood ``A**2 / noise`` (``A`` the compensated
    target's peak, ``noise`` its noise power over the statistic's share: what the likelihood ratio of
    :class:`OrderTest` is made of), its fits and Fisher covariances, under ``prior`` (:func:`coefficient2_prior`
    of every fibre in the table, or the fibre named: ``names``); ``None`` where a fit is not finite."""
    if not all(np.isfinite(np.asarray(x, dtype=float)).all() for x in fits.values()) or not noise > 0:
        return None
    objectives = {1: prepared.objective(1), 2: prepared.objective(2)}

    def log_likelihood(order: int) -> Any:
        return lambda x: objectives[order].evaluate(*(float(v) for v in x[:order])).amplitude ** 2 / noise

    evidence = order_evidence({o: log_likelihood(o) for o in (1, 2)}, fits, fisher, prior, names=list(names))
    return replace(evidence, scale=1.0 / noise)
