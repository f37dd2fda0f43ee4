"""The paper's sweep: evaluate a grid of coefficients and keep the highest peak.

The paper (section 3, Figures 4 and 8) compares five coefficients spaced
evenly around the expected one; ``GridSweep(points=5, finish=None)`` does that over the
bounds. The default is a dense grid stepped by two of the objective's
resolutions (:meth:`calib.pipeline.compensation.AirProblem.coefficient_resolution`:
1 rad of residual phase each; the peak in ``k`` is ~20 of them wide),
and a ``finish`` estimator polishes the best grid point within its
neighbours, like ``scipy.optimize.brute(..., finish=...)``: by default NLopt,
COBYLA for one coefficient (:data:`FINISH_1D`), BOBYQA for two. With two coefficients the grid
covers both, a step of one resolution in each (the coefficients are strongly
correlated: a cubic residual is partly undone by a quadratic one), and the
finish searches the box of the best point's neighbours.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, ClassVar, cast

import numpy as np

from calib.core.errors import InputError
from calib.core.physics import tied_coefficient2
from calib.core.progress import tracked
from calib.core.result import Status, search_result

from .base import RIDGE, RIDGE_RESOLUTIONS, Estimator, best_so_far, bounded, near_edge
from .nlopt import NLopt

if TYPE_CHECKING:
    from calib.core.result import CalibrationResult
    from calib.pipeline.objective import Objective

    from .base import Bounds

MAX_DENSE_POINTS = 4001
DENSE_STEP_RESOLUTIONS = 2.0
"""Dense grid step in resolutions (1 rad of residual phase each). The main lobe of the objective in k
is ~20 resolutions wide and a 1-resolution offset costs ~0.5 % of the peak: the best of a 2-resolution
grid always sits next to the optimum, and the finish polishes between its neighbours."""
FLAT_RELATIVE = 1e-9
POLISH_MOVES = 3
"""How many times a two-coefficient polish may move its box to where it ended."""


AUTO = "auto"
"""``finish`` default: :func:`default_finish` for the number of coefficients."""


FINISH_1D = "LN_COBYLA"
"""NLopt's algorithm for the polish of a one-coefficient grid: it ends closer to the top than scipy's
bounded Brent (the ``brent`` strategy) at a small cost in evaluations, NLopt is already the two-coefficient
polish, and leaving ``scipy.optimize`` out of the default search keeps its imports out of a fresh process's
first calibration; the comparison with Brent and NLopt's other algorithms is in docs/benchmarks.md."""


def default_finish(order: int) -> Estimator:
    """The polish of a grid: NLopt, :data:`FINISH_1D` for one coefficient; for two its default (BOBYQA) along
    the ridge."""
    return NLopt(FINISH_1D) if order == 1 else NLopt(ridge=True)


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

    points: int | None = bounded(None, 3, 1_000_000)
    finish: Estimator | str | None = field(default=AUTO, metadata={"estimator": True})
    name: ClassVar[str] = "sweep"
    max_order: ClassVar[int] = 2

    def minimize(self, objective: Objective, bounds: Bounds) -> CalibrationResult:
        """Evaluate the grid over ``bounds``, then polish its best point with ``finish``
        (:meth:`estimators.base.Estimator.minimize`)."""
        if self.finish == AUTO:
            return GridSweep(self.points, default_finish(len(bounds))).minimize(objective, bounds)
        if len(bounds) == 2:
            return self._minimize_2d(objective, bounds)
        (lo, hi), = bounds
        if not hi > lo:
            raise InputError(f"bounds ({lo}, {hi}) do not bracket anything: need lo < hi")
        start = objective.nfev
        grid = np.linspace(lo, hi, self.grid_size(objective, lo, hi))
        scores = _finite(objective.score(k) for k in tracked(grid, "sweep grid"))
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
        return self._finish(objective, result, bracket, bounds, half=(grid[1] - grid[0],))

    def _minimize_2d(self, objective: Objective, bounds: Bounds) -> CalibrationResult:
        """Two coefficients: a grid in ``k`` of the one-coefficient model (``k2 = 2 k**2``), then a grid along the
        ``k``-``k2`` ridge through its best point, then the finish in a box around the ridge's best point.

        A ``k2`` error leaves the cubic residual phase ``pi r dk2 n**3``; over the record all of it but
        ``P3 / 20`` (the third shifted Legendre polynomial in ``n / N``) is undone by ``dk = RIDGE * N * dk2``
        and a change of distance: the objective is a narrow ridge along that direction, flat over
        ``RIDGE_RESOLUTIONS`` of ``k2``'s resolution per radian. A product grid steps across the ridge and
        misses it; these two grids follow it.
        """
        (lo, hi), (lo2, hi2) = bounds
        if not (hi > lo and hi2 > lo2):
            raise InputError(f"bounds {bounds} do not bracket anything: need lo < hi for both coefficients")
        start = objective.nfev
        problem = objective.problem
        size = problem.last + 1
        grid1 = np.linspace(lo, hi, self.grid_size(objective, lo, hi))
        scores1 = _finite(objective.score(k) for k in tracked(grid1, "sweep grid"))    # the one-coefficient model
        i = int(np.nanargmax(scores1))
        k2_start = min(max(tied_coefficient2(grid1[i]), lo2), hi2)
        step2 = DENSE_STEP_RESOLUTIONS * RIDGE_RESOLUTIONS * problem.coefficient_resolution(2)
        count2 = self.points or int(np.clip(np.ceil((hi2 - lo2) / step2) + 1, 21, MAX_DENSE_POINTS))
        grid2 = np.linspace(lo2, hi2, count2)
        ridge = grid1[i] + RIDGE * size * (grid2 - k2_start)
        on = (ridge >= lo) & (ridge <= hi)
        scores2 = _finite(objective.score(k, k2) if inside else np.nan
                          for k, k2, inside in tracked(zip(ridge, grid2, on), "sweep ridge", total=grid2.size))
        j = int(np.nanargmax(scores2))
        scores = np.concatenate([scores1, scores2])
        grid = np.concatenate([np.column_stack([grid1, tied_coefficient2(grid1)]),
                               np.column_stack([ridge, grid2])])
        spread = np.nanmax(scores) - np.nanmin(scores)
        if not spread > FLAT_RELATIVE * np.nanmax(np.abs(scores)):
            status = Status.FLAT
        elif (i in (0, grid1.size - 1) or j in (0, grid2.size - 1)
              or not (on[max(j - 1, 0)] and on[min(j + 1, grid2.size - 1)])):
            status = Status.EDGE
        else:
            status = Status.GRID
        x = [ridge[j], grid2[j]]
        result = search_result(x=x, fun=-scores2[j], status=status, nfev=objective.nfev - start,
                               nit=int(np.isfinite(scores).sum()), method=self.label, grid=grid, scores=scores)
        half = (DENSE_STEP_RESOLUTIONS * problem.coefficient_resolution(1) + RIDGE * size * step2, step2)
        return self._finish(objective, result, _box(x, half, bounds), bounds, half=half)

    def _finish(self, objective: Objective, result: CalibrationResult, bracket: Bounds, bounds: Bounds, *,
                half: Sequence[float] | None = None) -> CalibrationResult:
        """Polish the grid's best point within ``bracket``. With ``half`` (half widths per coefficient), a
        polish that ends on its box's edge inside the bounds moves the box there and polishes again: the
        edge of a box is not the edge of the bounds."""
        if self.finish is None or result.status is Status.FLAT:
            return result
        finish = cast(Estimator, self.finish)     # "auto" was resolved by minimize
        polished = finish.minimize(objective, bracket)
        nfev, nit = polished.nfev, polished.nit
        for _ in range(POLISH_MOVES if half is not None else 0):
            if polished.status is not Status.EDGE or near_edge(polished.x, bounds):
                break
            box = _box(polished.x, cast(Sequence[float], half), bounds)    # the loop runs only with half
            polished = finish.minimize(objective, box)
            nfev, nit = nfev + polished.nfev, nit + polished.nit
        polished = polished.replace(nfev=nfev, nit=nit)
        if half is not None and polished.status is Status.EDGE and not near_edge(polished.x, bounds):
            polished = polished.with_status(Status.MAX_EVALUATIONS, "the polish kept reaching the edge of its box")
        inside = all(lo <= x <= hi for x, (lo, hi) in zip(polished.x, bounds))
        if not inside:        # the polish left the bounds: the grid's best point, on the edge
            return result.replace(nfev=result.nfev + polished.nfev).with_status(Status.EDGE)
        if result.status is Status.EDGE and polished.status is not Status.EDGE:
            polished = polished.with_status(Status.EDGE)
        polished = best_so_far(polished, result.x, result.fun)
        return polished.replace(nfev=result.nfev + polished.nfev, nit=result.nit + polished.nit, method=self.label,
                                grid=result.grid, scores=result.scores)

    def grid_size(self, objective: Objective, lo: float, hi: float) -> int:
        """Points of a grid over ``lo..hi``: ``points``, or the dense grid's (:data:`DENSE_STEP_RESOLUTIONS`)."""
        if self.points is not None:
            if int(self.points) < 3:
                raise InputError(f"a sweep needs at least 3 points, got {self.points}")
            return int(self.points)
        step = DENSE_STEP_RESOLUTIONS * objective.problem.coefficient_resolution()
        return int(min(MAX_DENSE_POINTS, max(21, math.ceil((hi - lo) / step) + 1)))

    @property
    def label(self) -> str:
        """The method's name in results: ``sweep(5)``, ``sweep(dense)+nlopt``, ..."""
        base = f"sweep({self.points})" if self.points else "sweep(dense)"
        if self.finish is None:
            return base
        return f"{base}+{self.finish if self.finish == AUTO else cast(Estimator, self.finish).name}"


def dense_sweep(order: int = 1) -> GridSweep:
    """The default strategy: a dense grid polished by :func:`default_finish`."""
    return GridSweep(finish=default_finish(order))


def _box(x: Sequence[float] | np.ndarray, half: Sequence[float], bounds: Bounds) -> tuple[tuple[float, float], ...]:
    """The box ``x +/- half`` (per coefficient), clipped to ``bounds``."""
    return tuple((max(lo, c - h), min(hi, c + h)) for c, h, (lo, hi) in zip(x, half, bounds))


def _finite(scores: Iterable[float]) -> np.ndarray:
    """Scores as an array, ``-inf`` (a peak without an FWHM in the band) as NaN: unknown, not the worst."""
    out = np.array(list(scores), dtype=float)
    out[~np.isfinite(out)] = np.nan
    if np.isnan(out).all():
        raise InputError("no point of the grid has a score: the peak is wider than the search band everywhere; "
                         "use --criterion amplitude")
    return out
