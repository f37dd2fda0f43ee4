"""The installed version of fmcw-calib, read from the package metadata when first asked for."""

from __future__ import annotations

import functools


@functools.cache
def installed_version() -> str:
    """The version of the installed distribution ``fmcw-calib`` (``0+unknown`` when run from a source tree)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fmcw-calib")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "0+unknown"
