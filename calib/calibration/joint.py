"""Joint calibration: one coefficient (and ``k2``) shared by M captures of one instrument, a distance each.

The joint log-likelihood is the sum of the captures' (the model the
uncertainty already uses, :mod:`calib.pipeline.likelihood`): with each capture's
amplitude and phases maximised out, ``log L = sum_m A_m(k)**2 / P_m``, ``A_m``
its compensated target peak and ``P_m`` its noise power. The search maximises
that sum near the captures' own optima; the coefficients' covariance is the
inverse of the sum of the captures' Fisher informations on them (each with its
own distance profiled out), so it shrinks as ``1 / sqrt(M)`` on equal
captures. Each distance is then measured at the joint coefficient
(:func:`calib.pipeline.distance.measure_target`): its own noise given the coefficient,
plus the joint coefficient's covariance through its slope.

Captures of different instruments (reference delays that differ) are refused:
they share no coefficient; so are coefficients of opposite signs once each
capture's :class:`FrameMap` is applied (the identity for captures of one
instrument; a reversed sweep of a record, :mod:`calib.calibration.records`, has ``d = -1``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from calib.core.capture import Capture
from calib.core.errors import InputError
from calib.core.fileio import jsonable
from calib.core.physics import default_bounds, tied_coefficient2, with_chirp
from calib.core.result import Status
from calib.pipeline.distance import measure_target
from calib.pipeline.preparation import Prepared, prepare
from calib.pipeline.uncertainty import effective_noise_power, fisher_uncertainty

from .calfile import TAU_REF_TOLERANCE
from .settings import Settings
from .single import calibrate_prepared, given_settings

if TYPE_CHECKING:
    from calib.core.result import CalibrationResult
    from calib.pipeline.objective import Objective

PairBounds = Sequence[Sequence[float]]
"""One ``(lo, hi)`` pair per coefficient, as given (tuples, or a JSON request's lists)."""

REACH_SIGMAS = 6.0
"""The joint search looks within this many of the widest single-capture std around the captures' optima."""


@dataclass(frozen=True)
class JointCoefficients:
    """The shared coefficient(s) and their covariance: what :func:`calib.pipeline.distance.measure_target` reads."""

    order: int
    coefficient: float
    coefficient2: float
    covariance: np.ndarray

    def coefficient_covariance_matrix(self) -> np.ndarray:
        """The covariance of the searched coefficient(s) (``order`` x ``order``), as a result gives it."""
        return self.covariance


@dataclass(frozen=True)
class JointResult:
    """A joint calibration: the shared coefficient(s) with their stds and one record per capture."""

    coefficient: float
    coefficient_std: float
    coefficient2: float
    coefficient2_std: float
    order: int
    captures: list[dict[str, Any]]
    status: Status
    message: str
    nfev: int
    elapsed_s: float
    single: list[dict[str, float]] = field(default_factory=list)
    coefficient_std_stat: float = math.nan
    """The joint model's own std of ``k`` (``coefficient_std`` adds what the captures' choice of order leaves
    open: :func:`choice_spread`)."""

    @property
    def success(self) -> bool:
        """Whether the joint search and every capture alone converged."""
        return self.status is Status.CONVERGED

    def to_dict(self) -> dict[str, Any]:
        """The result as plain JSON values."""
        return jsonable({"coefficient": self.coefficient, "coefficient_std": self.coefficient_std,
                         "coefficient_std_stat": self.coefficient_std_stat,
                         "coefficient2": self.coefficient2, "coefficient2_std": self.coefficient2_std,
                         "order": self.order, "success": self.success, "status": self.status.name.lower(),
                         "message": self.message, "nfev": self.nfev, "elapsed_s": self.elapsed_s,
                         "captures": self.captures, "single": self.single})


def check_one_instrument(captures: Sequence[Capture], labels: Sequence[str]) -> None:
    """Refuse captures whose reference delays differ: they are not of one reference interferometer."""
    tau = captures[0].reference_delay_s
    for capture, label in zip(captures[1:], labels[1:]):
        if abs(capture.reference_delay_s / tau - 1) > TAU_REF_TOLERANCE:
            raise InputError(f"{label}: reference delay {capture.reference_delay_s:.9g} s, but {labels[0]} has "
                             f"{tau:.9g} s: captures of different instruments share no coefficient; calibrate each "
                             "instrument's captures jointly on their own")


def calibrate_joint(captures: Sequence[Capture], *, labels: Sequence[str] | None = None, client: Any = None,
                    settings: Settings | None = None, **options: Any) -> JointResult:
    """One coefficient over ``captures`` (of one instrument), a distance each.

    ``options`` (or ``settings``, :meth:`calib.calibration.settings.Settings.joint`): ``order``, 1 or 2
    (default: 2 when most captures' own order tests choose two), ``bounds``, and the preparation's
    (:class:`calib.pipeline.preparation.PrepareSettings`). ``client``: a ``dask.distributed.Client`` to prepare
    the captures on (the joint search runs here).
    """
    settings = given_settings(settings, "sweep", options, lambda: Settings.joint(**options))
    start = time.perf_counter()
    captures = list(captures)
    if len(captures) < 2:
        raise InputError(f"a joint calibration needs two or more captures, got {len(captures)}")
    labels = list(labels) if labels is not None else [f"capture {i}" for i in range(len(captures))]
    check_one_instrument(captures, labels)
    if client is not None:
        prepared = client.gather(client.map(prepare, captures, [settings.prepare] * len(captures), pure=False))
    else:
        prepared = [prepare(c, settings.prepare) for c in captures]
    return joint_from_prepared(prepared, labels=labels, order=settings.search.order, bounds=settings.search.bounds,
                               start=start)


@dataclass(frozen=True)
class FrameMap:
    """A capture's own coefficients from the shared ones: ``k' = d (k - 3 k2 N) / q``, ``k2' = k2 / q``,
    ``q = 1 - 2 k N + 3 k2 N**2`` (a sweep starting ``N`` reference half cycles into the first sweep's frame,
    in its direction ``d = +1`` or reversed, ``-1``: :mod:`calib.calibration.records`). The identity (``d = 1, N = 0``)
    for captures of one instrument, each a sweep from the same start."""

    direction: int = 1
    frame_start: float = 0.0

    def q(self, k: float, k2: float) -> float:
        """The scale ``q = 1 - 2 k N + 3 k2 N**2`` at the shared ``(k, k2)``."""
        n = self.frame_start
        return 1.0 - 2.0 * k * n + 3.0 * k2 * n * n

    def q_gradient(self, k: float, order: int) -> np.ndarray:
        """``dq / d (k, [k2])`` (``k2`` tied to ``k``, ``2 k**2``, for order 1)."""
        n = self.frame_start
        return np.array([-2.0 * n + 12.0 * k * n * n]) if order == 1 else np.array([-2.0 * n, 3.0 * n * n])

    def own(self, k: float, k2: float) -> tuple[float, float]:
        """This capture's own ``(k', k2')`` from the shared ``(k, k2)``."""
        q = self.q(k, k2)
        return self.direction * (k - 3.0 * k2 * self.frame_start) / q, k2 / q

    def shared(self, own_k: float, own_k2: float, order: int) -> tuple[float, float]:
        """The inverse: the shared ``(k, k2)`` from this capture's own (``k2`` tied to ``k`` for order 1)."""
        k, k2 = self.direction * own_k, own_k2
        for _ in range(6):                  # q - 1 is ~1e-4: the fixed point converges at once
            k2 = tied_coefficient2(k) if order == 1 else own_k2 * self.q(k, k2)
            k = self.direction * own_k * self.q(k, k2) + 3.0 * k2 * self.frame_start
        return k, (tied_coefficient2(k) if order == 1 else own_k2 * self.q(k, k2))

    def jacobian(self, k: float, k2: float, order: int) -> np.ndarray:
        """``d own / d shared`` of the searched coefficients (``order`` x ``order``), numerically."""
        x = np.array([k, k2])
        out = np.zeros((order, order))
        for j in range(order):
            h = 1e-6 * max(abs(x[j]), 1e-30)
            up, down = x.copy(), x.copy()
            up[j] += h
            down[j] -= h
            if order == 1:
                up[1], down[1] = tied_coefficient2(up[0]), tied_coefficient2(down[0])
            out[:, j] = (np.array(self.own(*up))[:order] - np.array(self.own(*down))[:order]) / (2 * h)
        return out


@dataclass
class JointSearch:
    """What :func:`joint_search` found: the shared coefficients and each capture's own fit and map."""

    coefficients: JointCoefficients
    single: list[CalibrationResult]
    maps: list[FrameMap]
    objectives: list[Objective]
    message: str
    nfev: int
    spread: np.ndarray | None = None
    """What the captures' choice of order adds to the coefficients' variances (:func:`choice_spread`, over
    ``M``); ``coefficients.covariance`` is the joint model's own, which distances measured with them carry."""
    chirp: float | None = None
    """With ``chirp=True`` (:func:`joint_search`): the offset every capture's own ``k`` carries beyond the
    shared coefficients' (in its own frame): a target moving at ``v`` chirps each sweep as ``k`` does, by
    ``-v / (2 |mu| tau_ref R)``, of one sign in every sweep's own frame and so of opposite signs in the shared
    one for sweeps that run the other way (docs/model.md, section 8)."""
    full_covariance: np.ndarray | None = None
    """With the chirp: the covariance of ``(k, [k2], chirp)``; ``coefficients.covariance`` its block."""
    chirp_scales: tuple[float, ...] = ()
    """Each capture's share of :attr:`chirp` (the first's is 1): the motion's phase ``(v / mu) dnu**2`` is one,
    but a ``k`` offset acts on ``r n**2``, ``r`` the target's apparent air range, which the Doppler shift makes
    differ between up- and down-sweeps (by ``2 v nu / (mu R)``, 0.85 % at 0.1 mm/s on the test bench): the
    first capture's apparent range over each one's (their fits alone)."""

    def chirp_of(self, i: int) -> float:
        """Capture ``i``'s own ``k`` offset from the moving target (0 without the chirp)."""
        return (self.chirp or 0.0) * (self.chirp_scales[i] if self.chirp_scales else 1.0)

    @property
    def chirp_std(self) -> float:
        """The chirp's std (NaN without it)."""
        return math.sqrt(self.full_covariance[-1, -1]) if self.full_covariance is not None else math.nan

    def own_jacobian(self, i: int) -> np.ndarray:
        """``d own / d (shared, [chirp])`` of capture ``i`` at the joint optimum (``order`` rows)."""
        c = self.coefficients
        jac = self.maps[i].jacobian(c.coefficient, c.coefficient2, c.order)
        if self.chirp is None:
            return jac
        own_k = self.maps[i].own(c.coefficient, c.coefficient2)[0]
        scale = self.chirp_scales[i] if self.chirp_scales else 1.0
        return chirp_jacobian(jac, own_k, self.chirp_of(i), c.order) * np.append(np.ones(c.order), scale)

    def coefficient_stds(self) -> tuple[np.ndarray, np.ndarray]:
        """The stds of the shared coefficient(s): the joint model's own, and with :attr:`spread`."""
        own = np.sqrt(np.diag(self.coefficients.covariance))
        return own, np.sqrt(own ** 2 + (np.diag(self.spread) if self.spread is not None else 0.0))

    def own(self, i: int) -> JointCoefficients:
        """Capture ``i``'s own coefficients at the joint optimum, with their covariance."""
        c = self.coefficients
        k, k2 = self.maps[i].own(c.coefficient, c.coefficient2)
        if self.chirp is not None:
            k, k2 = with_chirp(k, k2, self.chirp_of(i), c.order)
        jac = self.own_jacobian(i)
        covariance = self.full_covariance if self.chirp is not None else c.covariance
        return JointCoefficients(order=c.order, coefficient=k, coefficient2=k2, covariance=jac @ covariance @ jac.T)


def chirp_jacobian(jac: np.ndarray, k: float, chirp: float, order: int) -> np.ndarray:
    """A capture's ``d own / d shared`` (``jac``) extended to ``d with_chirp(own) / d (shared, chirp)``: its own
    ``k2``'s offset ``2 k c`` moves with its ``k``, and the chirp's own column (``k`` its own ``k``,
    ``chirp`` its share of the chirp)."""
    if order == 2:
        jac = jac + np.array([[0.0, 0.0], [2.0 * chirp, 0.0]]) @ jac
    return np.hstack([jac, np.array([[1.0], [2.0 * k]])[:order]])


CHIRP_ROOM = 4.0
"""With a moving target's chirp fitted (up- and down-sweeps), each sweep's own ``k`` is searched over this many
times the physics bounds: the chirp ``v / (2 mu tau_ref R)`` is 1.5 times the fibre's ``k`` at 0.1 mm/s and 15
times at 1 mm/s on the test bench (2 s sweeps at 0.7 THz/s, 6.5 m), where the bounds are 13 times ``k``."""


class OppositeSigns(InputError):
    """The captures' own coefficients, carried to one frame, have opposite signs: no coefficient is shared.
    ``single`` holds each capture's calibration alone (:func:`joint_search` raises it)."""

    def __init__(self, message: str, single: Sequence[Any], signed: Sequence[float]) -> None:
        super().__init__(message)
        self.single = list(single)
        self.signed = list(signed)


def joint_search(prepared: Sequence[Prepared], *, order: int | None = None, bounds: PairBounds | None = None,
                 maps: Sequence[FrameMap] | None = None, chirp: bool = False) -> JointSearch:
    """The shared coefficient(s) of ``prepared``: each calibrated alone first (the start and the spread),
    then the sum of their log-likelihoods maximised; ``maps`` give each capture's own coefficients."""
    prepared = list(prepared)
    maps = list(maps) if maps is not None else [FrameMap()] * len(prepared)
    if chirp and bounds is None:    # a moving target's chirp adds to each sweep's own k: room for mm/s
        bounds = [(CHIRP_ROOM * lo, CHIRP_ROOM * hi) for lo, hi in default_bounds(prepared[0].resampled.tau_ref_s, 1)]
        if order == 2:
            bounds += list(default_bounds(prepared[0].resampled.tau_ref_s, 2)[1:])
    single = [calibrate_prepared(p, bounds=_own_bounds(bounds, m), order=order) for p, m in zip(prepared, maps)]
    signed = [m.direction * r.coefficient for r, m in zip(single, maps)]
    if not chirp and len({math.copysign(1.0, k) for k in signed}) > 1:
        raise OppositeSigns("the captures' coefficients have opposite signs (sweeps in opposite directions): "
                            "calibrate up- and down-sweeps apart, or flip the down-sweeps' sign", single, signed)
    chosen = order is None
    if order is None:
        order = 2 if sum(r.order == 2 for r in single) * 2 > len(single) else 1
        single = [r if r.order == order else calibrate_prepared(p, bounds=_own_bounds(bounds, m), order=order)
                  for p, r, m in zip(prepared, single, maps)]
    noise = [effective_noise_power(p.noise_target, r.peak_amplitude, p.resampled.half_cycles)
             for p, r in zip(prepared, single)]
    objectives = [p.objective(order) for p in prepared]
    evaluations = [0]
    ranges = [abs(r.distance_m) for r in single]
    scales = [ranges[0] / r if chirp and r > 0 else 1.0 for r in ranges]

    def shared(x: Sequence[float] | np.ndarray) -> tuple[float, float]:
        return float(x[0]), float(x[1]) if order == 2 else tied_coefficient2(float(x[0]))

    def log_likelihood(x: Sequence[float] | np.ndarray) -> float:
        evaluations[0] += 1
        k, k2 = shared(x)
        offset = float(x[order]) if chirp else 0.0
        return float(sum(o.evaluate(*with_chirp(*m.own(k, k2), offset * s, order)).amplitude ** 2 / n
                         for o, m, n, s in zip(objectives, maps, noise, scales)))

    starts = np.array([m.shared(r.coefficient, r.coefficient2, order) for r, m in zip(single, maps)])
    stds = np.array([[r.coefficient_std_stat, r.coefficient2_std_stat if order == 2 else 0.0] for r in single])
    if chirp:       # frames k_i = k + s_i chirp to first order: the start by least squares, then the search
        signs = np.array([float(m.direction) for m in maps])
        design = np.column_stack([np.ones(signs.size), signs])
        (k0, c0), *_ = np.linalg.lstsq(design, starts[:, 0], rcond=None)
        start = np.array([k0] + ([float(np.mean(starts[:, 1]))] if order == 2 else []) + [c0])
        scale = np.array(list(stds.max(axis=0)[:order]) + [stds[:, 0].max()])
        best, message = _nelder_mead(log_likelihood, start, scale)
    else:
        best, message = _maximise(log_likelihood, starts, stds, order)
    k, k2 = shared(best)
    full = _joint_covariance(prepared, objectives, maps, k, k2, order, chirp=float(best[order]) if chirp else None,
                             scales=scales)
    covariance = full[:order, :order]
    spread = choice_spread(single, order) / len(single) if chosen else np.zeros((order, order))
    coefficients = JointCoefficients(order=order, coefficient=k, coefficient2=k2, covariance=covariance)
    return JointSearch(coefficients=coefficients, single=single, maps=maps, objectives=objectives, message=message,
                       nfev=evaluations[0] + sum(r.nfev for r in single), spread=spread,
                       chirp=float(best[order]) if chirp else None, full_covariance=full if chirp else None,
                       chirp_scales=tuple(scales) if chirp else ())


def choice_spread(single: Sequence[CalibrationResult], order: int) -> np.ndarray:
    """What the choice of order added to the variances of the coefficients of the captures whose own test
    chose ``order`` (:meth:`calib.calibration.order.OrderTest.coefficient_spread`, its diagonal), their mean.

    The joint fit over ``M`` captures adds it divided by ``M``: the joint test sees a cubic residual
    ``sqrt(M)`` times better, so the ``beta3`` it may still miss, like the two-coefficient model's spread,
    scales as ``1 / sqrt(M)``."""
    rows = [[r.coefficient_std ** 2 - r.coefficient_std_stat ** 2,
             r.coefficient2_std ** 2 - r.coefficient2_std_stat ** 2 if order == 2 else 0.0]
            for r in single if r.order_test and r.order == order]
    rows = [row for row in rows if np.isfinite(row).all()]
    if not rows:
        return np.zeros((order, order))
    return np.diag(np.maximum(np.mean(rows, axis=0), 0.0)[:order])


def _own_bounds(bounds: PairBounds | None, m: FrameMap) -> PairBounds | None:
    """Bounds for a capture alone: a reversed capture's coefficient has the other sign."""
    if bounds is None or m.direction > 0:
        return bounds
    pairs = [tuple(b) for b in bounds]
    return [(-pairs[0][1], -pairs[0][0])] + pairs[1:]


def joint_from_prepared(prepared: Sequence[Prepared], *, labels: Sequence[str], order: int | None = None,
                        bounds: PairBounds | None = None, start: float | None = None) -> JointResult:
    """:func:`calibrate_joint` of captures already prepared (of one instrument: the caller checked)."""
    start = time.perf_counter() if start is None else start
    prepared, labels = list(prepared), list(labels)
    search = joint_search(prepared, order=order, bounds=bounds)
    coefficients, single, order = search.coefficients, search.single, search.coefficients.order
    records = []
    for label, p, r in zip(labels, prepared, single):
        target = measure_target(p, p.targets[0], coefficients)
        records.append({"file": label, "distance_m": target["distance_m"], "distance_std_m": target["distance_std_m"],
                        "fwhm_m": target["fwhm_m"], "uncompensated_distance_m": target["uncompensated_distance_m"],
                        "single_coefficient": r.coefficient, "single_coefficient_std": r.coefficient_std,
                        "single_status": r.status.name.lower()})
    status, note = joint_status(search, labels)
    own, stds = search.coefficient_stds()
    return JointResult(coefficient=coefficients.coefficient, coefficient_std=float(stds[0]),
                       coefficient_std_stat=float(own[0]),
                       coefficient2=coefficients.coefficient2,
                       coefficient2_std=float(stds[1]) if order == 2 else math.nan, order=order, captures=records,
                       status=status, message=note or f"one coefficient over {len(prepared)} captures",
                       nfev=search.nfev, elapsed_s=time.perf_counter() - start,
                       single=[{"coefficient": r.coefficient, "coefficient_std": r.coefficient_std,
                                "coefficient_std_stat": r.coefficient_std_stat} for r in single])


def joint_status(search: JointSearch, labels: Sequence[str]) -> tuple[Status, str]:
    """Converged unless the joint search or a capture alone did not; the note says which."""
    failed = [f"{label} ({r.status.name.lower()}: {r.message})" for label, r in zip(labels, search.single)
              if not r.success]
    status = Status.CONVERGED if not failed and search.message == "" else Status.FAILED
    return status, search.message or ("" if not failed
                                      else "captures that did not calibrate alone: " + "; ".join(failed))


def _maximise(log_likelihood: Callable[[Sequence[float] | np.ndarray], float], x: np.ndarray,
              stds: np.ndarray, order: int) -> tuple[np.ndarray, str]:
    """The joint optimum near the captures' own (``x``, shared frame; ``stds`` their stds): bounded Brent in
    ``k`` (order 1), Nelder-Mead in the coefficients scaled by their widest single std (order 2)."""
    import scipy.optimize

    weights = 1.0 / stds[:, 0] ** 2
    start = (weights[:, None] * x).sum(axis=0) / weights.sum()
    if order == 1:
        reach = REACH_SIGMAS * stds[:, 0].max()
        lo, hi = x[:, 0].min() - reach, x[:, 0].max() + reach
        found = scipy.optimize.minimize_scalar(lambda k: -log_likelihood([k]), bounds=(lo, hi), method="bounded",
                                               options={"xatol": 1e-4 * stds[:, 0].min()})
        edge = min(found.x - lo, hi - found.x) < 1e-3 * (hi - lo)
        return np.array([found.x]), ("the joint optimum is on the edge of the captures' spread: they do not share "
                                     "one coefficient" if edge else "")
    return _nelder_mead(log_likelihood, start, stds.max(axis=0))


def _nelder_mead(log_likelihood: Callable[[Sequence[float] | np.ndarray], float], start: np.ndarray,
                 scale: np.ndarray) -> tuple[np.ndarray, str]:
    """Nelder-Mead from ``start`` in coordinates scaled by ``scale``: the maximum and a message ("" if
    converged)."""
    import scipy.optimize

    found = scipy.optimize.minimize(lambda u: -log_likelihood(start + u * scale), np.zeros(start.size),
                                    method="Nelder-Mead",
                                    options={"xatol": 1e-4, "fatol": 1e-12, "maxfev": 1000 * start.size})
    return start + found.x * scale, ("" if found.success else f"the joint search did not converge ({found.message})")


def _joint_covariance(prepared: list[Prepared], objectives: Sequence[Objective], maps: Sequence[FrameMap], k: float,
                      k2: float, order: int, chirp: float | None = None,
                      scales: Sequence[float] | None = None) -> np.ndarray:
    """Inverse of the summed Fisher informations on the shared coefficients (each capture's distance profiled
    out, its information carried through its map's Jacobian); with ``chirp``, on ``(k, [k2], chirp)``."""
    size = order + (chirp is not None)
    information = np.zeros((size, size))
    for i, (p, o, m) in enumerate(zip(prepared, objectives, maps)):
        own_k, own_k2 = m.own(k, k2)
        scale = scales[i] if scales else 1.0
        e = o.evaluate(*with_chirp(own_k, own_k2, (chirp or 0.0) * scale, order))
        own = fisher_uncertainty(p.noise_model(), e.distance_m, e.amplitude, order=order).covariance
        jac = m.jacobian(k, k2, order)
        if chirp is not None:
            jac = chirp_jacobian(jac, own_k, chirp * scale, order) * np.append(np.ones(order), scale)
        information += jac.T @ np.linalg.inv(own[:order, :order]) @ jac
    return np.linalg.inv(information)
