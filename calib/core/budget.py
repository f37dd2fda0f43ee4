"""The distance's uncertainty budget in the sense of the GUM (JCGM 100:2008): every contribution with its input's
standard uncertainty, its sensitivity coefficient and its share; the combined standard uncertainty, the effective
degrees of freedom (Welch-Satterthwaite, GUM G.4.1) and the expanded uncertainty at ``k = 2`` (docs/uncertainty.md).

The contributions are the terms the calibration already adds in quadrature (:func:`calib.calibration.single.
with_systematic`), kept apart: the budget's combined uncertainty is the result's ``distance_std_m``, the same
number, and a test holds it so.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

COVERAGE_FACTOR = 2.0
"""``k`` of the expanded uncertainty ``U = k u_c`` (about 95 % for a Gaussian; GUM 6.3.3)."""


@dataclass(frozen=True)
class Contribution:
    """One input quantity of the budget (GUM 5.1.2).

    Attributes
    ----------
    name : str
        What it is, as a certificate's row reads.
    standard_uncertainty : float
        ``u(x_i)``, in ``unit``.
    unit : str
    sensitivity : float
        ``c_i = df/dx_i``: metres of distance per ``unit``.
    kind : {"A", "B"}
        GUM's type of evaluation: ``A`` from the capture's own statistics, ``B`` from a model, a bound or a
        value given.
    dof : float
        Degrees of freedom of ``u(x_i)``; infinite where it is known exactly (a model's closed form, a value
        given), a replicate count less one for a bootstrap.
    """

    name: str
    standard_uncertainty: float
    unit: str = "m"
    sensitivity: float = 1.0
    kind: str = "B"
    dof: float = math.inf

    @property
    def u_m(self) -> float:
        """``|c_i| u(x_i)``: the distance's standard uncertainty from this input (m)."""
        return abs(self.sensitivity) * self.standard_uncertainty


def combined(contributions: Iterable[Contribution]) -> float:
    """``u_c = sqrt(sum (c_i u(x_i))**2)``: the inputs are uncorrelated (each is a separate physical cause)."""
    return math.sqrt(sum(c.u_m ** 2 for c in contributions))


def effective_dof(contributions: Iterable[Contribution]) -> float:
    """Welch-Satterthwaite (GUM G.4.1): ``nu_eff = u_c**4 / sum (c_i u_i)**4 / nu_i``; infinite where every
    ``nu_i`` is."""
    rows = list(contributions)
    u_c = combined(rows)
    denominator = sum(c.u_m ** 4 / c.dof for c in rows if math.isfinite(c.dof) and c.dof > 0)
    return u_c ** 4 / denominator if denominator > 0 else math.inf


def budget(contributions: Iterable[Contribution], *, coverage_factor: float = COVERAGE_FACTOR) -> dict[str, Any]:
    """The budget record a result carries (``uncertainty_budget``): every contribution with a nonzero share,
    largest first, then ``combined_m``, ``dof_effective`` (``None``: infinite), ``coverage_factor`` and
    ``expanded_m``."""
    rows = [c for c in contributions if c.u_m > 0 and math.isfinite(c.u_m)]
    u_c = combined(rows)
    nu = effective_dof(rows)
    table = [{"name": c.name, "standard_uncertainty": c.standard_uncertainty, "unit": c.unit,
              "sensitivity": c.sensitivity, "sensitivity_unit": "m" if c.unit == "m" else f"m/{c.unit}",
              "u_m": c.u_m, "share": c.u_m ** 2 / u_c ** 2 if u_c > 0 else 0.0, "type": c.kind,
              "dof": c.dof if math.isfinite(c.dof) else None}
             for c in sorted(rows, key=lambda c: -c.u_m)]
    return {"standard": "JCGM 100:2008", "quantity": "distance_m", "contributions": table, "combined_m": u_c,
            "dof_effective": nu if math.isfinite(nu) else None, "coverage_factor": coverage_factor,
            "expanded_m": coverage_factor * u_c}


def with_contribution(record: dict[str, Any], row: Contribution) -> dict[str, Any]:
    """A :func:`budget` record with one more contribution, combined again."""
    rows = [Contribution(r["name"], r["standard_uncertainty"], r["unit"], r["sensitivity"], r["type"],
                         math.inf if r["dof"] is None else r["dof"]) for r in record.get("contributions", [])]
    return budget(rows + [row], coverage_factor=record.get("coverage_factor", COVERAGE_FACTOR))


def budget_lines(record: dict[str, Any]) -> list[str]:
    """The budget as the text summary's table: one line per contribution, then the combined and expanded
    uncertainties."""
    if not record:
        return []
    lines = [f"{'uncertainty budget (GUM)':56}{'u(x_i)':>12} {'unit':6}{'c_i':>11}{'u_i (nm)':>11}{'share':>7}"]
    for row in record["contributions"]:
        lines.append(f"  {row['name'][:54]:54}{row['standard_uncertainty']:12.4g} {row['unit']:6}"
                     f"{row['sensitivity']:11.4g}{row['u_m'] * 1e9:11.2f}{100 * row['share']:6.1f}%")
    dof = record["dof_effective"]
    lines.append(f"  combined u_c {record['combined_m'] * 1e9:.2f} nm (effective dof "
                 f"{'infinite' if dof is None else f'{dof:.3g}'}), expanded U = {record['coverage_factor']:g} u_c "
                 f"= {record['expanded_m'] * 1e9:.2f} nm")
    return lines
