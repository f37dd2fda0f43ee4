"""The settings of a calibration, checked once: what every entry point (the command line, :func:`calib.calibrate`,
batches and the service) builds before any work starts.
"""

from __future__ import annotations

import math

from calib.core.errors import InputError


def check_bounds(bounds, order: int) -> tuple[tuple[float, float], ...]:
    """``bounds`` as ``order`` pairs of finite floats ``lo < hi``; :class:`InputError` saying what is wrong."""
    try:
        bounds = tuple((float(lo), float(hi)) for lo, hi in bounds)
    except (TypeError, ValueError):
        raise InputError("bounds must be pairs (lo, hi) of numbers, one per coefficient") from None
    if len(bounds) != order:
        raise InputError(f"{len(bounds)} pair(s) of bounds for {order} coefficient(s)")
    for lo, hi in bounds:
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise InputError(f"bounds ({lo:g}, {hi:g}) do not bracket anything: need finite lo < hi")
    return bounds
