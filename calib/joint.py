"""Joint calibration: one coefficient (and ``k2``) shared by M captures of one instrument, a distance each.

The joint log-likelihood is the sum of the captures' (the model the
uncertainty already uses, :mod:`calib.likelihood`): with each capture's
amplitude and phases maximised out, ``log L = sum_m A_m(k)**2 / P_m``, ``A_m``
its compensated target peak and ``P_m`` its noise power. The search maximises
that sum near the captures' own optima; the coefficients' covariance is the
inverse of the sum of the captures' Fisher informations on them (each with its
own distance profiled out), so it shrinks as ``1 / sqrt(M)`` on equal
captures. Each distance is then measured at the joint coefficient
(:func:`calib.distance.measure_target`): its own noise given the coefficient,
plus the joint coefficient's covariance through its slope.

Captures of different instruments (reference delays that differ, sweeps in
opposite directions) are refused: they share no coefficient.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .calfile import TAU_REF_TOLERANCE
from .calibration import PREPARE_OPTIONS, Prepared, calibrate_prepared, prepare
from .capture import Capture
from .distance import measure_target
from .errors import InputError
from .fileio import jsonable
from .result import Status
from .uncertainty import effective_noise_power, fisher_uncertainty

REACH_SIGMAS = 6.0
"""The joint search looks within this many of the widest single-capture std around the captures' optima."""


@dataclass(frozen=True)
class JointCoefficients:
    """The shared coefficient(s) and their covariance: what :func:`calib.distance.measure_target` reads."""

    order: int
    coefficient: float
    coefficient2: float
    covariance: np.ndarray

    def coefficient_covariance_matrix(self) -> np.ndarray:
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

    @property
    def success(self) -> bool:
        return self.status is Status.CONVERGED

    def to_dict(self) -> dict[str, Any]:
        return jsonable({"coefficient": self.coefficient, "coefficient_std": self.coefficient_std,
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


def calibrate_joint(captures: Sequence[Capture], *, labels: Sequence[str] | None = None, order: int | None = None,
                    bounds=None, client=None, **prepare_options) -> JointResult:
    """One coefficient over ``captures`` (of one instrument), a distance each.

    ``order``: 1 or 2; default: 2 when most captures' own order tests choose
    two. ``client``: a ``dask.distributed.Client`` to prepare the captures on
    (the joint search runs here). ``prepare_options`` go to :func:`calib.prepare`.
    """
    start = time.perf_counter()
    captures = list(captures)
    if len(captures) < 2:
        raise InputError(f"a joint calibration needs two or more captures, got {len(captures)}")
    labels = list(labels) if labels is not None else [f"capture {i}" for i in range(len(captures))]
    check_one_instrument(captures, labels)
    if client is not None:
        prepared = client.gather(client.map(prepare, captures, pure=False, **prepare_options))
    else:
        prepared = [prepare(c, **prepare_options) for c in captures]
    return joint_from_prepared(prepared, labels=labels, order=order, bounds=bounds, start=start)


def joint_from_prepared(prepared: Sequence[Prepared], *, labels: Sequence[str], order: int | None = None,
                        bounds=None, start: float | None = None) -> JointResult:
    """:func:`calibrate_joint` of captures already prepared (of one instrument: the caller checked)."""
    start = time.perf_counter() if start is None else start
    prepared, labels = list(prepared), list(labels)
    single = [calibrate_prepared(p, bounds=bounds, order=order) for p in prepared]
    signs = {math.copysign(1.0, r.coefficient) for r in single}
    if len(signs) > 1:
        raise InputError("the captures' coefficients have opposite signs (sweeps in opposite directions): "
                         "calibrate up- and down-sweeps apart, or flip the down-sweeps' sign")
    if order is None:
        order = 2 if sum(r.order == 2 for r in single) * 2 > len(single) else 1
        single = [r if r.order == order else calibrate_prepared(p, bounds=bounds, order=order)
                  for p, r in zip(prepared, single)]
    noise = [effective_noise_power(p.noise_target, r.peak_amplitude, p.resampled.size)
             for p, r in zip(prepared, single)]
    objectives = [p.objective(order) for p in prepared]
    evaluations = [0]

    def log_likelihood(x) -> float:
        evaluations[0] += 1
        k2 = x[1] if order == 2 else 0.0
        return float(sum(o.evaluate(x[0], k2).amplitude ** 2 / n for o, n in zip(objectives, noise)))

    best, message = _maximise(log_likelihood, single, order)
    covariance = _joint_covariance(prepared, objectives, best, order)
    coefficients = JointCoefficients(order=order, coefficient=float(best[0]),
                                     coefficient2=float(best[1]) if order == 2 else 0.0, covariance=covariance)
    records = []
    for label, p, r in zip(labels, prepared, single):
        target = measure_target(p, p.targets[0], coefficients)
        records.append({"file": label, "distance_m": target["distance_m"], "distance_std_m": target["distance_std_m"],
                        "fwhm_m": target["fwhm_m"], "uncompensated_distance_m": target["uncompensated_distance_m"],
                        "single_coefficient": r.coefficient, "single_coefficient_std": r.coefficient_std,
                        "single_status": r.status.name.lower()})
    failed = [f"{label} ({r.status.name.lower()}: {r.message})" for label, r in zip(labels, single) if not r.success]
    status = Status.CONVERGED if not failed and message == "" else Status.FAILED
    note = message or ("" if not failed else "captures that did not calibrate alone: " + "; ".join(failed))
    stds = np.sqrt(np.diag(covariance))
    return JointResult(coefficient=coefficients.coefficient, coefficient_std=float(stds[0]),
                       coefficient2=coefficients.coefficient2,
                       coefficient2_std=float(stds[1]) if order == 2 else math.nan, order=order, captures=records,
                       status=status, message=note or f"one coefficient over {len(prepared)} captures",
                       nfev=evaluations[0] + sum(r.nfev for r in single), elapsed_s=time.perf_counter() - start,
                       single=[{"coefficient": r.coefficient, "coefficient_std": r.coefficient_std} for r in single])


def _maximise(log_likelihood, single, order: int) -> tuple[np.ndarray, str]:
    """The joint optimum near the captures' own: bounded Brent in ``k`` (order 1), Nelder-Mead in the
    coefficients scaled by their widest single std (order 2)."""
    import scipy.optimize

    x = np.array([[r.coefficient, r.coefficient2] for r in single])
    weights = np.array([1.0 / r.coefficient_std ** 2 for r in single])
    start = (weights[:, None] * x).sum(axis=0) / weights.sum()
    if order == 1:
        reach = REACH_SIGMAS * max(r.coefficient_std for r in single)
        lo, hi = x[:, 0].min() - reach, x[:, 0].max() + reach
        found = scipy.optimize.minimize_scalar(lambda k: -log_likelihood([k]), bounds=(lo, hi), method="bounded",
                                               options={"xatol": 1e-4 * min(r.coefficient_std for r in single)})
        edge = min(found.x - lo, hi - found.x) < 1e-3 * (hi - lo)
        return np.array([found.x]), ("the joint optimum is on the edge of the captures' spread: they do not share "
                                     "one coefficient" if edge else "")
    scale = np.array([max(r.coefficient_std for r in single), max(r.coefficient2_std for r in single)])
    found = scipy.optimize.minimize(lambda u: -log_likelihood(start + u * scale), np.zeros(2), method="Nelder-Mead",
                                    options={"xatol": 1e-4, "fatol": 1e-12, "maxfev": 2000})
    return start + found.x * scale, ("" if found.success else f"the joint search did not converge ({found.message})")


def _joint_covariance(prepared: list[Prepared], objectives, best, order: int) -> np.ndarray:
    """Inverse of the summed Fisher informations on the coefficients (each capture's distance profiled out)."""
    information = np.zeros((order, order))
    k2 = best[1] if order == 2 else 0.0
    for p, o in zip(prepared, objectives):
        e = o.evaluate(best[0], k2)
        own = fisher_uncertainty(p.noise_model(), e.distance_m, e.amplitude, order=order).covariance
        information += np.linalg.inv(own[:order, :order])
    return np.linalg.inv(information)


def prepare_file(path: str, spec: dict) -> tuple[str, float, Prepared]:
    """On a worker: the capture file ``path`` read and prepared per ``spec`` (:func:`calib.batches.batch_spec`);
    its reference delay, to group the captures by instrument."""
    from .batches import load_spec_capture

    capture = load_spec_capture(path, spec)
    options = {k: v for k, v in spec.get("calibrate", {}).items() if k in PREPARE_OPTIONS}
    return path, capture.reference_delay_s, prepare(capture, **options)


def joint_by_instrument(paths: Sequence[str], spec: dict, *, client) -> list[dict]:
    """The captures of ``paths`` prepared on the Dask ``client``'s workers, grouped by reference delay (one
    instrument each), each group of two or more calibrated jointly here; one record per instrument."""
    prepared = client.gather(client.map(prepare_file, list(paths), spec=spec, pure=False))
    groups: list[list[tuple[str, float, Prepared]]] = []
    for item in prepared:
        for group in groups:
            if abs(item[1] / group[0][1] - 1) <= TAU_REF_TOLERANCE:
                group.append(item)
                break
        else:
            groups.append([item])
    options = spec.get("calibrate", {})
    records = []
    for group in groups:
        instrument = {"reference_delay_s": group[0][1], "files": [path for path, _, _ in group]}
        if len(group) < 2:
            records.append({"instrument": instrument, "success": False, "status": "failed",
                            "error": f"{group[0][0]}: the only capture of its instrument (reference delay "
                                     f"{group[0][1]:.9g} s): a joint calibration needs two or more"})
            continue
        result = joint_from_prepared([p for _, _, p in group], labels=[path for path, _, _ in group],
                                     order=options.get("order"), bounds=options.get("bounds"))
        records.append({"instrument": instrument, **result.to_dict()})
    return records
