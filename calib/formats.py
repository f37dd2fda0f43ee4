"""Capture files: :func:`load_capture` and :func:`save_capture`, whose readers and writers all end in the same
:class:`~calib.capture.Capture` checks.

==========  ==================================================================================
suffix      layout
==========  ==================================================================================
``.npz``    keys ``reference``, ``measurement``, ``fs``, ``reference_delay_s`` (the default)
``.h5``     HDF5 (h5py, the ``[hdf5]`` extra): datasets ``reference``, ``measurement``; attributes
            ``fs``, ``reference_delay_s`` (and the scales) on the file or on the datasets
``.mat``    MATLAB, the same variable names: v5 (scipy.io) or v7.3 (HDF5, column-major: transposed)
``.csv``    two columns, reference then measurement; ``# fs = ...``, ``# reference_delay_s = ...``
            (and ``# metadata = {json}``) header lines, or the ``--fs``/``--reference-delay`` options
``.i16``    raw little-endian int16 counts, the two channels interleaved; ``fs``,
            ``reference_delay_s`` and the scales (units per count) in a sidecar ``.i16.json``
            or from the options
==========  ==================================================================================

Optional everywhere: ``reference_scale`` and ``measurement_scale`` (units per
count) and ``metadata`` (JSON). What a file lacks, the caller's options
supply; a file and an option that disagree are refused.
"""

from __future__ import annotations

import json
import os
import re
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from .capture import OPTIONAL_SCALARS, REQUIRED_KEYS as FIELDS, Capture
from .errors import InputError
from .fileio import atomic_path, write_json
from .progress import progress

SCALARS = ("fs", "reference_delay_s") + OPTIONAL_SCALARS
SUFFIXES = (".npz", ".h5", ".hdf5", ".mat", ".csv", ".txt", ".i16")


def load_capture(path: str | os.PathLike, *, fs: float | None = None, reference_delay_s: float | None = None,
                 reference_scale: float | None = None, measurement_scale: float | None = None) -> Capture:
    """Read and validate a capture file of any supported format.

    The options supply what a file lacks (a CSV without a header, raw int16
    counts without a sidecar); a file and an option that disagree are refused.
    Raises :class:`InputError` saying what is wrong.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such capture file")
    with progress(1, f"loading {path.name}") as bar:
        fields = read(path, fs=fs, reference_delay_s=reference_delay_s, reference_scale=reference_scale,
                      measurement_scale=measurement_scale)
        bar.update()
    try:
        return Capture(**fields)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def save_capture(capture: Capture, path: str | os.PathLike, **options) -> Path:
    """Write ``capture`` to ``path`` in the format its suffix names, atomically.

    ``options``: ``mat_version="7.3"`` for an HDF5-based MATLAB file.
    """
    path = Path(path)
    check_writable(path)
    with atomic_path(path) as tmp:
        write(tmp, path, capture, **options)
    return path


def read(path: Path, **options) -> dict[str, Any]:
    """The fields of a capture file, by suffix; ``options`` supply (not override) missing scalars."""
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise InputError(f"{path}: unsupported capture format {path.suffix!r}; use one of {', '.join(SUFFIXES)}")
    reader = {".npz": _read_npz, ".h5": _read_hdf5, ".hdf5": _read_hdf5, ".mat": _read_mat, ".csv": _read_csv,
              ".txt": _read_csv, ".i16": _read_raw}[suffix]
    try:
        fields = reader(path)
    except InputError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: not a readable {suffix} capture (truncated or not a capture: {exc})") from None
    return _merge(path, fields, options)


def check_writable(path: Path) -> None:
    if path.suffix.lower() not in SUFFIXES:
        raise InputError(f"{path}: cannot write format {path.suffix!r}; use one of {', '.join(SUFFIXES)}")


def write(target: Path, final: Path, capture, **options) -> None:
    """Write ``capture`` to ``target`` in the format of ``final``'s suffix (``target`` is a temporary
    that the caller renames to ``final``: the write is atomic)."""
    check_writable(final)
    writers = {".npz": _write_npz, ".h5": _write_hdf5, ".hdf5": _write_hdf5, ".mat": _write_mat, ".csv": _write_csv,
               ".txt": _write_csv, ".i16": _write_raw}
    writers[final.suffix.lower()](target, capture, final=final, **options)


def _merge(path, fields, options):
    for key, value in options.items():
        if value is None:
            continue
        if key in fields and fields[key] is not None:
            if not np.isclose(float(np.asarray(fields[key]).reshape(-1)[0]), float(value), rtol=1e-9, atol=0):
                raise InputError(f"{path}: the file gives {key} = {float(np.asarray(fields[key]).reshape(-1)[0])!r} "
                                 f"but the option says {value!r}; drop the option or fix the file")
        else:
            fields[key] = value
    missing = [k for k in FIELDS if fields.get(k) is None]
    if missing:
        hint = " (give --fs / --reference-delay)" if any(k in ("fs", "reference_delay_s") for k in missing) else ""
        raise InputError(f"{path}: missing key(s) {', '.join(missing)}; a capture holds {', '.join(FIELDS)}{hint}")
    return fields


# -- npz -----------------------------------------------------------------------------

def _read_npz(path):
    with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as npz:
        fields = {k: npz[k] for k in FIELDS + OPTIONAL_SCALARS if k in npz.files}
        if "metadata" in npz.files:
            fields["metadata"] = _metadata(str(npz["metadata"]), path)
    return fields


def _write_npz(path, capture, **_):
    arrays = {"reference": capture.reference, "measurement": capture.measurement, "fs": np.float64(capture.fs),
              "reference_delay_s": np.float64(capture.reference_delay_s),
              "metadata": np.array(json.dumps(capture.metadata, allow_nan=False))}
    arrays.update(_scales(capture))
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


# -- HDF5 ----------------------------------------------------------------------------

def _h5py():
    try:
        import h5py
    except ImportError:
        raise InputError("HDF5 and MATLAB v7.3 captures need h5py: pip install 'fmcw-calib[hdf5]'") from None
    return h5py


def _read_hdf5(path):
    h5py = _h5py()
    fields: dict[str, Any] = {}
    with h5py.File(path, "r") as f:
        for name in ("reference", "measurement"):
            if name in f:
                fields[name] = f[name][()]
        sources = [f.attrs] + [f[n].attrs for n in ("reference", "measurement") if n in f]
        for key in SCALARS:
            for attrs in sources:
                if key in attrs:
                    fields[key] = attrs[key]
                    break
        if "metadata" in f.attrs:
            raw = f.attrs["metadata"]
            fields["metadata"] = _metadata(raw.decode() if isinstance(raw, bytes) else str(raw), path)
    return fields


def _write_hdf5(path, capture, **_):
    h5py = _h5py()
    with h5py.File(path, "w") as f:
        f.create_dataset("reference", data=capture.reference)
        f.create_dataset("measurement", data=capture.measurement)
        f.attrs["fs"] = capture.fs
        f.attrs["reference_delay_s"] = capture.reference_delay_s
        for key, value in _scales(capture).items():
            f.attrs[key] = value
        f.attrs["metadata"] = json.dumps(capture.metadata, allow_nan=False)


# -- MATLAB --------------------------------------------------------------------------

MAT73_HEADER = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created by: fmcw-calib. HDF5 schema 1.00 ."


def _read_mat(path):
    import scipy.io

    try:
        data = scipy.io.loadmat(path, squeeze_me=True)
    except NotImplementedError:          # v7.3 files are HDF5
        return _read_mat73(path)
    except ValueError as exc:
        if "HDF" in str(exc) or "7.3" in str(exc):
            return _read_mat73(path)
        raise
    fields = {k: np.asarray(data[k]).reshape(-1) if k in ("reference", "measurement") else data[k]
              for k in FIELDS + OPTIONAL_SCALARS if k in data}
    if "metadata" in data:
        fields["metadata"] = _metadata(str(data["metadata"]), path)
    return fields


def _read_mat73(path):
    h5py = _h5py()
    fields: dict[str, Any] = {}
    with h5py.File(path, "r") as f:
        for key in FIELDS + OPTIONAL_SCALARS:
            if key in f:
                value = np.asarray(f[key][()]).T          # MATLAB is column-major: undo h5py's view
                fields[key] = value.reshape(-1) if key in ("reference", "measurement") else value.reshape(-1)[0]
        if "metadata" in f:
            chars = np.asarray(f["metadata"][()]).T.reshape(-1)
            fields["metadata"] = _metadata("".join(chr(c) for c in chars), path)
    return fields


def _write_mat(path, capture, *, mat_version: str = "5", final=None, **_):
    if str(mat_version) == "7.3":
        return _write_mat73(path, capture)
    if str(mat_version) != "5":
        raise InputError(f"MATLAB version {mat_version!r}: write 5 or 7.3")
    import scipy.io

    data = {"reference": capture.reference.reshape(-1, 1), "measurement": capture.measurement.reshape(-1, 1),
            "fs": capture.fs, "reference_delay_s": capture.reference_delay_s,
            "metadata": json.dumps(capture.metadata, allow_nan=False)}
    data.update(_scales(capture))
    scipy.io.savemat(path, data, do_compression=False)


def _write_mat73(path, capture):
    """An HDF5 file as MATLAB 7.3 writes it: 512-byte user block, column vectors stored transposed."""
    h5py = _h5py()
    with h5py.File(path, "w", userblock_size=512) as f:
        for key, value in (("reference", capture.reference), ("measurement", capture.measurement)):
            f.create_dataset(key, data=np.asarray(value).reshape(1, -1))          # an N x 1 MATLAB column
        for key, value in [("fs", capture.fs), ("reference_delay_s", capture.reference_delay_s),
                           *_scales(capture).items()]:
            f.create_dataset(key, data=np.array([[float(value)]]))
        text = json.dumps(capture.metadata, allow_nan=False)
        f.create_dataset("metadata", data=np.frombuffer(text.encode(), dtype=np.uint8).astype(np.uint16)
                         .reshape(-1, 1))
        for name in f:
            f[name].attrs["MATLAB_class"] = np.bytes_("char" if name == "metadata" else "double")
    with open(path, "r+b") as fh:
        fh.write(MAT73_HEADER.ljust(116) + b"\x00" * 8 + b"\x00\x02" + b"IM")


# -- CSV -----------------------------------------------------------------------------

HEADER = re.compile(r"#\s*([A-Za-z_]+)\s*[=:]\s*([-+0-9.eE]+)")


def _read_csv(path):
    fields: dict[str, Any] = {}
    comments = 0
    with open(path) as fh:
        first = ""
        for line in fh:
            if not line.startswith("#"):
                first = line
                break
            comments += 1
            if line.startswith("# metadata = "):
                fields["metadata"] = _metadata(line[len("# metadata = "):].strip(), path)
                continue
            match = HEADER.match(line.strip())
            if match and match.group(1) in SCALARS:
                fields[match.group(1)] = float(match.group(2))
    delimiter = "," if "," in first else None
    names = 1 if first and re.search(r"[A-DF-Za-df-z]", first) else 0     # a row of column names
    skip = comments + names                                                  # numpy counts comment lines too
    try:
        table = np.loadtxt(path, comments="#", delimiter=delimiter, skiprows=skip, ndmin=2)
    except ValueError as exc:
        raise InputError(f"{path}: not two numeric columns ({exc})") from None
    if table.shape[1] != 2:
        raise InputError(f"{path}: {table.shape[1]} columns; a CSV capture has two (reference, measurement)")
    fields["reference"], fields["measurement"] = table[:, 0].copy(), table[:, 1].copy()
    return fields


def _write_csv(path, capture, **_):
    lines = [f"# fs = {capture.fs!r}", f"# reference_delay_s = {capture.reference_delay_s!r}"]
    lines += [f"# {k} = {v!r}" for k, v in _scales(capture).items()]
    lines.append(f"# metadata = {json.dumps(capture.metadata, allow_nan=False)}")
    lines.append("reference,measurement")
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
        np.savetxt(fh, np.column_stack([capture.reference, capture.measurement]), delimiter=",", fmt="%.17g")


# -- raw int16 -----------------------------------------------------------------------

def _sidecar(path: Path) -> Path:
    return path.with_name(path.name + ".json")


def _read_raw(path):
    counts = np.fromfile(path, dtype="<i2")
    if counts.size % 2:
        raise InputError(f"{path}: an odd number of int16 values; raw captures interleave two channels")
    fields: dict[str, Any] = {"reference": counts[0::2], "measurement": counts[1::2]}
    side = _sidecar(path)
    if side.exists():
        try:
            info = json.loads(side.read_text())
        except json.JSONDecodeError:
            raise InputError(f"{side}: not valid JSON") from None
        fields.update({k: info[k] for k in SCALARS if k in info})
        if isinstance(info.get("metadata"), dict):
            fields["metadata"] = info["metadata"]
    return fields


def _write_raw(path, capture, *, final=None, **_):
    channels = []
    scales = {}
    for name in ("reference", "measurement"):
        x = getattr(capture, name)
        if x.dtype == np.int16:
            counts, scale = x, getattr(capture, f"{name}_scale")
        else:
            peak = float(np.max(np.abs(x))) or 1.0
            scale = peak / 32767 * getattr(capture, f"{name}_scale")
            counts = np.round(x / (peak / 32767)).astype("<i2")
        channels.append(counts.astype("<i2"))
        scales[f"{name}_scale"] = float(scale)
    interleaved = np.empty(2 * channels[0].size, dtype="<i2")
    interleaved[0::2], interleaved[1::2] = channels
    interleaved.tofile(path)
    side = {"fs": capture.fs, "reference_delay_s": capture.reference_delay_s, **scales, "layout": "int16 LE, "
            "interleaved reference/measurement", "metadata": capture.metadata}
    write_json(_sidecar(final or path), side)


# -- helpers -------------------------------------------------------------------------

def _scales(capture) -> dict[str, float]:
    return {k: float(getattr(capture, k)) for k in OPTIONAL_SCALARS if getattr(capture, k) != 1.0}


def _metadata(raw: str, path) -> dict:
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        raise InputError(f"{path}: its metadata is not valid JSON") from None
    if not isinstance(value, dict):
        raise InputError(f"{path}: its metadata must be a JSON object")
    return value
