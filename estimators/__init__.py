"""Search strategies for the modulation coefficient, all on the one shared objective.

Each strategy is a small immutable object holding only its settings; the
objective (one prepared capture) and the bounds are arguments of
``minimize(objective, bounds)``, which returns a :class:`calib.CalibrationResult`
with scipy's fields filled.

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

from calib.errors import InputError

from .brent import Brent
from .emcee import Emcee
from .nlopt import NLopt
from .optimistix import Optimistix
from .sweep import Sweep

METHODS = ("sweep", "brent", "nlopt", "optimistix", "emcee")
_CLASSES = {"sweep": Sweep, "brent": Brent, "nlopt": NLopt, "optimistix": Optimistix, "emcee": Emcee}


def get(name: str, *, order: int = 1, **options):
    """The estimator called ``name`` with ``options``; unknown names and options fail clearly.

    ``finish`` (sweep) and ``start`` (emcee) may name another method.
    Defaults depend on ``order``: two coefficients use LN_BOBYQA in nlopt and
    as the sweep's finish.
    """
    if name not in _CLASSES:
        raise InputError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}")
    cls = _CLASSES[name]
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(k for k, v in options.items() if k not in names and v is not None)
    if unknown:
        raise InputError(f"method {name!r} has no option(s) {unknown}; it takes {sorted(names)}")
    settings = {k: v for k, v in options.items() if v is not None}
    if name == "sweep":
        finish = settings.get("finish", "brent" if order == 1 else "nlopt")
        settings["finish"] = _nested(finish, order)
    if name == "nlopt" and order == 2:
        settings.setdefault("algorithm", "LN_BOBYQA")
    if name == "emcee" and "start" in settings:
        settings["start"] = _nested(settings["start"], order)
    try:
        return cls(**settings)
    except TypeError as exc:
        raise InputError(f"method {name!r}: {exc}") from None


def _nested(spec, order):
    if spec is None or spec == "none":
        return None
    if isinstance(spec, str):
        return get(spec, order=order)
    return spec


__all__ = ["Brent", "Emcee", "METHODS", "NLopt", "Optimistix", "Sweep", "get"]
