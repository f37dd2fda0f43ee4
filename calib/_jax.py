"""JAX configuration the library needs, switched on where it is used, never at import."""

from __future__ import annotations

import contextlib


@contextlib.contextmanager
def float64():
    """Run JAX code in float64 (``jax.enable_x64``); the global setting is restored on exit.

    The objective's phases reach ~1e6 rad: float32 would lose the coefficient entirely.
    """
    import jax

    with jax.enable_x64(True):
        yield
