"""The paper's sweep: evaluate a grid of coefficients and keep the highest peak.

The paper (section 3, Figures 4 and 8) compares five coefficients spaced
evenly around the expected one; ``GridSweep(points=5, finish=None)`` does that over the
bounds. The default is a dense grid stepped by two of the objective's
resolutions (:meth:`calib.compensation.AirProblem.coefficient_resolution`:
1 rad of residual phase each; the peak in ``k`` is ~20 of them wide),
and a ``finish`` estimator polishes the best grid point within its
neighbours, like ``scipy.optimize.brute(..., finish=...)``: by default Brent
for one coefficient, NLopt's BOBYQA for two. With two coefficients the grid
covers both, a step of one resolution in each (the coefficients are strongly
correlated: a cubic residual is partly undone by a quadratic one), and the
finish searches the box of the best point's neighbours.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from calib.errors import InputError
from calib.result import Status, search_result

from .base import Estimator, best_so_far
from .brent import Brent
from .nlopt import NLopt

MAX_DENSE_POINTS = 4001
DENSE_STEP_RESOLUTIONS = 2.0
"""Dense grid step in resolutions (1 rad of residual phase each). The main lobe of the objective in k
is ~20 resolutions wide and a 1-resolution offset costs ~0.5 % of the peak: the best of a 2-resolution
grid always sits next to the optimum, and the finish polishes between its neighbours."""
MAX_GRID_2D = (161, 41)
FLAT_RELATIVE = 1e-9


AUTO = "auto"
"""``finish`` default: :func:`default_finish` for the number of coefficients."""


def default_finish(order: int) -> Estimator:
    """The polish of a grid: Brent for one coefficient, NLopt (its default for two: BOBYQA) for two."""
    return Brent() if order == 1 else NLopt()


@dataclass(frozen=True)
class GridSweep:
    """Grid search over the coefficient(s) (``--method sweep``), polished by a local strategy.

    Parameters
    ----------
    points : int or None
        Grid size; ``None`` for a dense grid at two of the objective's resolutions
        (at least 21 points, at most 4001); 5 with ``finish=None`` is the paper's sweep.
    finish : estimator, ``"auto"`` or None
        Local strategy run in the bracket around the best grid point;
        ``"auto"`` (default): :func:`default_finish`; ``None``: the grid's best point.
    """

    points: int | None = None
    finish: Estimator | str | None = field(default=AUTO, metadata={"estimator": True})
    name: ClassVar[str] = "sweep"

    def minimize(self, objective, bounds):
        if self.finish == AUTO:
            return GridSweep(self.points, default_finish(len(bounds))).minimize(objective, bounds)
        if len(bounds) == 2:
            return self._minimize_2d(objective, bounds)
        (lo, hi), = bounds
        if not hi > lo:
            raise InputError(f"bounds ({lo}, {hi}) do not bracket anything: need lo < hi")
        start = objective.nfev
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
        result = search_result(x=[grid[best]], fun=-scores[best], status=status, nfev=objective.nfev - start,
                               nit=grid.size, method=self.label, grid=grid, scores=scores)
        bracket = ((grid[max(best - 1, 0)], grid[min(best + 1, grid.size - 1)]),)
        return self._finish(objective, result, bracket, bounds)

    def _minimize_2d(self, objective, bounds):
        (lo, hi), (lo2, hi2) = bounds
        if not (hi > lo and hi2 > lo2):
            raise InputError(f"bounds {bounds} do not bracket anything: need lo < hi for both coefficients")
        start = objective.nfev
        problem = objective.problem
        n1 = int(self.points) if self.points else int(np.clip(np.ceil((hi - lo) / problem.coefficient_resolution(1)) + 1,
                                                               21, MAX_GRID_2D[0]))
        n2 = int(np.clip(np.ceil((hi2 - lo2) / problem.coefficient_resolution(2)) + 1, 5, MAX_GRID_2D[1]))
        grid1, grid2 = np.linspace(lo, hi, n1), np.linspace(lo2, hi2, n2)
        scores = np.array([[objective.evaluate(k, k2).amplitude for k2 in grid2] for k in grid1])
        i, j = np.unravel_index(int(np.nanargmax(scores)), scores.shape)
        spread = np.nanmax(scores) - np.nanmin(scores)
        if not spread > FLAT_RELATIVE * np.nanmax(np.abs(scores)):
            status = Status.FLAT
        elif i in (0, n1 - 1) or j in (0, n2 - 1):
            status = Status.EDGE
        else:
            status = Status.GRID
        result = search_result(x=[grid1[i], grid2[j]], fun=-scores[i, j], status=status,
                               nfev=objective.nfev - start, nit=scores.size, method=self.label,
                               grid=np.stack(np.meshgrid(grid1, grid2, indexing="ij"), axis=-1).reshape(-1, 2),
                               scores=scores.ravel())
        box = ((grid1[max(i - 1, 0)], grid1[min(i + 1, n1 - 1)]), (grid2[max(j - 1, 0)], grid2[min(j + 1, n2 - 1)]))
        return self._finish(objective, result, box, bounds)

    def _finish(self, objective, result, bracket, bounds):
        if self.finish is None or result.status is Status.FLAT:
            return result
        polished = self.finish.minimize(objective, bracket)
        inside = all(lo <= x <= hi for x, (lo, hi) in zip(polished.x, bounds))
        if not inside:        # the polish left the bounds: the grid's best point, on the edge
            return result.replace(nfev=result.nfev + polished.nfev).with_status(Status.EDGE)
        if result.status is Status.EDGE and polished.status is not Status.EDGE:
            polished = polished.with_status(Status.EDGE)
        polished = best_so_far(polished, result.x, result.fun)
        return polished.replace(nfev=result.nfev + polished.nfev, nit=result.nit + polished.nit, method=self.label,
                                grid=result.grid, scores=result.scores)

    def grid_size(self, objective, lo: float, hi: float) -> int:
        if self.points is not None:
            if int(self.points) < 3:
                raise InputError(f"a sweep needs at least 3 points, got {self.points}")
            return int(self.points)
        step = DENSE_STEP_RESOLUTIONS * objective.problem.coefficient_resolution()
        return int(min(MAX_DENSE_POINTS, max(21, math.ceil((hi - lo) / step) + 1)))

    @property
    def label(self) -> str:
        """The method's name in results: ``sweep(5)``, ``sweep(dense)+brent``, ..."""
        base = f"sweep({self.points})" if self.points else "sweep(dense)"
        if self.finish is None:
            return base
        return f"{base}+{self.finish if self.finish == AUTO else self.finish.name}"


def dense_sweep(order: int = 1) -> GridSweep:
    """The default strategy: a dense grid polished by :func:`default_finish`."""
    return GridSweep(finish=default_finish(order))
