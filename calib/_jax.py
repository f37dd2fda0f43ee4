"""JAX configuration the library needs, switched on where it is used, never at import."""

from __future__ import annotations

import contextlib
import dataclasses
import functools


@contextlib.contextmanager
def float64():
    """Run JAX code in float64 (``jax.enable_x64``); the global setting is restored on exit.

    The objective's phases reach ~1e6 rad: float32 would lose the coefficient entirely.
    """
    import jax

    with jax.enable_x64(True):
        yield


@functools.cache
def register_pytrees() -> None:
    """Make the problem dataclasses JAX pytrees (arrays and numbers as leaves, settings static).

    Jitted functions then take them as arguments, and compile once per shape
    and setting instead of once per closure. Done on first use of JAX.
    """
    import jax

    from .compensation import AirProblem
    from .likelihood import JointModel

    for cls in (AirProblem, JointModel):
        static = set(getattr(cls, "STATIC", ()))
        names = [f.name for f in dataclasses.fields(cls)]
        jax.tree_util.register_dataclass(cls, data_fields=[n for n in names if n not in static],
                                         meta_fields=[n for n in names if n in static])


def jit(fn, **options):
    """``jax.jit(fn)`` with the problem dataclasses registered as pytrees first (they may be its arguments)."""
    import jax

    register_pytrees()
    return jax.jit(fn, **options)
