"""NLopt's derivative-free and global algorithms on the shared objective.

Known pitfalls handled here: the objective returns a Python ``float``;
exceptions are disabled, so a round-off-limited stop keeps the best point
(``ROUNDOFF_LIMITED`` becomes a status); NEWUOA and BOBYQA need two or more
dimensions and are refused for one coefficient; bad arguments surface as
``nlopt.invalid_argument``, which becomes an :class:`calib.InputError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from calib.core.errors import InputError, check_choice
from calib.core.result import Status, search_result

from .base import best_seen, bounded, near_edge, search_basis

if TYPE_CHECKING:
    import numpy.typing as npt

    from calib.core.result import CalibrationResult
    from calib.pipeline.objective import Objective

    from .base import Bounds

ALGORITHMS = ("LN_SBPLX", "LN_COBYLA", "LN_NELDERMEAD", "GN_DIRECT_L", "LN_BOBYQA", "LN_NEWUOA_BOUND", "LN_PRAXIS")
MULTI_DIMENSIONAL = ("LN_BOBYQA", "LN_NEWUOA", "LN_NEWUOA_BOUND")
DEFAULT_ALGORITHMS = {1: "LN_SBPLX", 2: "LN_BOBYQA"}
"""The algorithm when none is named, by the number of coefficients."""
MAXEVAL_LOCAL, MAXEVAL_GLOBAL = 600, 3000
"""Default evaluation budgets of the local algorithms and of DIRECT."""


def status_of(code: int) -> Status:
    """NLopt's return code as a status."""
    import nlopt

    if code in (nlopt.SUCCESS, nlopt.XTOL_REACHED, nlopt.FTOL_REACHED, nlopt.STOPVAL_REACHED):
        return Status.CONVERGED
    if code in (nlopt.MAXEVAL_REACHED, nlopt.MAXTIME_REACHED):
        return Status.MAX_EVALUATIONS
    if code == nlopt.ROUNDOFF_LIMITED:
        return Status.ROUNDOFF
    return Status.FAILED


XTOL = 1e-6
"""Default step tolerance in resolutions (one radian of residual phase each; along the ridge, one radian of
its ``P3 / 20``), far below the statistical std, ~``1 / sqrt(N * SNR)`` of them: a coarser tolerance let the
two-coefficient polish stop short of the top by more than the noise allows, for a few evaluations saved
(docs/benchmarks.md)."""


@dataclass(frozen=True)
class NLopt:
    """One NLopt algorithm, in coefficients scaled by the objective's resolution (or along the ridge).

    Parameters
    ----------
    algorithm : str, optional
        ``LN_SBPLX`` (the default for one coefficient), ``LN_COBYLA``,
        ``LN_NELDERMEAD``, ``GN_DIRECT_L`` (global over the bounds),
        ``LN_BOBYQA`` (the default for two) / ``LN_NEWUOA_BOUND`` (two or
        more coefficients), ``LN_PRAXIS``.
    xtol : float, optional
        Absolute tolerance, in units of the objective's resolution (default
        :data:`XTOL`). DIRECT's boxes shrink globally and rarely meet it: it stops
        when the best peak improves by less than ``ftol`` (relative).
    ftol : float
        Relative tolerance on the peak amplitude for the global algorithms (default 1e-12).
    maxeval : int, optional
        Evaluation budget; default :data:`MAXEVAL_LOCAL` (local), :data:`MAXEVAL_GLOBAL` (DIRECT).
    ridge : bool
        Two coefficients: move in coordinates along and across the ``k``-``k2`` ridge
        (:func:`estimators.base.search_basis`), where the objective is nearly isotropic; for a polish near
        the optimum (the sweep's finish). Otherwise each coefficient in units of its resolution.
    """

    algorithm: str | None = None
    xtol: float = bounded(XTOL, 0.0, 1.0)
    ftol: float = bounded(1e-12, 0.0, 1.0)
    maxeval: int | None = bounded(None, 1, 1_000_000)
    ridge: bool = False
    name: ClassVar[str] = "nlopt"
    max_order: ClassVar[int] = 2

    def __post_init__(self) -> None:
        if self.algorithm is not None:
            check_choice(self.algorithm, ALGORITHMS, "nlopt algorithm")

    def minimize(self, objective: Objective, bounds: Bounds) -> CalibrationResult:
        """Run the algorithm inside ``bounds`` from their centre (:meth:`estimators.base.Estimator.minimize`)."""
        import nlopt

        dim = len(bounds)
        algorithm = self.algorithm or DEFAULT_ALGORITHMS[min(dim, 2)]
        if algorithm in MULTI_DIMENSIONAL and dim < 2:
            raise InputError(f"{algorithm} needs two or more coefficients: use --order 2, or LN_SBPLX, "
                             "LN_COBYLA, LN_NELDERMEAD or GN_DIRECT_L for one")
        lo = np.array([b[0] for b in bounds], dtype=float)
        hi = np.array([b[1] for b in bounds], dtype=float)
        basis = search_basis(objective.problem, dim) if self.ridge else np.diag(
            [objective.problem.coefficient_resolution(order + 1) for order in range(dim)])
        center = 0.5 * (lo + hi)
        corners = np.linalg.solve(basis, (np.array(np.meshgrid(*zip(lo, hi))).reshape(dim, -1).T - center).T)
        u_lo, u_hi = corners.min(axis=1), corners.max(axis=1)    # the box's image, and a little more
        start = objective.nfev

        def coefficients(u: npt.ArrayLike) -> np.ndarray:
            return np.clip(center + basis @ np.asarray(u, dtype=float), lo, hi)

        def fun(u: np.ndarray, grad: np.ndarray) -> float:
            return float(objective(coefficients(u)))

        opt = nlopt.opt(getattr(nlopt, algorithm), dim)
        opt.set_exceptions_enabled(False)
        try:
            opt.set_lower_bounds(list(u_lo))
            opt.set_upper_bounds(list(u_hi))
            opt.set_min_objective(fun)
            is_global = algorithm.startswith("GN_")
            opt.set_xtol_abs(self.xtol)
            if is_global:
                opt.set_ftol_rel(self.ftol)
            opt.set_maxeval(int(self.maxeval if self.maxeval is not None
                                else (MAXEVAL_GLOBAL if is_global else MAXEVAL_LOCAL)))
            opt.set_initial_step(list((u_hi - u_lo) / 8))
            u = opt.optimize(np.zeros(dim))
        except (nlopt.invalid_argument, ValueError) as exc:
            raise InputError(f"nlopt refused its arguments: {exc}") from None
        code = opt.last_optimize_result()
        result = search_result(x=coefficients(u), fun=opt.last_optimum_value(), status=status_of(code),
                               nfev=objective.nfev - start, nit=objective.nfev - start, method=f"nlopt:{algorithm}",
                               note=f"nlopt code {code}")
        result = best_seen(result, objective, start)
        if result.status is Status.CONVERGED and near_edge(result.x, bounds):
            result = result.with_status(Status.EDGE, result.note)
        return result
