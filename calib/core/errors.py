"""Errors a user can act on."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any


class InputError(ValueError):
    """Bad input: the message says what is wrong and how to fix it.

    The command line turns it into exit status 2 and one line on stderr.
    """


def check_choice(value: Any, choices: Iterable[Any], what: str) -> None:
    """Refuse ``value`` unless it is one of ``choices``: ``unknown <what> 'x'; choose one of a, b, c``."""
    choices = tuple(choices)
    try:
        known = value in choices
    except TypeError:                 # an unhashable value in a set of choices
        known = False
    if not known:
        shown = repr(value)
        shown = shown if len(shown) <= 80 else f"{shown[:77]}..."
        raise InputError(f"unknown {what} {shown}; choose one of {', '.join(map(str, choices))}")


class NotFound(InputError):
    """A name the registry does not hold (a capture, a token): HTTP 404, exit status 2 on the command line."""


class Forbidden(InputError):
    """A request the caller's token may not make (another token's job): HTTP 403."""


class Conflict(InputError):
    """A request that contradicts what the registry holds (the same bytes stored for another instrument): HTTP 409."""


class TooLarge(InputError):
    """An upload over the service's size limit: HTTP 413."""


class Overloaded(InputError):
    """A request the service cannot take now (a token's quota of queued jobs full): HTTP 429, with when to try
    again (``retry_after_s``)."""

    def __init__(self, message: str, *, retry_after_s: float = 30.0) -> None:
        super().__init__(message)
        self.retry_after_s = float(retry_after_s)


class NoSpace(InputError):
    """The service's disk is full: nothing was stored (HTTP 507)."""


class ServiceError(InputError):
    """The calibration service refused a request (``status``: its HTTP status, ``detail``: its message), or no
    server answered (``status`` ``None``): raised by :class:`calib.Client`; exit status 2 on the command line."""

    def __init__(self, message: str, *, status: int | None = None, detail: str | None = None) -> None:
        super().__init__(message)
        self.status, self.detail = status, detail


class JobFailed(ServiceError):
    """A service job that ended ``failed``: ``job`` is its record, ``detail`` its error."""

    def __init__(self, job: dict[str, Any]) -> None:
        super().__init__(f"job {job['id']} ({job['kind']}) failed: {job['error']}", detail=job["error"])
        self.job = job
