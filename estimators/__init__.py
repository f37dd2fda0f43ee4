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
import numbers
import typing

from calib.core.errors import InputError, check_choice

from .base import Bounds, Estimator
from .brent import Brent
from .emcee import Emcee
from .nlopt import NLopt
from .optimistix import Optimistix
from .sweep import GridSweep, dense_sweep

if typing.TYPE_CHECKING:
    from _typeshed import DataclassInstance

CLASSES: dict[str, type] = {cls.name: cls for cls in (GridSweep, Brent, NLopt, Optimistix, Emcee)}
METHODS = tuple(CLASSES)
"""Names of the strategies (``--method``)."""
NONE = "none"
"""An estimator option given as ``"none"`` is ``None``: no polish for a sweep's ``finish``, the default start
(the dense sweep) for emcee's ``start``."""


def get(name: str, **options: typing.Any) -> Estimator:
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
    settings: dict[str, typing.Any] = {}
    for key, value in options.items():
        if value is None:
            continue
        if fields[key].metadata.get("estimator") and isinstance(value, str) and value != fields[key].default:
            value = None if value == NONE else get(value)
        else:
            value = _typed(cls, name, key, value)
            _in_range(name, key, value, fields[key].metadata.get("range"))
        settings[key] = value
    try:
        return cls(**settings)
    except TypeError as exc:
        raise InputError(f"method {name!r}: {exc}") from None


def options_of(estimator: Estimator) -> dict[str, object]:
    """The settings of ``estimator`` that differ from its class's defaults, as :func:`get` takes them: an
    estimator-valued one (a sweep's ``finish``) by its method's name, ``"none"`` for ``None``."""
    default = type(estimator)()
    options: dict[str, object] = {}
    for f in dataclasses.fields(typing.cast("DataclassInstance", estimator)):   # every estimator is a dataclass
        value = getattr(estimator, f.name)
        if value == getattr(default, f.name):
            continue
        if f.metadata.get("estimator") and not isinstance(value, str):
            value = NONE if value is None else type(value).name
        options[f.name] = value
    return options


def _in_range(method: str, key: str, value: typing.Any, span: tuple[float, float] | None) -> None:
    """Refuse a numeric option outside the range its field declares (:func:`estimators.base.bounded`)."""
    if span is None or not isinstance(value, numbers.Real) or isinstance(value, bool):
        return
    low, high = span
    if not (low <= float(value) <= high):       # NaN fails too
        raise InputError(f"method {method!r}: option {key} must lie in {low:g} to {high:g}, got {value!r}")


SCALARS = {bool: (bool,), int: (numbers.Integral,), float: (numbers.Real,), str: (str,)}


def _typed(cls: type, method: str, key: str, value: typing.Any) -> typing.Any:
    """``value`` checked against the option's annotation when that is a plain type (or one or ``None``): an
    int where an int is, a number where a float is (as a float), a string, a flag; refused otherwise (a
    JSON request's ``"points": "many"``). Other annotations (estimators, tuples) the class checks itself."""
    hint = typing.get_type_hints(cls).get(key)
    kinds = [k for k in typing.get_args(hint) if k is not type(None)] if typing.get_args(hint) else [hint]
    if len(kinds) != 1 or kinds[0] not in SCALARS:
        return value
    kind = kinds[0]
    ok = isinstance(value, SCALARS[kind]) and (kind is bool or not isinstance(value, bool))
    if not ok:
        raise InputError(f"method {method!r}: option {key} takes {kind.__name__}, got {value!r}")
    return float(value) if kind is float else value


__all__ = ["Bounds", "Brent", "Emcee", "Estimator", "GridSweep", "METHODS", "NLopt", "Optimistix", "dense_sweep",
           "get", "options_of"]
