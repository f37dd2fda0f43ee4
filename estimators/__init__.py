"""Search strategies for the modulation coefficient, all on the one shared objective.

Each strategy is a small immutable object holding only its settings; the
objective (one prepared capture) and the bounds are arguments of
``minimize(objective, bounds)``, which returns a :class:`calib.CalibrationResult`
with scipy's fields filled.
"""

from __future__ import annotations

from calib.errors import InputError

from .brent import Brent
from .sweep import Sweep

METHODS = ("sweep", "brent")


def get(name: str, **options):
    """The estimator called ``name`` with ``options`` (unknown names and options fail clearly)."""
    if name == "sweep":
        return _build(Sweep, options, defaults={"finish": Brent()})
    if name == "brent":
        return _build(Brent, options)
    raise InputError(f"unknown method {name!r}; choose one of {', '.join(METHODS)}")


def _build(cls, options, defaults=None):
    import dataclasses

    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(options) - names)
    if unknown:
        raise InputError(f"method {cls.name!r} has no option(s) {unknown}; it takes {sorted(names)}")
    merged = dict(defaults or {})
    merged.update({k: v for k, v in options.items() if v is not None})
    return cls(**merged)


__all__ = ["Brent", "Sweep", "METHODS", "get"]
