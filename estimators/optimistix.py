"""Gradient-based search through the JAX objective with optimistix (BFGS, or golden section).

The derivative is that of the true peak amplitude with respect to the
coefficients (:meth:`calib.Objective.jax_amplitude`). A vmapped coarse grid
over the bounds gives the start; the solve is jitted; several captures are
solved at once with ``vmap`` (:meth:`Optimistix.minimize_many`). ``nfev``
counts the start grid, one value per step and the value at the solution;
each BFGS step also evaluates the gradient once (``njev``), golden section
none.

optimistix 0.1.0's ``GoldenSearch`` diverges on a bracket that does not start
at 0 (upstream issue 236): the golden solver works in the shifted variable
``u = (k - lo) / resolution`` on ``[0, (hi - lo) / resolution]``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from calib.core.errors import InputError, check_choice
from calib.core.jaxtools import float64, jit
from calib.core.physics import tied_coefficient2
from calib.core.result import Status, search_result
from calib.pipeline.compensation import stack_problems
from calib.pipeline.objective import jax_amplitude

from .base import best_so_far, bounded, near_edge

if TYPE_CHECKING:
    from calib.core.jaxtools import Array
    from calib.core.result import CalibrationResult
    from calib.pipeline.compensation import AirProblem
    from calib.pipeline.objective import Objective

    from .base import Bounds

SOLVERS = ("bfgs", "golden")


@dataclass(frozen=True)
class Optimistix:
    """optimistix on the amplitude in coefficients scaled by the objective's resolution.

    Parameters
    ----------
    solver : {"bfgs", "golden"}
        BFGS on the negative log amplitude from the best grid point, or golden
        section in the bracket around it (one coefficient).
    rtol, atol : float
        Solver tolerances (scaled units: 1 = one resolution).
    max_steps : int
    grid : int
        Coarse grid points (evaluated in one vmapped call) for the start.
    """

    solver: str = "bfgs"
    rtol: float = bounded(1e-10, 0.0, 1.0)
    atol: float = bounded(1e-6, 0.0, 1.0)
    max_steps: int = bounded(256, 1, 100_000)
    grid: int = bounded(41, 3, 100_000)
    name: ClassVar[str] = "optimistix"

    def __post_init__(self) -> None:
        check_choice(self.solver, SOLVERS, "optimistix solver")

    @property
    def max_order(self) -> int:
        """Two coefficients with BFGS, one with golden section."""
        return 1 if self.solver == "golden" else 2

    def minimize(self, objective: Objective, bounds: Bounds) -> CalibrationResult:
        """Solve one capture (:meth:`minimize_many` of one; :meth:`estimators.base.Estimator.minimize`)."""
        return self.minimize_many([objective], bounds)[0]

    def minimize_many(self, objectives: Sequence[Objective], bounds: Bounds) -> list[CalibrationResult]:
        """Solve several captures (objectives) with one jitted, vmapped solve."""
        import jax.numpy as jnp
        import optimistix as optx

        dim = len(bounds)
        if self.solver == "golden" and dim != 1:
            raise InputError("the golden-section solver searches one coefficient; use solver bfgs for two")
        problems = [o.problem for o in objectives]
        count = max(p.count for p in problems)          # one output count for the whole batch
        problems = [p if p.count == count else p.with_count(count) for p in problems]
        lo = np.array([b[0] for b in bounds])
        hi = np.array([b[1] for b in bounds])
        scale = np.array([[p.coefficient_resolution(order + 1) for order in range(dim)] for p in problems])
        solve = _solver(self.solver, self.rtol, self.atol, self.max_steps, self.grid, dim)
        with float64():
            batch = stack_problems(problems).as_xp(jnp)
            outputs = solve(batch, jnp.asarray(scale), jnp.asarray((hi[None, :] - lo[None, :]) / scale),
                            jnp.asarray(lo))
            u, fun, codes, steps, start, start_value = map(np.asarray, outputs)
        results = []
        # equinox types an Enumeration's members as str; they are EnumerationItems, whose _value is the code
        ok = int(optx.RESULTS.successful._value)  # type: ignore[attr-defined]
        max_steps = int(optx.RESULTS.nonlinear_max_steps_reached._value)  # type: ignore[attr-defined]
        gradients = self.solver == "bfgs"
        for i in range(len(objectives)):
            # scaled, shifted variable -> coefficients, clipped to the bounds
            def to_x(v: np.ndarray, scale: np.ndarray = scale[i]) -> np.ndarray:
                return lo + np.clip(v, 0.0, (hi - lo) / scale) * scale

            status = Status.CONVERGED if codes[i] == ok else (
                Status.MAX_EVALUATIONS if codes[i] == max_steps else Status.FAILED)
            if status is Status.CONVERGED and not (np.isfinite(fun[i]) and fun[i] <= start_value[i]):
                status = Status.FAILED                   # the solve ended worse than its start
            steps_i = int(steps[i])
            result = search_result(x=to_x(u[i]), fun=-float(np.exp(-fun[i])), status=status,
                                   nfev=self.grid + steps_i + 1, nit=steps_i, method=f"optimistix:{self.solver}",
                                   njev=steps_i if gradients else 0)
            result = best_so_far(result, to_x(start[i]), -float(np.exp(-start_value[i])))
            if result.status is Status.CONVERGED and near_edge(result.x, bounds):
                result = result.with_status(Status.EDGE)
            results.append(result)
        return results


@functools.cache
def _solver(solver: str, rtol: float, atol: float, max_steps: int, grid: int, dim: int) -> Callable[..., Any]:
    """The jitted, vmapped solve for these settings (compiled once per batch shape)."""
    import jax
    import jax.numpy as jnp
    import optimistix as optx

    def solve_one(problem: AirProblem, scale: Array, u_hi: Array, lo: Array) -> tuple[Array, ...]:
        def neg_log_amplitude(u: Array, args: Any) -> Array:
            k = lo + jnp.clip(u, 0.0, u_hi) * scale  # flat outside: the solver stops at a bound
            return -jnp.log(jax_amplitude(problem, k[0], k[1] if dim == 2 else tied_coefficient2(k[0])))

        # coarse start: a grid over the first coefficient (the second at the centre of its bounds)
        points = jnp.linspace(0.0, u_hi[0], grid)
        rest = [0.5 * u_hi[1]] if dim == 2 else []
        values = jax.vmap(lambda g: neg_log_amplitude(jnp.asarray([g] + rest), None))(points)
        best = jnp.argmin(values)
        start = jnp.asarray([points[best]] + rest)
        sol: optx.Solution    # of either solver
        if solver == "golden":
            step = u_hi[0] / (grid - 1)
            lower = jnp.maximum(points[best] - step, 0.0)
            upper = jnp.minimum(points[best] + step, u_hi[0])
            # optimistix 0.1.0's GoldenSearch diverges unless the bracket starts at 0: search v = u - lower
            # equinox's dataclass transform takes GoldenSearch's ClassVar norm for a field: no norm is needed
            sol = optx.minimise(lambda v, a: neg_log_amplitude(jnp.atleast_1d(v + lower), a),
                                optx.GoldenSearch(rtol=rtol, atol=atol),  # type: ignore[call-arg]
                                jnp.asarray(0.0),
                                options={"lower": 0.0, "upper": upper - lower}, max_steps=max_steps, throw=False)
            u = jnp.atleast_1d(sol.value + lower)
        else:
            sol = optx.minimise(neg_log_amplitude, optx.BFGS(rtol=rtol, atol=atol), start, max_steps=max_steps,
                                throw=False)
            u = sol.value
        return u, neg_log_amplitude(u, None), sol.result._value, sol.stats["num_steps"], start, values[best]

    return jit(jax.vmap(solve_one, in_axes=(0, 0, 0, None)))
