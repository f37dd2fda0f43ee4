"""Errors a user can act on."""

from __future__ import annotations

from collections.abc import Iterable


class InputError(ValueError):
    """Bad input: the message says what is wrong and how to fix it.

    The command line turns it into exit status 2 and one line on stderr.
    """


def check_choice(value, choices: Iterable, what: str) -> None:
    """Refuse ``value`` unless it is one of ``choices``: ``unknown <what> 'x'; choose one of a, b, c``."""
    choices = tuple(choices)
    if value not in choices:
        raise InputError(f"unknown {what} {value!r}; choose one of {', '.join(map(str, choices))}")
