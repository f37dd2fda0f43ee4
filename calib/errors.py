"""Errors a user can act on."""


class InputError(ValueError):
    """Bad input: the message says what is wrong and how to fix it.

    The command line turns it into exit status 2 and one line on stderr.
    """
