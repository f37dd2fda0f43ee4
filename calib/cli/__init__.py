"""The command line, ``calib``: the parser, the commands (each a call into the library) and the text they print."""

from .main import main

__all__ = ["main"]
