"""Captures: the two DAQ channels and the metadata every later stage reads.

A capture holds (the key schema of every file format, :mod:`calib.io.formats`):

* ``reference``: the reference-interferometer beat, 1-D, any real dtype;
* ``measurement``: the measurement-interferometer beat, 1-D, same length;
* ``fs``: DAQ sampling rate (Hz), a positive scalar;
* ``reference_delay_s``: ``tau_ref``, group delay of the reference
  interferometer at the sweep start (s), a positive scalar;
* ``reference_scale``, ``measurement_scale`` (optional): physical units per
  count, for raw integer DAQ data (default 1); results do not depend on them
  but for the amplitudes they report;
* ``wavelength_m`` (optional): the laser's wavelength at the sweep's start (m): what turns a Doppler shift
  into a velocity (:func:`calib.calibration.records.motion_fit`); a physical input, as ``--wavelength`` is;
* ``metadata`` (optional): a JSON string (the simulator stores the scene's truth).

Other keys are ignored. :class:`Capture` checks all of it and says which key
is wrong and how; nothing downstream depends on who wrote the file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputError

REQUIRED_KEYS = ("reference", "measurement", "fs", "reference_delay_s")
OPTIONAL_SCALARS = ("reference_scale", "measurement_scale")
OPTIONAL_QUANTITIES = ("wavelength_m",)
"""Optional physical scalars without a default (``None``: not known)."""
WAVELENGTH_RANGE_M = (2e-7, 2e-5)
"""What a laser's wavelength may be (m): a number outside is a unit mistaken (nm given as m)."""
MIN_SAMPLES = 1024


@dataclass(frozen=True, eq=False)
class Capture:
    """Two synchronously sampled channels and what is needed to read them.

    Parameters
    ----------
    reference, measurement : numpy.ndarray
        1-D real samples of equal length (detector or ADC units).
    fs : float
        Sampling rate (Hz).
    reference_delay_s : float
        ``tau_ref`` (s): group-delay difference of the reference at ``nu0``.
    metadata : dict
        Free-form JSON-serialisable information (source, truth, ...).
    reference_scale, measurement_scale : float
        Physical units per count of each channel (raw integer DAQ data).
    wavelength_m : float, optional
        The laser's wavelength at the sweep's start (m), where the file gives it.
    """

    reference: np.ndarray
    measurement: np.ndarray
    fs: float
    reference_delay_s: float
    metadata: dict[str, Any] = field(default_factory=dict)
    reference_scale: float = 1.0
    measurement_scale: float = 1.0
    wavelength_m: float | None = None

    def __post_init__(self) -> None:
        ref = _channel(self.reference, "reference")
        meas = _channel(self.measurement, "measurement")
        if ref.size != meas.size:
            raise InputError(
                f"reference has {ref.size} samples but measurement has {meas.size}: "
                "the two channels must be sampled together (same length)")
        object.__setattr__(self, "reference", ref)
        object.__setattr__(self, "measurement", meas)
        object.__setattr__(self, "fs", _positive_scalar(self.fs, "fs", "sampling rate in Hz"))
        object.__setattr__(self, "reference_delay_s", _positive_scalar(
            self.reference_delay_s, "reference_delay_s", "reference group delay tau_ref in s"))
        for name in OPTIONAL_SCALARS:
            object.__setattr__(self, name, _positive_scalar(getattr(self, name), name, "units per count"))
        if self.wavelength_m is not None:
            object.__setattr__(self, "wavelength_m", wavelength(self.wavelength_m, "key 'wavelength_m'"))

    def _rows(self) -> list[tuple[str, str]]:
        rows = [("samples", f"{self.n_samples:,} a channel ({self.n_samples / self.fs:.6g} s)"),
                ("fs", f"{self.fs:.9g} Hz"), ("reference_delay_s", f"{self.reference_delay_s:.9g} s"),
                ("reference", f"<array {self.reference.dtype} ({self.n_samples},)>"),
                ("measurement", f"<array {self.measurement.dtype} ({self.n_samples},)>")]
        rows += [(name, f"{getattr(self, name):.6g}") for name in OPTIONAL_SCALARS if getattr(self, name) != 1.0]
        if self.wavelength_m is not None:
            rows.append(("wavelength_m", f"{self.wavelength_m:.9g} m"))
        if self.metadata:
            keys = list(self.metadata)
            rows.append(("metadata", "{" + ", ".join(keys[:6]) + (f", ... ({len(keys)} keys)" if len(keys) > 6
                                                                   else "") + "}"))
        return rows

    def __repr__(self) -> str:
        return "Capture(" + ", ".join(f"{name}={text}" for name, text in self._rows()) + ")"

    def _repr_html_(self) -> str:
        from .result import html_table

        return html_table(self._rows(), "Capture")

    @property
    def n_samples(self) -> int:
        """Samples per channel."""
        return int(self.reference.size)

    @property
    def nbytes(self) -> int:
        """Bytes of both channels' samples."""
        return int(self.reference.nbytes + self.measurement.nbytes)


def _channel(x: Any, name: str) -> np.ndarray:
    arr = np.asarray(x)
    if arr.dtype.kind not in "iuf":
        raise InputError(f"key {name!r} has dtype {arr.dtype}; need real numeric samples (int or float)")
    if arr.ndim != 1:
        raise InputError(f"key {name!r} has shape {arr.shape}; need a 1-D array of samples")
    if arr.size < MIN_SAMPLES:
        raise InputError(f"key {name!r} has {arr.size} samples; need at least {MIN_SAMPLES}")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        bad = int(np.flatnonzero(~np.isfinite(arr))[0])
        raise InputError(f"key {name!r} holds NaN or inf (first at sample {bad}); clean or crop the capture")
    return arr


def _positive_scalar(x: Any, name: str, what: str) -> float:
    arr = np.asarray(x)
    if arr.size != 1 or arr.dtype.kind not in "iuf":
        raise InputError(f"key {name!r} must be one number ({what}); got {arr.dtype} of shape {arr.shape}")
    value = float(arr.reshape(()))
    if not np.isfinite(value) or value <= 0:
        raise InputError(f"key {name!r} must be positive and finite ({what}); got {value}")
    return value


def wavelength(value: Any, what: str = "--wavelength") -> float:
    """A laser's wavelength in metres, checked (:data:`WAVELENGTH_RANGE_M`); ``what`` names where it came from."""
    try:
        value = float(np.asarray(value).reshape(()))
    except (TypeError, ValueError):
        raise InputError(f"{what} takes metres (1.55e-6 for 1550 nm), not {value!r}") from None
    lo, hi = WAVELENGTH_RANGE_M
    if not lo <= value <= hi:
        raise InputError(f"{what} {value:g} m is no laser's: give metres (1.55e-6 for 1550 nm)")
    return value
