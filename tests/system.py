"""Tests that need a program of the operating system (Debian's ``postgresql``, ``chromium``).

Where the program is absent such a test skips, with a reason that says what to install; with
``CALIB_REQUIRE_SYSTEM=1`` in the environment (``.ci/run`` sets it, after installing both) it fails instead, so
that CI cannot pass by skipping. ``CALIB_SKIP_POSTGRES=1`` and ``CALIB_SKIP_BROWSER=1`` skip those tests even
where the programs are there (and fail too under ``CALIB_REQUIRE_SYSTEM=1``).
"""

from __future__ import annotations

import os
from typing import NoReturn

import pytest

REQUIRE_VARIABLE = "CALIB_REQUIRE_SYSTEM"


def required() -> bool:
    """Whether a missing system program fails the tests that need it (CI) rather than skipping them."""
    return os.environ.get(REQUIRE_VARIABLE) == "1"


def unavailable(reason: str) -> NoReturn:
    """Skip the calling test for ``reason`` (a program absent, and how to install it), or fail it where
    :data:`REQUIRE_VARIABLE` is set."""
    if required():
        pytest.fail(f"{reason} ({REQUIRE_VARIABLE}=1: a test that needs a system program may not skip)",
                    pytrace=False)
    pytest.skip(reason)


def skipped_by(variable: str) -> None:
    """Skip (or, where :data:`REQUIRE_VARIABLE` is set, fail) the calling test if ``variable=1`` asks to."""
    if os.environ.get(variable) == "1":
        unavailable(f"{variable}=1 skips this test")
