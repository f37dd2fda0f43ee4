"""Captures: the two DAQ channels and the metadata every later stage reads.

The file format is ``.npz`` with

* ``reference``: the reference-interferometer beat, 1-D, any real dtype;
* ``measurement``: the measurement-interferometer beat, 1-D, same length;
* ``fs``: DAQ sampling rate (Hz), a positive scalar;
* ``reference_delay_s``: ``tau_ref``, group delay of the reference
  interferometer at the sweep start (s), a positive scalar;
* ``reference_scale``, ``measurement_scale`` (optional): physical units per
  count, for raw integer DAQ data (default 1); results do not depend on them
  but for the amplitudes they report;
* ``metadata`` (optional): a JSON string (the simulator stores the scene's truth).

Other keys are ignored. :func:`load_capture` checks all of it and says which
key is wrong and how; nothing downstream depends on who wrote the file.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError

REQUIRED_KEYS = ("reference", "measurement", "fs", "reference_delay_s")
OPTIONAL_SCALARS = ("reference_scale", "measurement_scale")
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
    """

    reference: np.ndarray
    measurement: np.ndarray
    fs: float
    reference_delay_s: float
    metadata: dict[str, Any] = field(default_factory=dict)
    reference_scale: float = 1.0
    measurement_scale: float = 1.0

    def __post_init__(self):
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
        for name in ("reference_scale", "measurement_scale"):
            object.__setattr__(self, name, _positive_scalar(getattr(self, name), name, "units per count"))

    @property
    def n_samples(self) -> int:
        return int(self.reference.size)

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.fs

    @property
    def nbytes(self) -> int:
        return int(self.reference.nbytes + self.measurement.nbytes)


def save_capture(capture: Capture, path: str | os.PathLike) -> Path:
    """Write ``capture`` to ``path`` (``.npz``), atomically: the old file or the new, never half."""
    path = Path(path)
    if path.suffix != ".npz":
        raise InputError(f"{path}: captures are written as .npz (got suffix {path.suffix!r})")
    arrays = {
        "reference": capture.reference,
        "measurement": capture.measurement,
        "fs": np.float64(capture.fs),
        "reference_delay_s": np.float64(capture.reference_delay_s),
        "metadata": np.array(json.dumps(capture.metadata, allow_nan=False)),
    }
    for name in ("reference_scale", "measurement_scale"):
        if getattr(capture, name) != 1.0:
            arrays[name] = np.float64(getattr(capture, name))
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
    return path


def load_capture(path: str | os.PathLike) -> Capture:
    """Read and validate a capture file; raise :class:`InputError` saying what is wrong."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such capture file")
    if path.suffix != ".npz":
        raise InputError(f"{path}: unsupported capture format {path.suffix!r}; write an .npz with keys "
                         f"{', '.join(REQUIRED_KEYS)}")
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as npz:
            missing = [k for k in REQUIRED_KEYS if k not in npz.files]
            if missing:
                raise InputError(f"{path}: missing key(s) {', '.join(missing)}; a capture holds "
                                 f"{', '.join(REQUIRED_KEYS)} (see calib.capture)")
            data = {k: npz[k] for k in REQUIRED_KEYS}
            data.update({k: npz[k] for k in OPTIONAL_SCALARS if k in npz.files})
            metadata = _metadata(npz["metadata"], path) if "metadata" in npz.files else {}
    except InputError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
        raise InputError(f"{path}: not a readable .npz capture (truncated or not a capture: {exc})") from None
    try:
        return Capture(**data, metadata=metadata)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def write_json(path: str | os.PathLike, record) -> Path:
    """Write ``record`` as JSON (numpy scalars cast, no NaN) atomically: the old file or the new, never half."""
    from .result import jsonable

    path = Path(path)
    text = json.dumps(jsonable(record), indent=1, allow_nan=False)
    with atomic_path(path) as tmp:
        tmp.write_text(text + "\n")
    return path


class atomic_path:
    """Context manager yielding a temporary path that replaces ``path`` on success."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def __enter__(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part", dir=self.path.parent)
        os.close(fd)
        self.tmp = Path(tmp)
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)
        return False


def _channel(x, name: str) -> np.ndarray:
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


def _positive_scalar(x, name: str, what: str) -> float:
    arr = np.asarray(x)
    if arr.size != 1 or arr.dtype.kind not in "iuf":
        raise InputError(f"key {name!r} must be one number ({what}); got {arr.dtype} of shape {arr.shape}")
    value = float(arr.reshape(()))
    if not np.isfinite(value) or value <= 0:
        raise InputError(f"key {name!r} must be positive and finite ({what}); got {value}")
    return value


def _metadata(raw, path) -> dict:
    try:
        value = json.loads(str(raw))
    except json.JSONDecodeError:
        raise InputError(f"{path}: key 'metadata' is not valid JSON") from None
    if not isinstance(value, dict):
        raise InputError(f"{path}: key 'metadata' must hold a JSON object")
    return value
