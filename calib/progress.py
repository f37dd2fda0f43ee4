"""Progress on stderr: a bar that shows only on a terminal, and logs for ``--verbose``.

The library calls :func:`progress` around long steps (the reference's blocks,
MCMC steps, batches of captures). Nothing is written when stderr is not a
terminal or when :func:`configure` was told ``quiet``; stdout is never
touched, so ``--json`` output stays clean.
"""

from __future__ import annotations

import contextlib
import sys
import time

_state = {"quiet": False, "verbose": False}


def configure(*, quiet: bool = False, verbose: bool = False) -> None:
    _state["quiet"], _state["verbose"] = bool(quiet), bool(verbose) and not quiet


def enabled_notes() -> bool:
    """Whether short notes on stderr ("wrote X") are wanted: not with ``quiet``."""
    return not _state["quiet"]


def log(message: str) -> None:
    """A line on stderr with ``--verbose``."""
    if _state["verbose"]:
        print(message, file=sys.stderr, flush=True)


class _Bar:
    def __init__(self, total: int, label: str, stream):
        self.total, self.label, self.stream = max(1, int(total)), label, stream
        self.done = 0
        self.start = self.last = time.perf_counter()
        self._draw(self.start)

    def update(self, n: int = 1) -> None:
        self.done += n
        now = time.perf_counter()
        if now - self.last < 0.1 and self.done < self.total:
            return
        self.last = now
        self._draw(now)

    def _draw(self, now: float) -> None:
        fraction = min(1.0, self.done / self.total)
        width = 30
        filled = int(round(width * fraction))
        self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] {100 * fraction:3.0f}% "
                          f"{now - self.start:5.1f} s")
        self.stream.flush()

    def close(self) -> None:
        if self.stream is not None:
            self.stream.write("\r\033[K")   # the bar disappears when the step is done
            self.stream.flush()


class _Silent:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def enabled() -> bool:
    return not _state["quiet"] and hasattr(sys.stderr, "isatty") and sys.stderr.isatty()


@contextlib.contextmanager
def progress(total: int, label: str):
    """``with progress(n, "label") as bar: ... bar.update()``: a bar on a terminal, nothing otherwise."""
    bar = _Bar(total, label, sys.stderr) if enabled() else _Silent()
    try:
        yield bar
    finally:
        bar.close()
