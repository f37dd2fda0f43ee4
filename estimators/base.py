"""The estimator contract, and the two rules every strategy shares.

An estimator is a small immutable object holding only its settings; the
objective (one prepared capture) and the bounds are the arguments of
``minimize``, so one estimator serves many captures::

    class Estimator(Protocol):
        name: ClassVar[str]
        def minimize(self, objective: Objective, bounds: Bounds) -> CalibrationResult: ...

The rules: a search never loses the best point it has seen
(:func:`best_so_far`), and an optimum on a bound is a status, not a result
(:func:`near_edge`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import field
from typing import TYPE_CHECKING, Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from calib.core.result import CalibrationResult
from calib.pipeline.objective import Objective

if TYPE_CHECKING:
    import numpy.typing as npt

    from calib.pipeline.compensation import AirProblem

Bounds = Sequence[tuple[float, float]]
"""One ``(lo, hi)`` pair per coefficient."""

EDGE_FRACTION = 1e-3
"""An optimum within this fraction of the bounds' width from a bound is on the edge."""
RIDGE = 1.5
"""``x**3 = 1.5 x**2 + P3 / 20 + (linear)`` over ``x = n / N`` in ``[0, 1]``: a ``k2`` error ``dk2`` is undone, but for
its ``P3 / 20`` part, by ``dk = RIDGE * N * dk2`` (and a change of distance): the objective in ``(k, k2)`` is a
narrow ridge along that direction."""
RIDGE_RESOLUTIONS = 20.0
"""Along the ridge, one radian of the residual ``P3 / 20`` takes 20 of ``k2``'s resolutions."""


@runtime_checkable
class Estimator(Protocol):
    """A search strategy on the shared objective."""

    name: ClassVar[str]

    @property
    def max_order(self) -> int:
        """How many coefficients it can search (a class constant, or a property of its settings)."""
        ...

    def minimize(self, objective: Objective, bounds: Bounds) -> CalibrationResult:
        """Search ``bounds`` for the coefficient(s) that maximise the compensated peak (minimise ``objective``)."""
        ...


def search_basis(problem: AirProblem, dim: int) -> np.ndarray:
    """The steps a local search moves by (columns): one resolution of ``k``; with two coefficients, one radian
    along the ``k``-``k2`` ridge, which makes the objective nearly isotropic in these coordinates."""
    resolution = problem.coefficient_resolution(1)
    if dim == 1:
        return np.array([[resolution]])
    along = RIDGE_RESOLUTIONS * problem.coefficient_resolution(2)
    return np.array([[resolution, RIDGE * (problem.last + 1) * along], [0.0, along]])


def best_so_far(result: CalibrationResult, x: npt.ArrayLike, fun: float) -> CalibrationResult:
    """``result``, or the same result moved to the point ``x`` (objective ``fun``) where that one is lower.

    Every strategy passes the best point it saw apart from its answer (the
    grid's best, its own history, its start), so a polish that wanders off,
    a solver that ends worse than it started, or a round-off stop never
    loses it.
    """
    if not np.isfinite(fun) or (np.isfinite(result.fun) and result.fun <= fun):
        return result
    return result.replace(x=np.atleast_1d(np.asarray(x, dtype=float)), fun=float(fun))


def best_seen(result: CalibrationResult, objective: Objective, since: int) -> CalibrationResult:
    """:func:`best_so_far` with the best of ``objective``'s evaluations from number ``since`` on."""
    seen = objective.best(since)
    if seen is None:
        return result
    return best_so_far(result, [seen.coefficient, seen.coefficient2][: result.x.size],
                       -seen.score(objective.criterion))


def near_edge(x: npt.ArrayLike, bounds: Bounds, fraction: float = EDGE_FRACTION) -> bool:
    """True when any coefficient of ``x`` lies within ``fraction`` of its bounds' width from a bound."""
    lo = np.array([b[0] for b in bounds], dtype=float)
    hi = np.array([b[1] for b in bounds], dtype=float)
    x = np.atleast_1d(np.asarray(x, dtype=float))[: lo.size]
    return bool(np.any(np.minimum(x - lo, hi - x) < fraction * (hi - lo)))


def bounded(default: Any, low: float, high: float) -> Any:
    """A numeric option's field with the range it may take (inclusive), which :func:`estimators.get` checks: a
    service job or a command line gets no more work than a bench needs (a billion sweep points, a negative
    tolerance)."""
    return field(default=default, metadata={"range": (low, high)})
