"""Progress on stderr (``tqdm``) for steps longer than about a second, and logs for ``--verbose``.

The library calls :func:`progress` around long steps (the reference's blocks,
the sweep's grid, MCMC steps, the strategies of ``compare``, captures of a
batch). ``tqdm.auto`` draws a widget in Jupyter and a text bar, with its ETA,
on a terminal; nothing is drawn when stderr is neither, when the step ends
within :data:`DELAY_S`, or after :func:`configure` was told ``quiet``. Stdout
is never touched, so ``--json`` output stays clean.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
from collections.abc import Callable, Iterable, Iterator, Sized
from typing import Any, TypeVar, cast

_T = TypeVar("_T")
_state = {"quiet": False, "verbose": False}
_local = threading.local()      # each thread its own listeners: a Dask worker runs several jobs in threads


def _listeners() -> list[Callable[[str, float], None]]:
    if not hasattr(_local, "listeners"):
        _local.listeners = []
    return cast("list[Callable[[str, float], None]]", _local.listeners)


@contextlib.contextmanager
def listening(listener: Callable[[str, float], None]) -> Iterator[None]:
    """Call ``listener(label, fraction)`` as every :func:`progress` step inside moves (its label, and the share of
    its steps done: 0 when it starts), drawn or not: a service's worker reports its job's stages with it. An
    exception the listener raises ends the step (a job cancelled). The listener hears this thread's steps only."""
    _listeners().append(listener)
    try:
        yield
    finally:
        _listeners().remove(listener)


class _Told:
    """A bar that also tells the listeners (:func:`listening`) how far its step is."""

    def __init__(self, bar: Any, label: str, total: int) -> None:
        self._bar, self._label, self._total, self._done = bar, label, total, 0

    def update(self, n: int = 1) -> None:
        self._bar.update(n)
        self._done += n
        for listener in list(_listeners()):
            listener(self._label, min(1.0, self._done / self._total))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bar, name)
def _delay(default: float = 1.0) -> float:
    try:
        value = float(os.environ.get("CALIB_PROGRESS_DELAY_S", default))
    except ValueError:
        return default
    return value if value >= 0 else default


DELAY_S = _delay()
"""A bar appears only once its step has taken this long (short steps stay silent); the environment variable
``CALIB_PROGRESS_DELAY_S`` sets it (0: every bar)."""


def configure(*, quiet: bool = False, verbose: bool = False) -> None:
    """Set what goes to stderr: no bars or notes with ``quiet``, the :func:`log` lines with ``verbose``."""
    _state["quiet"], _state["verbose"] = bool(quiet), bool(verbose) and not quiet


def enabled_notes() -> bool:
    """Whether short notes on stderr ("wrote X") are wanted: not with ``quiet``."""
    return not _state["quiet"]


def log(message: str) -> None:
    """A line on stderr with ``--verbose``."""
    if _state["verbose"]:
        print(message, file=sys.stderr, flush=True)


def _in_notebook() -> bool:
    shell = sys.modules.get("IPython")
    if shell is None or "ipykernel" not in sys.modules:
        return False
    ip = shell.get_ipython()
    return ip is not None and type(ip).__name__ == "ZMQInteractiveShell"


def enabled() -> bool:
    """Bars are drawn: not ``quiet``, and stderr a terminal or a Jupyter kernel's."""
    if _state["quiet"]:
        return False
    return bool(getattr(sys.stderr, "isatty", lambda: False)()) or _in_notebook()


def _screen() -> dict:
    """tqdm's own guess of the screen, but 100 x 24 where stderr is a terminal of no size (a bare
    pseudo-terminal reports 0 x 0, and tqdm then draws nothing)."""
    try:
        size = os.get_terminal_size(sys.stderr.fileno())
    except (OSError, ValueError, AttributeError):
        return {}
    return {"ncols": 100, "nrows": 24} if size.columns == 0 or size.lines == 0 else {}


@contextlib.contextmanager
def progress(total: int, label: str) -> Iterator[Any]:
    """``with progress(n, "label") as bar: ... bar.update()``: a bar with its ETA when :func:`enabled`."""
    from tqdm.auto import tqdm

    bar = tqdm(total=max(1, int(total)), desc=label, file=sys.stderr, disable=not enabled(), leave=False,
               delay=DELAY_S, **_screen())
    try:
        if _listeners():
            for listener in list(_listeners()):
                listener(label, 0.0)
            yield _Told(bar, label, max(1, int(total)))
        else:
            yield bar
    finally:
        bar.close()


def tracked(items: Iterable[_T], label: str, total: int | None = None) -> Iterator[_T]:
    """``items``, one bar step each (:func:`progress`)."""
    items = list(items) if total is None and not hasattr(items, "__len__") else items
    with progress(len(cast(Sized, items)) if total is None else total, label) as bar:
        for item in items:
            yield item
            bar.update()
