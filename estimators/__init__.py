"""Search strategies for the modulation coefficient, all on the one shared objective.

Each strategy is a small immutable object holding only its settings
(:class:`Estimator`); the objective (one prepared capture) and the bounds are
arguments of ``minimize(objective, bounds)``, which returns a
:class:`calib.CalibrationResult` with scipy's fields filled.

========== =====================================================================
sweep      the paper's grid (5 points, or dense), polished by a local strategy
brent      bounded 1-D search (scipy), bracket widened off an edge
nlopt      LN_SBPLX, LN_COBYLA, LN_NELDERMEAD, GN_DIRECT_L; LN_BOBYQA for two
optimistix gradient-based (BFGS, or golden section) through the JAX objective
emcee      posterior over coefficient(s) and distance
========== =====================================================================
"""

from __future__ import annotations

import dataclasses

from calib.errors import InputError, check_choice

from .base import Bounds, Estimator
from .brent import Brent
from .emcee import Emcee
from .nlopt import NLopt
from .optimistix import Optimistix
from .sweep import GridSweep, dense_sweep

CLASSES: dict[str, type] = {cls.name: cls for cls in (GridSweep, Brent, NLopt, Optimistix, Emcee)}
METHODS = tuple(CLASSES)
"""Names of the strategies (``--method``)."""
NONE = "none"
"""An estimator option given as ``"none"`` is ``None``: no polish for a sweep's ``finish``, the default start
(the dense sweep) for emcee's ``start``."""


def get(name: str, **options) -> Estimator:
    """The estimator called ``name`` with ``options``; unknown names and options fail clearly.

    An option that takes an estimator (a sweep's ``finish``, emcee's
    ``start``) also takes a method name, or ``"none"``; ``None`` values are
    left at the default.
    """
    check_choice(name, METHODS, "method")
    cls = CLASSES[name]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(k for k, v in options.items() if k not in fields and v is not None)
    if unknown:
        raise InputError(f"method {name!r} has no option(s) {unknown}; it takes {sorted(fields)}")
    settings = {}
    for key, value in options.items():
        if value is None:
            continue
        if fields[key].metadata.get("estimator") and isinstance(value, str) and value != fields[key].default:
            value = None if value == NONE else get(value)
        settings[key] = value
    try:
        return cls(**settings)
    except TypeError as exc:
        raise InputError(f"method {name!r}: {exc}") from None


__all__ = ["Bounds", "Brent", "Emcee", "Estimator", "GridSweep", "METHODS", "NLopt", "Optimistix", "dense_sweep",
           "get"]
