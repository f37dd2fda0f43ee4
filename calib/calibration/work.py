"""The work of one capture file on a worker, as ``calib batch`` and the service's jobs both run it.

A :class:`WorkSpec` says how to read the file and what to do with it: calibrate it with
:class:`calib.calibration.settings.Settings`, or measure it with a stored calibration. It is plain, picklable
data, built and checked where the work is asked for (the command line, :func:`calib.batch`, a service
request) and shipped with the path, not the arrays (the worker reads its own capture). :func:`run_one` and
:func:`run_joint` turn a spec into a row: the record ``calibrate --json`` (or ``measure --json``) prints, or
the one-line ``error`` of a capture that failed, never an exception.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, cast

from calib.core.errors import InputError
from calib.core.fileio import jsonable
from calib.io.layout import MAX_SAMPLES, Layout

from .settings import Settings

if TYPE_CHECKING:
    from calib.core.capture import Capture
    from calib.core.result import CalibrationResult
    from calib.pipeline.preparation import Prepared

    from .calfile import Calibration
    from .records import SweepsResult


@dataclass(frozen=True)
class WorkSpec:
    """How to read a capture file, and what to do with it.

    Attributes
    ----------
    layout : calib.io.layout.Layout
        Where the file keeps its channels and scalars (merged already with what a stored calibration kept).
    scalars : dict
        The scalars the file lacks: ``fs``, ``reference_delay_s``, the scales.
    settings : Settings, optional
        The calibration's (default: :meth:`Settings.build`'s defaults); not used when measuring.
    calibration : calib.calibration.calfile.Calibration, optional
        Measure with this stored calibration (no search) instead of calibrating.
    fiber_range_m, target_range_m : float, optional
        A measurement's range hints.
    keep_calibration : bool
        With a successful calibration, also the record ``calib calibrate --save`` writes
        (``calibration_record``), which later measurements apply.
    max_samples : int
        The longest channel a file may hold (``--max-samples``), refused from its headers before decoding.
    sha256 : str, optional
        The bytes the file must hold (a service's stored capture): checked before it is read (:meth:`verify`).
    """

    layout: Layout = field(default_factory=Layout)
    scalars: Mapping[str, float] = field(default_factory=dict)
    settings: Settings | None = None
    calibration: Calibration | None = None
    fiber_range_m: float | None = None
    target_range_m: float | None = None
    keep_calibration: bool = False
    max_samples: int = MAX_SAMPLES
    sha256: str | None = None

    def verify(self, path: str, digest: str) -> None:
        """Refuse a file whose sha256 ``digest`` is not the one :attr:`sha256` names (a stored capture's file
        changed on disk since it was stored)."""
        if self.sha256 is not None and digest != self.sha256:
            raise InputError(f"capture {self.sha256}: its stored file no longer holds the bytes of its sha256 (it "
                             f"hashes to {digest}: changed or damaged on disk); upload the genuine file again to "
                             "repair it")

    def load(self, path: str) -> Capture:
        """The capture at ``path``, read as this spec says (on a worker)."""
        from calib.io.formats import load_capture

        return load_capture(path, layout=self.layout, max_samples=self.max_samples,
                            **cast("Mapping[str, Any]", self.scalars))

    def calibration_settings(self) -> Settings:
        """The settings the capture is calibrated with."""
        return self.settings if self.settings is not None else Settings.build()


def run_one(path: str, spec: WorkSpec, digest: str | None = None) -> dict[str, Any]:
    """One capture's row (on a worker): calibrate, or measure with ``spec.calibration``; a failure is an
    ``error`` row with its one-line message, never an exception. ``digest``: the file's sha256, when the
    caller has it already (``--resume`` hashed every file)."""
    from .calfile import Calibration, sha256
    from .records import calibrate_record

    row: dict[str, Any] = {"file": path}
    with failure_in(row):
        row["sha256"] = digest or sha256(path)
        spec.verify(path, row["sha256"])
        capture = spec.load(path)
        if spec.calibration is not None:
            result: CalibrationResult | SweepsResult = spec.calibration.apply(capture, fiber_range_m=spec.fiber_range_m,
                                            target_range_m=spec.target_range_m)
        else:
            settings = spec.calibration_settings()
            result = calibrate_record(capture, settings=settings)
            if spec.keep_calibration and result.success:    # what 'calibrate --save' writes
                row["calibration_record"] = Calibration.made(result, capture, settings, source=path,
                                                             layout=spec.layout, scalars=spec.scalars).to_dict()
        row.update(result.to_dict())
    return jsonable(row)


def run_joint(paths: Sequence[str], specs: Sequence[WorkSpec], labels: Sequence[str]) -> dict[str, Any]:
    """One joint calibration (:func:`calib.calibration.joint.calibrate_joint`) of the captures ``paths``, each
    read as its spec says, with the first spec's settings, on one worker: its record (``labels`` name the
    captures in it), or an ``error`` row."""
    from .joint import calibrate_joint

    row: dict[str, Any] = {}
    with failure_in(row):
        from .calfile import sha256

        for path, spec in zip(paths, specs):
            if spec.sha256 is not None:
                spec.verify(path, sha256(path))
        captures = [spec.load(path) for path, spec in zip(paths, specs)]
        row.update(calibrate_joint(captures, labels=list(labels),
                                   settings=specs[0].calibration_settings()).to_dict())
    return jsonable(row)


def prepare_file(path: str, spec: WorkSpec) -> tuple[str, float, Prepared]:
    """On a worker: the capture file ``path`` read and prepared per ``spec``; its reference delay, to group the
    captures by instrument."""
    from calib.pipeline.preparation import prepare

    capture = spec.load(path)
    return path, capture.reference_delay_s, prepare(capture, spec.calibration_settings().prepare)


@contextlib.contextmanager
def failure_in(row: dict[str, Any]) -> Iterator[None]:
    """A failure inside becomes ``row``'s ``error`` (its one-line message) and ``error_kind``, never an
    exception: ``input`` for bad input, ``internal`` for a bug or a resource failure (the batch goes on)."""
    try:
        yield
    except InputError as exc:
        row.update(error=str(exc).splitlines()[0], error_kind="input")
    except Exception as exc:
        row.update(error=f"internal error: {type(exc).__name__}: {exc}", error_kind="internal")


__all__ = ["WorkSpec", "failure_in", "prepare_file", "run_joint", "run_one"]
