"""The paper's sweep: evaluate a grid of coefficients and keep the highest peak.

The paper (section 3, Figures 4 and 8) compares five coefficients spaced
evenly around the expected one; ``Sweep(points=5)`` does that over the
bounds. The default is a dense grid stepped by half the objective's
resolution (:meth:`calib.compensation.AirProblem.coefficient_resolution`),
and an optional ``finish`` estimator polishes the best grid point within its
neighbours, like ``scipy.optimize.brute(..., finish=...)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from calib.errors import InputError
from calib.result import Status, search_result

MAX_DENSE_POINTS = 4001
FLAT_RELATIVE = 1e-9


@dataclass(frozen=True)
class Sweep:
    """Grid search over the first coefficient.

    Parameters
    ----------
    points : int or None
        Grid size; ``None`` for a dense grid at half the objective's resolution
        (at least 21 points, at most 4001); 5 is the paper's sweep.
    finish : estimator or None
        Local strategy run in the bracket around the best grid point.
    """

    points: int | None = None
    finish: Any = None
    name = "sweep"

    def minimize(self, objective, bounds) -> "CalibrationResult":  # noqa: F821
        (lo, hi), *rest = bounds
        if rest:
            raise InputError("the sweep searches one coefficient; use --order 1 or another method")
        grid = np.linspace(lo, hi, self.grid_size(objective, lo, hi))
        scores = np.array([objective.evaluate(k).amplitude for k in grid])
        best = int(np.nanargmax(scores))
        spread = np.nanmax(scores) - np.nanmin(scores)
        if not spread > FLAT_RELATIVE * np.nanmax(np.abs(scores)):
            status = Status.FLAT
        elif best in (0, grid.size - 1):
            status = Status.EDGE
        else:
            status = Status.GRID
        result = search_result(x=[grid[best]], fun=-scores[best], status=status, nfev=objective.nfev,
                               nit=grid.size, method=self.label, grid=grid, scores=scores)
        if self.finish is None or status is Status.FLAT:
            return result
        bracket = (grid[max(best - 1, 0)], grid[min(best + 1, grid.size - 1)])
        polished = self.finish.minimize(objective, (bracket,))
        final_status = status if status is Status.EDGE else polished.status
        if -polished.fun < scores[best]:  # the finish must not lose the grid's best point
            return result.replace(nfev=objective.nfev, method=self.label)
        return polished.replace(status=final_status, success=final_status.success, message=final_status.value,
                                nfev=objective.nfev, nit=grid.size + polished.nit, method=self.label,
                                grid=grid, scores=scores)

    def grid_size(self, objective, lo: float, hi: float) -> int:
        if self.points is not None:
            if int(self.points) < 3:
                raise InputError(f"a sweep needs at least 3 points, got {self.points}")
            return int(self.points)
        step = 0.5 * objective.problem.coefficient_resolution()
        return int(min(MAX_DENSE_POINTS, max(21, math.ceil((hi - lo) / step) + 1)))

    @property
    def label(self) -> str:
        base = f"sweep({self.points})" if self.points else "sweep(dense)"
        return f"{base}+{self.finish.name}" if self.finish is not None else base
