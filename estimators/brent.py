"""Bounded one-dimensional search (scipy's Brent method), widening its bracket off an edge."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

from calib.core.errors import InputError
from calib.core.result import Status, search_result

from .base import EDGE_FRACTION, best_seen, bounded, near_edge

if TYPE_CHECKING:
    from calib.core.result import CalibrationResult
    from calib.pipeline.objective import Objective

    from .base import Bounds


@dataclass(frozen=True)
class Brent:
    """``scipy.optimize.minimize_scalar(method="bounded")`` in a scaled variable.

    When the optimum lands on an edge of the bracket, the bracket is moved
    there and doubled, up to ``widen`` times; a result still on an edge has
    the status ``EDGE``.

    Parameters
    ----------
    xatol : float
        Tolerance on the coefficient, as a fraction of the objective's
        resolution (the ``k`` change that leaves 1 rad of residual phase).
    maxiter : int
        Maximum iterations per bracket (one evaluation each).
    widen : int
        How many times the bracket may move and double.
    """

    xatol: float = bounded(1e-4, 1e-12, 1.0)
    maxiter: int = bounded(200, 1, 10_000)
    widen: int = bounded(4, 0, 64)
    name: ClassVar[str] = "brent"
    max_order: ClassVar[int] = 1

    def minimize(self, objective: Objective, bounds: Bounds) -> CalibrationResult:
        """Search the one coefficient's bounds (:meth:`estimators.base.Estimator.minimize`)."""
        (lo, hi), *rest = bounds
        if rest:
            raise InputError("brent searches one coefficient; use --order 1 or another method (nlopt, optimistix)")
        if not hi > lo:
            raise InputError(f"bounds ({lo}, {hi}) do not bracket anything: need lo < hi")
        import scipy.optimize  # here: imports that only this strategy needs

        start = objective.nfev
        resolution = objective.problem.coefficient_resolution()
        nit = 0
        for _attempt in range(self.widen + 1):
            width = hi - lo
            found = scipy.optimize.minimize_scalar(
                # B023: minimize_scalar calls the lambda only within this iteration, with this lo and width
                lambda u: objective(lo + u * width), bounds=(0.0, 1.0), method="bounded",  # noqa: B023
                options={"xatol": self.xatol * resolution / width, "maxiter": int(self.maxiter)})
            nit += int(getattr(found, "nit", found.nfev))
            x = lo + found.x * width
            if not found.success:
                status = Status.MAX_EVALUATIONS
                break
            if not near_edge([x], [(lo, hi)], max(EDGE_FRACTION, 10 * self.xatol * resolution / width)):
                status = Status.CONVERGED
                break
            status = Status.EDGE
            lo, hi = x - width, x + width
        result = search_result(x=[x], fun=found.fun, status=status, nfev=objective.nfev - start, nit=nit,
                               method=self.name)
        return best_seen(result, objective, start)
