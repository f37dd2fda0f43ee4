"""Lab workflows on the library: every strategy on one capture, and many captures with one calibration.

The command line (``compare``, ``measure``, ``repeat``, ``report``) calls
these, and a service would call the same; they print nothing. Captures are loaded one at a time by a
``load(path)`` the caller passes (with its format options), so only one is in memory at once.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any, NamedTuple

import numpy as np

from calib.core.capture import Capture
from calib.core.progress import progress, tracked
from calib.core.result import CalibrationResult
from calib.pipeline.preparation import Prepared

from .calfile import Calibration
from .order import choose_order
from .single import calibrate_prepared

CapturePath = str | os.PathLike[str]
"""A capture file's path, as ``load(path)`` takes it."""
Strategy = tuple[str, str, dict[str, Any]]
"""``(label, method, options)``: a strategy ``compare`` runs."""

STRATEGIES: tuple[Strategy, ...] = (  # (label, method, options): the strategies `compare` runs, one coefficient
    ("sweep (paper, 5 points)", "sweep", {"points": 5, "finish": "none"}),
    ("sweep (5 points) + brent", "sweep", {"points": 5}),
    ("sweep (dense) + brent", "sweep", {}),
    ("brent", "brent", {}),
    ("nlopt LN_SBPLX", "nlopt", {"algorithm": "LN_SBPLX"}),
    ("nlopt LN_COBYLA", "nlopt", {"algorithm": "LN_COBYLA"}),
    ("nlopt LN_NELDERMEAD", "nlopt", {"algorithm": "LN_NELDERMEAD"}),
    ("nlopt GN_DIRECT_L", "nlopt", {"algorithm": "GN_DIRECT_L"}),
    ("optimistix BFGS", "optimistix", {"solver": "bfgs"}),
    ("emcee", "emcee", {}),
)
STRATEGIES_FWHM: tuple[Strategy, ...] = (  # the second criterion: the peak's FWHM, one coefficient
    ("sweep (dense) + brent, FWHM", "sweep", {}),
    ("brent, FWHM", "brent", {}),
)
STRATEGIES_ORDER2: tuple[Strategy, ...] = (  # two coefficients
    ("sweep (dense) + nlopt BOBYQA", "sweep", {}),
    ("nlopt LN_BOBYQA", "nlopt", {"algorithm": "LN_BOBYQA"}),
    ("nlopt LN_SBPLX", "nlopt", {"algorithm": "LN_SBPLX"}),
    ("optimistix BFGS", "optimistix", {"solver": "bfgs"}),
    ("emcee", "emcee", {}),
)


class Compared(NamedTuple):
    """One strategy's result on a shared preparation; ``result.elapsed_s`` is its search time alone."""

    label: str
    result: CalibrationResult


def compare(prepared: Prepared, *, order: int | None = None, bounds: Sequence[tuple[float, float]] | None = None,
            steps: int | None = None, fwhm: bool = True, fiber: str | None = None) -> Iterator[Compared]:
    """Run every strategy (:data:`STRATEGIES`, or :data:`STRATEGIES_ORDER2`) on one prepared capture, in turn.

    ``order=None``: from the data, one test for all (:func:`calib.calibration.order.choose_order`; ``fiber``:
    the reference fibre's name, its priors in the test). ``steps`` sets emcee's chain length. With one
    coefficient and ``fwhm``, the :data:`STRATEGIES_FWHM` follow (the FWHM criterion, with its replicate
    uncertainty). A generator: each result comes as soon as its search ends.
    """
    test = choose_order(prepared, bounds, fiber=fiber) if order is None else None
    chosen = test.order if test is not None else order
    runs = [(label, method, options, "amplitude")
            for label, method, options in (STRATEGIES if chosen == 1 else STRATEGIES_ORDER2)]
    if chosen == 1 and fwhm:
        runs += [(label, method, options, "fwhm") for label, method, options in STRATEGIES_FWHM]
    for label, method, options, criterion in tracked(runs, "compare"):
        if method == "emcee" and steps is not None:
            options = dict(options, steps=steps)
        start = time.perf_counter()
        result = calibrate_prepared(prepared, method, bounds=bounds, order=order, order_test=test,
                                    criterion=criterion, fiber=fiber, **options)
        yield Compared(label, result.replace(elapsed_s=time.perf_counter() - start))


def apply_to_files(calibration: Calibration, paths: Sequence[CapturePath], *, load: Callable[[CapturePath], Capture],
                   first: Capture | None = None, first_prepared: Prepared | None = None, label: str = "measure",
                   **hints: Any) -> Iterator[tuple[CapturePath, CalibrationResult]]:
    """Measure each capture file with ``calibration`` (no search), loading one at a time.

    ``first``, when given, is the capture of ``paths[0]``, already loaded
    (``first_prepared``: and prepared); ``hints`` are
    :meth:`Calibration.apply`'s range hints.
    """
    with progress(len(paths), label) as bar:
        for i, path in enumerate(paths):
            capture = first if i == 0 and first is not None else load(path)
            yield path, calibration.apply(capture, prepared=first_prepared if i == 0 else None, **hints)
            bar.update()


def repeat_rows(calibration: Calibration, paths: Sequence[CapturePath], *, load: Callable[[CapturePath], Capture],
                first: Capture | None = None, first_prepared: Prepared | None = None,
                **hints: float | None) -> list[dict]:
    """A repeatability run: each capture's distance before and after compensation with ``calibration``."""
    return [{"capture": str(path), "uncompensated_distance_m": result.uncompensated_distance_m,
             "distance_m": result.distance_m, "distance_std_m": result.distance_std_m}
            for path, result in apply_to_files(calibration, paths, load=load, first=first,
                                               first_prepared=first_prepared, label="repeat", **hints)]


def repeat_summary(rows: Iterable[dict], *, coefficient: float, calibrated_on: str) -> dict:
    """Mean and standard deviation (``ddof=1`` from two captures on) of the distances before and after."""
    rows = list(rows)
    before = np.array([r["uncompensated_distance_m"] for r in rows])
    after = np.array([r["distance_m"] for r in rows])
    ddof = 1 if len(rows) > 1 else 0
    return {"captures": len(rows), "coefficient": coefficient,
            "before": {"mean_m": before.mean(), "std_m": before.std(ddof=ddof)},
            "after": {"mean_m": after.mean(), "std_m": after.std(ddof=ddof)},
            "calibrated_on": calibrated_on}
