"""Bounded one-dimensional search (scipy's Brent method) on the coefficient."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.optimize

from calib.errors import InputError
from calib.result import Status, search_result


@dataclass(frozen=True)
class Brent:
    """``scipy.optimize.minimize_scalar(method="bounded")`` in a scaled variable.

    Parameters
    ----------
    xatol : float
        Tolerance on the coefficient, as a fraction of the objective's
        resolution (the ``k`` change that leaves 1 rad of residual phase).
    maxiter : int
        Maximum iterations (one evaluation each).
    """

    xatol: float = 1e-4
    maxiter: int = 200
    name = "brent"

    def minimize(self, objective, bounds):
        (lo, hi), *rest = bounds
        if rest:
            raise InputError("brent searches one coefficient; use --order 1 or another method")
        if not hi > lo:
            raise InputError(f"bounds ({lo}, {hi}) do not bracket anything: need lo < hi")
        width = hi - lo
        tolerance = self.xatol * objective.problem.coefficient_resolution() / width
        start = objective.nfev
        found = scipy.optimize.minimize_scalar(
            lambda u: objective(lo + u * width), bounds=(0.0, 1.0), method="bounded",
            options={"xatol": tolerance, "maxiter": int(self.maxiter)})
        status = Status.CONVERGED if found.success else Status.MAX_EVALUATIONS
        x = lo + found.x * width
        return search_result(x=[x], fun=found.fun, status=status, nfev=objective.nfev - start,
                             nit=int(getattr(found, "nit", found.nfev)), method=self.name)
