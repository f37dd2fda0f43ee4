"""Capture files: :func:`load_capture` and :func:`save_capture`, whose readers and writers all end in the same
:class:`~calib.core.capture.Capture` checks.

The layouts by suffix (the defaults; :class:`calib.io.layout.Layout` maps any other):

* ``.npz``: keys ``reference``, ``measurement``, ``fs``, ``reference_delay_s``.
* ``.h5``: HDF5 (h5py, the ``[hdf5]`` extra): datasets ``reference``, ``measurement`` (at any depth);
  ``fs``, ``reference_delay_s`` (and the scales) as attributes on the file, on a group above the
  datasets or on the datasets, or as one-element datasets.
* ``.mat``: MATLAB, the same variable names (struct fields as ``data.aux``): v5 (scipy.io) or v7.3
  (HDF5, column-major: transposed).
* ``.csv``: two columns, reference then measurement (``--columns`` picks two of more, by header name
  or 0-based index; any delimiter); ``# fs = ...``, ``# reference_delay_s = ...`` (and
  ``# metadata = {json}``) header lines, or the ``--fs``/``--reference-delay`` options.
* ``.i16``: raw little-endian int16 counts, the two channels interleaved; ``fs``,
  ``reference_delay_s`` and the scales (units per count) in a sidecar ``.i16.json`` or from the
  options. Any other raw binary: ``--format raw --dtype ... --channels N --offset BYTES
  --byteorder little|big``.

Optional everywhere: ``reference_scale`` and ``measurement_scale`` (units per
count), ``wavelength_m`` (the laser's, m) and ``metadata`` (JSON). What a file lacks, the caller's options
supply; a file and an option that disagree are refused. A key that is missing
or ambiguous is refused with the list of what the file holds.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import zipfile
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any, cast

import numpy as np

from calib.core.capture import OPTIONAL_QUANTITIES, OPTIONAL_SCALARS, Capture
from calib.core.capture import REQUIRED_KEYS as FIELDS
from calib.core.errors import InputError, TooLarge
from calib.core.fileio import atomic_path, write_json
from calib.core.progress import progress

from .layout import MAX_SAMPLES, Contents, Entry, Layout, check_limit, check_samples, describe, number, resolve

_Reader = Callable[[], np.ndarray]   # what reads a dataset's values (calib.io.layout.Entry.read)

SCALARS = ("fs", "reference_delay_s") + OPTIONAL_SCALARS + OPTIONAL_QUANTITIES
SUFFIXES = (".npz", ".h5", ".hdf5", ".mat", ".csv", ".txt", ".i16")
FORMAT_OF_SUFFIX = {".npz": "npz", ".h5": "hdf5", ".hdf5": "hdf5", ".mat": "mat", ".csv": "csv", ".txt": "csv",
                    ".i16": "raw"}


def load_capture(path: str | os.PathLike, *, layout: Layout | None = None, fs: float | None = None,
                 reference_delay_s: float | None = None, reference_scale: float | None = None,
                 measurement_scale: float | None = None, origins: dict | None = None,
                 max_samples: int = MAX_SAMPLES) -> Capture:
    """Read and validate a capture file of any supported format.

    ``layout`` says where the channels and scalars are (default: the names
    of the table above). The options supply what a file lacks (a CSV without
    a header, raw counts without a sidecar); a file and an option that
    disagree are refused. A channel of more than ``max_samples`` samples is refused from the file's own
    headers (shapes, sizes) before any sample is decoded (:func:`check_samples`). Raises :class:`InputError`
    saying what is wrong.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such capture file")
    with progress(1, f"loading {path.name}") as bar:
        fields, _ = read(path, layout, fs=fs, reference_delay_s=reference_delay_s, reference_scale=reference_scale,
                         measurement_scale=measurement_scale, origins=origins, max_samples=max_samples)
        bar.update()
    try:
        return Capture(**fields)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def inspect_capture(path: str | os.PathLike, layout: Layout | None = None, **options: Any) -> tuple[str, bool]:
    """What ``path`` holds (datasets, shapes, dtypes, attributes) and what the tool reads from it with
    ``layout`` and ``options``, or why it cannot (``calib inspect``); and whether it can."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such capture file")
    layout = layout or Layout()
    kind = format_of(path, layout)
    lines = [f"{path}: {path.stat().st_size:,} bytes, read as {kind}"]
    try:
        if kind in CONTAINERS:
            with CONTAINERS[kind](path, check_limit(options.get("max_samples", MAX_SAMPLES))) as (contents, _):
                lines.append(contents.listing())
        fields, sources = read(path, layout, **options)
        capture = Capture(**fields)
    except InputError as exc:
        lines.append(f"cannot read a capture: {exc}")
        return "\n".join(lines), False
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, TypeError) as exc:
        lines.append(f"cannot read a capture: not a readable {kind} file ({exc})")
        return "\n".join(lines), False
    lines.append(f"reads {capture.n_samples:,} samples a channel ({capture.reference.dtype}, "
                 f"{capture.measurement.dtype}): {describe(sources)}")
    lines.append(f"fs = {capture.fs!r} Hz, reference_delay_s = {capture.reference_delay_s!r} s")
    if not layout.is_default():
        lines.append(f"mapping: {json.dumps(layout.record())}")
    return "\n".join(lines), True


def save_capture(capture: Capture, path: str | os.PathLike, **options: Any) -> Path:
    """Write ``capture`` to ``path`` in the format its suffix names, atomically.

    ``options``: ``mat_version="7.3"`` for an HDF5-based MATLAB file.
    """
    path = Path(path)
    check_writable(path)
    with atomic_path(path) as tmp:
        after = write(tmp, path, capture, **options)
    if after is not None:          # a sidecar, written once the data it describes is in place
        after()
    return path


def format_of(path: Path, layout: Layout) -> str:
    """The format ``layout`` names, or the one of ``path``'s suffix."""
    if layout.format is not None:
        return layout.format
    kind = FORMAT_OF_SUFFIX.get(path.suffix.lower())
    if kind is None:
        raise InputError(f"{path}: unsupported capture format {path.suffix!r}; use one of {', '.join(SUFFIXES)}, "
                         "or --format raw --dtype TYPE --channels N for raw binary of any suffix")
    return kind


def read(path: Path, layout: Layout | None = None, *, origins: dict | None = None, max_samples: int = MAX_SAMPLES,
         **options: Any) -> tuple[dict[str, Any], dict[str, str]]:
    """The fields of a capture file and where each came from; ``options`` supply (not override) missing scalars
    (``origins``: where an option came from, for the message when it disagrees with the file); a channel over
    ``max_samples`` refused before it is decoded."""
    layout = layout or Layout()
    kind = format_of(path, layout)
    max_samples = check_limit(max_samples)
    holds = ""
    try:
        if kind in CONTAINERS:
            with CONTAINERS[kind](path, max_samples) as (contents, metadata):
                fields, sources = resolve(contents, layout, max_samples)
                holds = f"; {contents.listing()}"
                if metadata is not None:
                    fields["metadata"] = _metadata(metadata, path)
        elif kind == "csv":
            fields, sources = _read_csv(path, layout, max_samples)
        else:
            fields, sources = _read_raw(path, layout, max_samples)
    except InputError as exc:
        message = str(exc)
        kind_of = TooLarge if isinstance(exc, TooLarge) else InputError
        raise kind_of(message if message.startswith(str(path)) else f"{path}: {message}") from None
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, TypeError, zlib.error) as exc:
        raise InputError(f"{path}: not a readable {kind} capture (truncated or not a capture: {exc})") from None
    return _merge(path, fields, options, sources, holds, origins)


def check_writable(path: Path) -> None:
    """Refuse a path whose suffix names no format this module writes."""
    if path.suffix.lower() not in SUFFIXES:
        raise InputError(f"{path}: cannot write format {path.suffix!r}; use one of {', '.join(SUFFIXES)}")


def write(target: Path, final: Path, capture: Capture, **options: Any) -> Callable[[], Path] | None:
    """Write ``capture`` to ``target`` in the format of ``final``'s suffix (``target`` is a temporary
    that the caller renames to ``final``: the write is atomic). Returns what to write once ``final`` is in
    place (the raw format's sidecar), or ``None``."""
    check_writable(final)
    writers: dict[str, Callable[..., Callable[[], Path] | None]] = {
        ".npz": _write_npz, ".h5": _write_hdf5, ".hdf5": _write_hdf5, ".mat": _write_mat, ".csv": _write_csv,
        ".txt": _write_csv, ".i16": _write_raw}
    return writers[final.suffix.lower()](target, capture, final=final, **options)


def _merge(path: Path, fields: dict[str, Any], options: dict[str, Any], sources: dict[str, str], holds: str = "",
           origins: dict[str, str] | None = None) -> tuple[dict[str, Any], dict[str, str]]:
    origins = origins or {}
    for key, value in options.items():
        if value is None:
            continue
        if key in fields and fields[key] is not None:
            given = number(fields[key], f"{key} ({sources.get(key, 'the file')})")
            if not np.isclose(given, float(value), rtol=1e-9, atol=0):
                origin = origins.get(key, "the option")
                raise InputError(f"{path}: the file gives {key} = {given!r} ({sources.get(key, 'the file')}) but "
                                 f"{origin} says {value!r}; drop {origin} or fix the file")
        else:
            fields[key] = value
            sources[key] = "option"
    missing = [k for k in FIELDS if fields.get(k) is None]
    if missing:
        hint = (" (give --fs / --reference-delay, or --fs-key / --reference-delay-key for a name the file uses)"
                if any(k in ("fs", "reference_delay_s") for k in missing) else "")
        raise InputError(f"{path}: missing {', '.join(missing)}; a capture holds {', '.join(FIELDS)}{hint}{holds}")
    return fields, sources


# -- npz -----------------------------------------------------------------------------

@contextlib.contextmanager
def _npz_contents(path: Path, max_samples: int = MAX_SAMPLES) -> Iterator[tuple[Contents, str | None]]:
    """The arrays of an npz archive, each known by its ``.npy`` header (shape, dtype) before any value is
    decoded, and read only when the layout picks it (a compressed member's header is the first bytes its
    stream inflates to). Members that are no ``.npy`` are listed as such and never read."""
    with open(path, "rb") as fh, zipfile.ZipFile(fh) as archive:
        entries: dict[str, Entry] = {}
        metadata = None
        others = []
        for info in archive.infolist():
            if info.is_dir():
                continue
            if not info.filename.endswith(".npy"):
                others.append(info.filename)
                continue
            key = info.filename[: -len(".npy")]
            mapped = _stored_npy(path, archive, info.filename)
            if mapped is not None:
                entries[key] = Entry(key, mapped.shape, str(mapped.dtype), cast(_Reader, lambda v=mapped: v))
                continue
            shape, dtype = _npy_header(archive, info)
            if key == "metadata":
                if dtype.kind not in "SU" or int(np.prod(shape, dtype=np.int64)) > 1 \
                        or dtype.itemsize > 4 * MAX_METADATA_CHARACTERS:
                    raise InputError(f"its metadata member is {shape} {dtype}, not one JSON text of at most "
                                     f"{MAX_METADATA_CHARACTERS:,} characters")
                metadata = str(_npy_member(archive, info))
                continue
            entries[key] = Entry(key, shape, str(dtype),
                                 cast(_Reader, lambda a=archive, i=info: _npy_member(a, i)))
        kind = f"an npz archive of {len(entries)} arrays"
        if others:
            shown = ", ".join(repr(o[:60]) for o in others[:5]) + (", ..." if len(others) > 5 else "")
            kind += f" (and {len(others)} member(s) that are no .npy array, not read: {shown})"
        yield Contents(kind, entries), metadata


def _npy_header(archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> tuple[tuple[int, ...], np.dtype]:
    """The shape and dtype an npz member's ``.npy`` header declares (the header alone is inflated); a member
    whose header is not a plain numeric or text array's (objects: pickles) refused."""
    with archive.open(info) as member:
        version = np.lib.format.read_magic(member)
        header = {(1, 0): np.lib.format.read_array_header_1_0, (2, 0): np.lib.format.read_array_header_2_0,
                  (3, 0): np.lib.format.read_array_header_2_0}.get(version)
        if header is None:
            raise InputError(f"member {info.filename!r}: .npy version {version} is not one numpy writes")
        shape, _, dtype = header(member)
    if dtype.hasobject:
        raise InputError(f"member {info.filename!r} holds Python objects (a pickle), which are never loaded")
    return tuple(int(n) for n in shape), dtype


def _npy_member(archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> np.ndarray:
    """The values of an npz member (its size checked from its header by the caller)."""
    with archive.open(info) as member:
        return np.lib.format.read_array(member, allow_pickle=False)


MAP_FROM_BYTES = 1 << 20
"""Arrays stored uncompressed in an npz from this size on are memory-mapped, not read."""


def _stored_npy(path: Path, archive: zipfile.ZipFile, name: str) -> np.ndarray | None:
    """A read-only memory map of the numeric array ``name`` of an npz when it is stored uncompressed
    (``numpy.savez``) and large; ``None`` otherwise (the caller reads it).

    No copy of the channel is made: a capture costs the page cache, not a second
    256 MB in the process, and a fresh process faults in only what it reads.
    The files are written atomically (replaced, never rewritten in place), so a
    mapping outlives a new version of its file.
    """
    try:
        info = archive.getinfo(name)
    except KeyError:
        return None
    if info.compress_type != zipfile.ZIP_STORED or info.file_size < MAP_FROM_BYTES or info.flag_bits & 0x1:
        return None
    with open(path, "rb") as fh:
        fh.seek(info.header_offset)
        local = fh.read(30)
        if len(local) < 30 or local[:4] != b"PK\x03\x04":
            return None
        start = (info.header_offset + 30 + int.from_bytes(local[26:28], "little")
                 + int.from_bytes(local[28:30], "little"))
        fh.seek(start)
        header = {(1, 0): np.lib.format.read_array_header_1_0,
                  (2, 0): np.lib.format.read_array_header_2_0}.get(np.lib.format.read_magic(fh))
        if header is None:
            return None
        shape, fortran, dtype = header(fh)
        offset = fh.tell()
    nbytes = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if dtype.kind not in "iuf" or dtype.hasobject or offset + nbytes > start + info.file_size:
        return None
    # a plain read-only array on the map (the map lives as long as the array)
    return np.asarray(np.memmap(path, dtype=dtype, mode="r", shape=shape, order="F" if fortran else "C", offset=offset))


def _write_npz(path: Path, capture: Capture, **_: Any) -> None:
    arrays: dict[str, Any] = {"reference": capture.reference, "measurement": capture.measurement,
                              "fs": np.float64(capture.fs), "reference_delay_s": np.float64(capture.reference_delay_s),
                              "metadata": np.array(json.dumps(capture.metadata, allow_nan=False))}
    arrays.update(_scales(capture))
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


# -- HDF5 ----------------------------------------------------------------------------

def _h5py() -> ModuleType:
    try:
        import h5py
    except ImportError:
        raise InputError("HDF5 and MATLAB v7.3 captures need h5py: pip install 'fmcw-calib[hdf5]'") from None
    return h5py


@contextlib.contextmanager
def _hdf5_contents(path: Path, max_samples: int = MAX_SAMPLES, *,
                   matlab: bool = False) -> Iterator[tuple[Contents, str | None]]:
    """Datasets and attributes of an HDF5 file; ``matlab``: a v7.3 MAT-file (column-major: shapes reversed
    and values transposed; its bookkeeping left out)."""
    h5py = _h5py()
    with h5py.File(path, "r") as f:
        entries: dict[str, Entry] = {}
        attributes: dict[str, dict[str, Any]] = {}
        metadata = None

        def own(attrs: Mapping[str, Any]) -> dict[str, Any]:
            return {k: v for k, v in attrs.items() if not (matlab and k.startswith("MATLAB_"))}

        def visit(name: str, obj: Any) -> None:
            nonlocal metadata
            if matlab and name.startswith("#"):
                return
            path_ = "/" + name
            if isinstance(obj, h5py.Dataset):
                if obj.external or obj.is_virtual:
                    raise InputError(f"dataset {path_} keeps its values in other files (external or virtual "
                                     "storage), which are never read: store them in the file itself")
                if matlab and name == "metadata":
                    if obj.size > MAX_METADATA_CHARACTERS:
                        raise InputError(f"its metadata is {obj.size:,} characters, over "
                                         f"{MAX_METADATA_CHARACTERS:,}: not one capture's description")
                    metadata = "".join(chr(c) for c in np.asarray(obj[()]).T.reshape(-1))
                    return
                shape = tuple(reversed(obj.shape)) if matlab else tuple(obj.shape)
                read = (lambda o=obj: np.asarray(o[()]).T) if matlab else (lambda o=obj: o[()])
                entries[path_] = Entry(path_, shape, str(obj.dtype), read)
            attrs = own(obj.attrs)
            if attrs:
                attributes[path_] = attrs
        root = own(f.attrs)
        if "metadata" in root:
            raw = root.pop("metadata")
            metadata = raw.decode() if isinstance(raw, bytes) else str(raw)
        if root:
            attributes["/"] = root
        f.visititems(visit)
        kind = "a MATLAB v7.3 file" if matlab else "an HDF5 file"
        yield Contents(f"{kind} of {len(entries)} datasets", entries, attributes), metadata


def _write_hdf5(path: Path, capture: Capture, **_: Any) -> None:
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


def _mat_version(path: Path) -> str:
    with open(path, "rb") as fh:
        head = fh.read(128)
    return "7.3" if b"MATLAB 7.3" in head[:116] or head[:8] == b"\x89HDF\r\n\x1a\n" else "5"


MAX_METADATA_CHARACTERS = 1 << 20
"""The longest ``metadata`` text a file may carry (a description, not data)."""

MAT_VALUES_PER_CHANNEL = 4
"""A MATLAB v5 file is decoded whole (every variable), so its decoded size is bounded as a whole: at most this
many float64 channels of ``max_samples`` (two channels, a time axis and room)."""


def _check_mat5_size(path: Path, limit_bytes: int) -> None:
    """Refuse a MATLAB v5 file whose variables decode to more than ``limit_bytes``: its top-level elements'
    tags give the stored sizes; a compressed one (``miCOMPRESSED``) is inflated in a stream and counted,
    never held, and the count stops at the limit."""
    size = path.stat().st_size
    total = 0
    with open(path, "rb") as fh:
        header = fh.read(128)
        if len(header) < 128:
            raise InputError("not a MATLAB file: shorter than its 128-byte header")
        order = "<" if header[126:128] == b"IM" else ">"
        while fh.tell() + 8 <= size:
            tag = fh.read(8)
            kind, nbytes = np.frombuffer(tag, dtype=f"{order}u4")
            kind, nbytes = int(kind), int(nbytes)
            if kind >> 16:                            # a small data element: the tag holds it
                continue
            if kind != 15:                            # stored as it is: its bytes are on disk
                total += nbytes
                fh.seek(nbytes + (-nbytes % 8), os.SEEK_CUR)
            else:
                inflate, left = zlib.decompressobj(), nbytes
                while left > 0:
                    chunk = fh.read(min(left, 1 << 20))
                    if not chunk:
                        break
                    left -= len(chunk)
                    data = inflate.decompress(chunk, 1 << 24)
                    while True:
                        total += len(data)
                        if total > limit_bytes:
                            break
                        if not inflate.unconsumed_tail:
                            break
                        data = inflate.decompress(inflate.unconsumed_tail, 1 << 24)
                    if total > limit_bytes:
                        break
            if total > limit_bytes:
                raise TooLarge(f"its variables decode to more than {limit_bytes:,} bytes ({MAT_VALUES_PER_CHANNEL} "
                                 f"float64 channels of --max-samples {limit_bytes // (8 * MAT_VALUES_PER_CHANNEL):,}):"
                                 " refused before decoding them; raise --max-samples if the capture is that long")


@contextlib.contextmanager
def _mat_contents(path: Path, max_samples: int = MAX_SAMPLES) -> Iterator[tuple[Contents, str | None]]:
    """MATLAB variables, struct fields as ``data.aux``; v7.3 files are HDF5."""
    if _mat_version(path) == "7.3":
        with _hdf5_contents(path, max_samples, matlab=True) as found:
            yield found
        return
    import scipy.io

    _check_mat5_size(path, MAT_VALUES_PER_CHANNEL * max_samples * 8)

    data = scipy.io.loadmat(path, simplify_cells=True)
    entries: dict[str, Entry] = {}
    metadata = None

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, dict):
            for key, sub in value.items():
                walk(f"{prefix}.{key}" if prefix else key, sub)
            return
        arr = np.asarray(value)
        if arr.dtype.kind in "iufbc":
            entries[prefix] = Entry(prefix, tuple(arr.shape), str(arr.dtype), cast(_Reader, lambda a=arr: a))

    for key, value in data.items():
        if key.startswith("__"):
            continue
        if key == "metadata" and isinstance(value, str):
            metadata = value
            continue
        walk(key, value)
    yield Contents(f"a MATLAB v5 file of {len(entries)} variables and fields", entries), metadata


def _write_mat(path: Path, capture: Capture, *, mat_version: str = "5", final: Path | None = None, **_: Any) -> None:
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


def _write_mat73(path: Path, capture: Capture) -> None:
    """An HDF5 file as MATLAB 7.3 writes it: 512-byte user block, column vectors stored transposed."""
    h5py = _h5py()
    value: np.ndarray | float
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

HEADER = re.compile(r"#\s*([A-Za-z_][A-Za-z0-9_]*)\s*[=:]\s*(.*?)\s*$")


DELIMITERS = (",", ";", "\t", "|", None)          # None: runs of whitespace


def _fields(line: str, delimiter: str | None) -> list[str]:
    return [f.strip().strip('"').strip("'") for f in (line.split(delimiter) if delimiter else line.split())]


def _numeric(parts: Sequence[str]) -> bool:
    try:
        [float(p) for p in parts]
    except ValueError:
        return False
    return len(parts) >= 2


def _read_csv(path: Path, layout: Layout, max_samples: int = MAX_SAMPLES) -> tuple[dict[str, Any], dict[str, str]]:
    """Two columns of a delimited text file: ``layout.columns`` (names or 0-based indices), or the only two; its
    lines counted before any is parsed (more than ``max_samples`` refused)."""
    attributes: dict[str, Any] = {}
    metadata = None
    header: list[str] = []
    skip = 0
    delimiter = None
    with open(path, errors="replace") as fh:
        for line in fh:
            text = line.strip()
            if text.startswith("#"):
                skip += 1
                if text.startswith("# metadata = "):
                    metadata = text[len("# metadata = "):]
                    continue
                match = HEADER.match(text)
                if match:
                    attributes[match.group(1)] = match.group(2)
                continue
            if not text:
                skip += 1
                continue
            found = next((d for d in DELIMITERS if _numeric(_fields(text, d))), "none")
            if found != "none":
                delimiter = found
                break
            header = [text]
            skip += 1
        else:
            raise InputError("no rows of numbers (a capture is two or more numeric columns)")
        width = len(_fields(text, delimiter))
    names = _fields(header[0], delimiter) if header else []
    names = names if len(names) == width else [str(i) for i in range(width)]
    listing = ", ".join(f"{i} {n!r}" if n != str(i) else str(i) for i, n in enumerate(names))
    if layout.columns is None:
        if width != 2:
            raise InputError(f"{width} columns ({listing}); say which hold the reference and the measurement "
                             "with --columns REFERENCE,MEASUREMENT (header names or 0-based indices)")
        picks: tuple[int, ...] = (0, 1)
    else:
        picks = tuple(_column(c, names, listing) for c in layout.columns)
    check_samples(_count_lines(path) - skip, max_samples, "its rows")
    try:
        table = np.loadtxt(path, comments="#", delimiter=delimiter, skiprows=skip, usecols=picks, ndmin=2)
    except ValueError as exc:
        raise InputError(f"columns {picks[0]} and {picks[1]} are not numeric all the way down ({exc})") from None
    fields: dict[str, Any] = {"reference": table[:, 0].copy(), "measurement": table[:, 1].copy()}
    sources = {"reference": f"column {picks[0]} {names[picks[0]]!r}",
               "measurement": f"column {picks[1]} {names[picks[1]]!r}"}
    for name in SCALARS:
        key = layout.key(name)
        if key in attributes:
            sources[name] = f"header line '# {key} = {attributes[key]}'"
            fields[name] = number(attributes[key], sources[name])
        elif key != name:
            raise InputError(f"no header line '# {key} = ...' for {name}; the header gives "
                             f"{', '.join(attributes) or 'none'}")
    if metadata is not None:
        fields["metadata"] = _metadata(metadata, path)
    return fields, sources


def _count_lines(path: Path) -> int:
    """The lines of a text file (the last one counted with or without its newline), read in blocks."""
    count, last = 0, b"\n"
    with open(path, "rb") as fh:
        while block := fh.read(1 << 22):
            count += block.count(b"\n")
            last = block[-1:]
    return count + (last != b"\n")


def _column(spec: str, names: list[str], listing: str) -> int:
    if spec in names:
        return names.index(spec)
    if spec.isdigit() and int(spec) < len(names):
        return int(spec)
    raise InputError(f"no column {spec!r}; the file has {len(names)} columns ({listing}): give --columns by "
                     "header name or 0-based index")


def _write_csv(path: Path, capture: Capture, **_: Any) -> None:
    lines = [f"# fs = {capture.fs!r}", f"# reference_delay_s = {capture.reference_delay_s!r}"]
    lines += [f"# {k} = {v!r}" for k, v in _scales(capture).items()]
    lines.append(f"# metadata = {json.dumps(capture.metadata, allow_nan=False)}")
    lines.append("reference,measurement")
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")
        np.savetxt(fh, np.column_stack([capture.reference, capture.measurement]), delimiter=",", fmt="%.17g")


# -- raw binary ---------------------------------------------------------------------

def _sidecar(path: Path) -> Path:
    return path.with_name(path.name + ".json")


def _read_raw(path: Path, layout: Layout, max_samples: int = MAX_SAMPLES) -> tuple[dict[str, Any], dict[str, str]]:
    """Interleaved channels of one sample type after ``layout.offset`` bytes; ``.i16``: int16, two channels."""
    dtype = layout.dtype or ("int16" if path.suffix.lower() == ".i16" else None)
    if dtype is None:
        raise InputError("raw binary needs its sample type: --dtype int16|int32|float32|float64 (and --channels "
                         "N, --offset BYTES, --byteorder little|big as they are)")
    channels = int(layout.channels or 2)
    for name in ("reference_channel", "measurement_channel"):
        if getattr(layout, name) >= channels:
            raise InputError(f"--{name.replace('_', '-')} {getattr(layout, name)} is not one of the {channels} "
                             "channels (0-based; --channels N)")
    stored = np.dtype(dtype).newbyteorder("<" if layout.byteorder == "little" else ">")
    size = path.stat().st_size - int(layout.offset)
    frame = stored.itemsize * channels
    if size < 0 or size % frame:
        raise InputError(f"{path.stat().st_size:,} bytes less an offset of {layout.offset} are not whole frames of "
                         f"{channels} {dtype} samples ({frame} bytes each): check --dtype, --channels and --offset")
    check_samples(size // frame, max_samples, f"its {channels} channels of {dtype}")
    data = np.fromfile(path, dtype=stored, offset=int(layout.offset)).reshape(-1, channels)
    native = stored.newbyteorder("=")
    fields: dict[str, Any] = {"reference": data[:, layout.reference_channel].astype(native),
                              "measurement": data[:, layout.measurement_channel].astype(native)}
    what = f"of {channels} {layout.byteorder}-endian {dtype} after {layout.offset} bytes"
    sources = {"reference": f"channel {layout.reference_channel} {what}",
               "measurement": f"channel {layout.measurement_channel} {what}"}
    side = _sidecar(path)
    if side.exists():
        try:
            info = json.loads(side.read_text())
        except json.JSONDecodeError:
            raise InputError(f"{side}: not valid JSON") from None
        for name in SCALARS:
            if layout.key(name) in info:
                fields[name], sources[name] = info[layout.key(name)], f"{side.name}"
        if isinstance(info.get("metadata"), dict):
            fields["metadata"] = info["metadata"]
    return fields, sources


def _write_raw(path: Path, capture: Capture, *, final: Path | None = None, **_: Any) -> Callable[[], Path]:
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
    side = {"fs": capture.fs, "reference_delay_s": capture.reference_delay_s, **scales,
            **{k: v for k, v in _scales(capture).items() if k in OPTIONAL_QUANTITIES}, "layout": "int16 LE, "
            "interleaved reference/measurement", "metadata": capture.metadata}
    return lambda: write_json(_sidecar(final or path), side)


CONTAINERS = {"npz": _npz_contents, "hdf5": _hdf5_contents, "mat": _mat_contents}


# -- helpers -------------------------------------------------------------------------

def _scales(capture: Capture) -> dict[str, float]:
    """The optional scalars ``capture`` has (scales other than 1, a wavelength), as a file stores them."""
    return {**{k: float(getattr(capture, k)) for k in OPTIONAL_SCALARS if getattr(capture, k) != 1.0},
            **{k: float(getattr(capture, k)) for k in OPTIONAL_QUANTITIES if getattr(capture, k) is not None}}


def _metadata(raw: str, path: Path) -> dict:
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        raise InputError(f"{path}: its metadata is not valid JSON") from None
    if not isinstance(value, dict):
        raise InputError(f"{path}: its metadata must be a JSON object")
    return value
