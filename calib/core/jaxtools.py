"""JAX configuration the library needs, switched on where it is used, never at import.

* :func:`float64`: the objective's phases reach ~1e6 rad; float32 would lose
  the coefficient entirely.
* :func:`pytree`: a class decorator that makes a frozen dataclass a JAX
  pytree (arrays and numbers as leaves, the names in its ``STATIC`` as static
  settings), registered on first use of :func:`jit`, so importing the class
  does not import JAX.
* :func:`jit`: ``jax.jit`` after those registrations.
* :data:`Array`: the annotation of values that are numpy or JAX arrays.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable, Iterator
from typing import Any, TypeAlias

Array: TypeAlias = Any
"""A numpy array or a JAX array (a traced value under ``jit`` or ``grad``), or a number where one would do: what
the code written against an array namespace ``xp`` (``numpy`` or ``jax.numpy``) takes and returns. ``Any``, since
numpy's and JAX's arrays share no static type."""

_pending: list[type] = []


@contextlib.contextmanager
def float64() -> Iterator[None]:
    """Run JAX code in float64 (``jax.enable_x64``); the global setting is restored on exit."""
    import jax

    with jax.enable_x64(True):
        yield


def pytree(cls: type) -> type:
    """Class decorator: register the dataclass ``cls`` as a JAX pytree when JAX is first used here."""
    _pending.append(cls)
    return cls


def _register_pending() -> None:
    import jax

    while _pending:
        cls = _pending.pop()
        static = set(getattr(cls, "STATIC", ()))
        names = [f.name for f in dataclasses.fields(cls)]
        jax.tree_util.register_dataclass(cls, data_fields=[n for n in names if n not in static],
                                         meta_fields=[n for n in names if n in static])


def jit(fn: Callable[..., Any], **options: Any) -> Any:
    """``jax.jit(fn)`` with the problem dataclasses registered as pytrees first (they may be its arguments)."""
    import jax

    _register_pending()
    return jax.jit(fn, **options)
