"""Where a file keeps the two channels and their scalars: the input mapping, and what a file holds.

DAQ software and MATLAB lay captures out in many ways: datasets under an
HDF5 group, channels named ``ch1``/``aux``, the sampling rate as a
``sample_rate`` attribute, an ``(N, 2)`` array, a MATLAB struct, a CSV with a
time column, raw binary after a header. A :class:`Layout` says where each
piece is; :class:`Contents` is what a container file holds (its datasets,
with shapes and dtypes, and its attributes), read lazily; :func:`resolve`
finds the pieces of a capture in it, and when a piece is missing or
ambiguous says what the file holds and which option maps it.

Names: a dataset is named by its path (``/acq/run_001/aux``; the leading
``/`` is optional; a MATLAB struct field is ``data.aux``, the same as
``data/aux``), or by its last part alone where that is unique in the file.
A scalar (``fs``, ``reference_delay_s``, the scales) is a one-element
dataset of that name or an attribute of that name on the file, on a group
above the channels, or on a channel's dataset; two places that disagree are
refused.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from calib.core.capture import OPTIONAL_QUANTITIES, OPTIONAL_SCALARS
from calib.core.errors import InputError, TooLarge, check_choice

SCALAR_KEYS = ("fs", "reference_delay_s") + OPTIONAL_SCALARS + OPTIONAL_QUANTITIES
DTYPES = ("int16", "int32", "float32", "float64")
BYTEORDERS = ("little", "big")
FORMATS = ("npz", "hdf5", "mat", "csv", "raw")
LISTED_ENTRIES = 40
"""How many datasets an error or ``calib inspect`` lists before it says how many more there are."""


@dataclass(frozen=True)
class Layout:
    """Where the channels and the scalars are (the mapping options of the command line).

    Parameters
    ----------
    format : {"npz", "hdf5", "mat", "csv", "raw"}, optional
        The file's format; default from its suffix (``raw`` for any suffix needs saying).
    reference_key, measurement_key : str, optional
        Dataset paths or variable/field names of the two channels (default ``reference``, ``measurement``).
    fs_key, reference_delay_key : str, optional
        Names of the scalars (a one-element dataset or an attribute; default ``fs``, ``reference_delay_s``).
    channels_in : str, optional
        One ``(N, C)`` or ``(C, N)`` array holding the channels (``C`` the smaller dimension): columns,
        or rows, ``reference_channel`` and ``measurement_channel``.
    columns : (str, str), optional
        CSV/TXT: the reference and measurement columns, by header name or 0-based index.
    dtype, channels, offset, byteorder
        Raw binary: sample type, interleaved channel count, bytes to skip (a header), byte order.
    reference_channel, measurement_channel : int
        Which of the channels (``channels_in`` or raw) hold the reference and the measurement (0, 1).
    """

    format: str | None = None
    reference_key: str | None = None
    measurement_key: str | None = None
    fs_key: str | None = None
    reference_delay_key: str | None = None
    channels_in: str | None = None
    columns: tuple[str, str] | None = None
    dtype: str | None = None
    channels: int | None = None
    offset: int = 0
    byteorder: str = "little"
    reference_channel: int = 0
    measurement_channel: int = 1

    def __post_init__(self) -> None:
        if self.format is not None:
            check_choice(self.format, FORMATS, "capture format")
        if self.dtype is not None:
            check_choice(self.dtype, DTYPES, "raw sample type (--dtype)")
        check_choice(self.byteorder, BYTEORDERS, "byte order")
        if self.columns is not None:
            columns = tuple(str(c).strip() for c in self.columns)
            if len(columns) != 2 or not all(columns):
                raise InputError(f"--columns takes two columns, REFERENCE,MEASUREMENT; got {self.columns!r}")
            object.__setattr__(self, "columns", columns)
        if self.channels is not None and int(self.channels) < 2:
            raise InputError(f"--channels must be at least 2 (a reference and a measurement), got {self.channels}")
        if int(self.offset) < 0:
            raise InputError(f"--offset must be a byte count >= 0, got {self.offset}")
        for name in ("reference_channel", "measurement_channel"):
            if int(getattr(self, name)) < 0:
                raise InputError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(self, name)}")
        if self.reference_channel == self.measurement_channel:
            raise InputError(f"--reference-channel and --measurement-channel are both {self.reference_channel}: "
                             "the two channels must differ")
        if self.columns is not None and self.columns[0] == self.columns[1]:
            raise InputError(f"--columns names {self.columns[0]!r} twice: the reference and the measurement are "
                             "two columns")
        if self.reference_key is not None and self.reference_key == self.measurement_key:
            raise InputError(f"--reference-key and --measurement-key are both {self.reference_key!r}: the two "
                             "channels are two datasets")
        if self.channels_in is not None and (self.reference_key or self.measurement_key):
            raise InputError("--channels-in names one array holding both channels: leave out "
                             "--reference-key/--measurement-key")

    def key(self, name: str) -> str:
        """The name this layout gives the capture's key ``name`` (``reference``, ``fs``, ...)."""
        mapped = {"reference": self.reference_key, "measurement": self.measurement_key, "fs": self.fs_key,
                  "reference_delay_s": self.reference_delay_key}.get(name)
        return mapped or name

    def record(self) -> dict[str, Any]:
        """The options that differ from the defaults (what a calibration file stores)."""
        default = Layout()
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if value != getattr(default, f.name):
                out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_record(cls, record: dict | None) -> Layout:
        """The layout a calibration file stored (:meth:`record`), its types checked."""
        if record is None:
            return cls()
        if not isinstance(record, dict):
            raise InputError(f"the stored input layout must be an object of options, got {type(record).__name__}")
        return cls(**_typed(record))

    def merged(self, given: dict) -> Layout:
        """This (stored) layout with the options ``given`` on the command line on top, defaults included.

        Channel keys and ``channels_in`` replace each other as a group: a file
        mapped by keys now replaces a stored array of channels, and the other way.
        """
        given = _typed(given)
        base = self
        if {"reference_key", "measurement_key"} & set(given):
            base = replace(base, channels_in=None)
        if "channels_in" in given:
            base = replace(base, reference_key=None, measurement_key=None)
        return replace(base, **given)

    def is_default(self) -> bool:
        """Whether every option is the default (nothing to store)."""
        return not self.record()


@dataclass
class Entry:
    """One dataset of a file: its path, shape, dtype and a reader of its values."""

    path: str
    shape: tuple[int, ...]
    dtype: str
    read: Callable[[], np.ndarray]

    @property
    def size(self) -> int:
        """The number of values the dataset holds."""
        return int(np.prod(self.shape, dtype=np.int64))

    def line(self) -> str:
        """``path shape dtype``, as a listing shows the dataset."""
        return f"{self.path} {self.shape} {self.dtype}"


@dataclass
class Contents:
    """What a container file holds: datasets by path and attributes by owner (``/`` the file itself)."""

    kind: str
    entries: dict[str, Entry] = field(default_factory=dict)
    attributes: dict[str, dict[str, Any]] = field(default_factory=dict)

    def listing(self) -> str:
        """The datasets (path, shape, dtype) and attributes, one per line."""
        lines = [f"the file is {self.kind}:"]
        items = list(self.entries.values())
        lines += [f"  {e.line()}" for e in items[:LISTED_ENTRIES]]
        if len(items) > LISTED_ENTRIES:
            lines.append(f"  ... and {len(items) - LISTED_ENTRIES} more datasets")
        if not items:
            lines.append("  (no datasets)")
        for owner, attrs in self.attributes.items():
            for name, value in attrs.items():
                lines.append(f"  attribute {owner}@{name} = {_short(value)}")
        return "\n".join(lines)

    def find(self, name: str, *, option: str) -> Entry:
        """The dataset ``name`` names (its path, or its last part where unique); refuse with the listing."""
        entry = self.lookup(name)
        if entry is None:
            raise InputError(f"no dataset {name!r} ({option} maps it); {self.listing()}")
        return entry

    def lookup(self, name: str, *, within: tuple[str, ...] | None = None) -> Entry | None:
        """The dataset ``name`` names: its exact path, the path with ``.`` for ``/`` (struct fields), or a
        last part unique in the file (``within``: only in those groups). Refused where two match."""
        raw = str(name).strip().strip("/")
        exact = [e for p, e in self.entries.items() if p.strip("/") == raw]
        if exact:
            return exact[0]
        dotted = [e for p, e in self.entries.items() if _normal(p) == _normal(raw)]
        if len(dotted) > 1:
            raise InputError(f"{name!r} names {len(dotted)} datasets: {', '.join(e.path for e in dotted)}; "
                             "give the exact path")
        if dotted:
            return dotted[0]
        if "/" in raw or "." in raw:
            return None
        tail = [e for p, e in self.entries.items() if _normal(p).rsplit("/", 1)[-1] == raw]
        if within is not None:
            tail = [e for e in tail if _parent(e.path) in within]
        if len(tail) > 1:
            raise InputError(f"{name!r} names {len(tail)} datasets: {', '.join(e.path for e in tail)}; "
                             "give the full path")
        return tail[0] if tail else None

    def scalar(self, name: str, *, near: tuple[str, ...]) -> tuple[Any, str] | None:
        """The value of scalar ``name`` and where it was found (a one-element dataset or an attribute on the
        file, on a group above the datasets ``near``, or on one of them); ``None`` if nowhere; refused where
        two places disagree."""
        found = []
        above = tuple(dict.fromkeys(group for path in near for group in _ancestors(path)))
        entry = self.lookup(name, within=above)
        if entry is None and "/" not in name and "." not in name:
            elsewhere = [e.path for p, e in self.entries.items() if _normal(p).rsplit("/", 1)[-1] == name]
            if elsewhere:
                raise InputError(f"{name!r} is a dataset only away from the channels' group ({', '.join(elsewhere)}); "
                                 "if it belongs to these channels, give its path")
        if entry is not None:
            if entry.size != 1:
                raise InputError(f"{entry.path} {entry.shape} holds {entry.size} values; {name!r} must be one "
                                 "number (map another with the option)")
            if np.dtype(entry.dtype).itemsize > SCALAR_BYTES:
                raise InputError(f"{entry.line()}: {name!r} must be one number, not a {entry.dtype} value")
            found.append((entry.read(), entry.path))
        owners = list(above) + list(near)
        for owner in dict.fromkeys(owners):
            attrs = self.attributes.get(owner, {})
            if name in attrs:
                found.append((attrs[name], f"{owner}@{name}"))
        if not found:
            return None
        values = [number(v, where) for v, where in found]
        if any(not np.isclose(v, values[0], rtol=1e-9, atol=0) for v in values[1:]):
            places = ", ".join(f"{where} = {v!r}" for v, (_, where) in zip(values, found))
            raise InputError(f"{name} is given in {len(found)} places that disagree ({places}); map one "
                             "with the option")
        return values[0], found[0][1]


def _normal(path: str) -> str:
    return str(path).strip().strip("/").replace(".", "/")


def _parent(path: str) -> str:
    parts = str(path).strip("/").split("/")
    return "/" + "/".join(parts[:-1])


def _ancestors(path: str) -> list[str]:
    """The groups above dataset ``path``, the file's root ``/`` first."""
    parts = str(path).strip("/").split("/")
    return ["/"] + ["/" + "/".join(parts[:i]) for i in range(1, len(parts))]


INT_FIELDS = ("channels", "offset", "reference_channel", "measurement_channel")


def _typed(record: dict) -> dict:
    """``record``'s layout options with their types checked (a hand-edited calibration file included)."""
    known = {f.name for f in fields(Layout)}
    unknown = sorted(set(record) - known)
    if unknown:
        raise InputError(f"unknown input-mapping option(s) {', '.join(unknown)}")
    out: dict[str, Any] = {}
    for key, value in record.items():
        if key in INT_FIELDS:
            if isinstance(value, bool) or not isinstance(value, (int, float, str)) or not str(value).strip().isdigit():
                raise InputError(f"input-mapping option {key} must be a whole number >= 0, got {value!r}")
            out[key] = int(value)
        elif key == "columns":
            if not isinstance(value, (list, tuple)) or len(value) != 2:
                raise InputError(f"input-mapping option columns must be two column names or indices, got {value!r}")
            out[key] = tuple(str(v) for v in value)
        elif value is not None and not isinstance(value, str):
            raise InputError(f"input-mapping option {key} must be a name, got {value!r}")
        else:
            out[key] = value
    return out


MAX_SAMPLES = 1 << 26
"""The most samples a channel may hold by default (``--max-samples``): 67,108,864, four times the paper's
2 s at 8 MHz. A file is refused from its own headers (shapes, sizes) before a larger channel is decoded."""

MAX_CHANNELS = 64
"""The most channels an array of channels (``--channels-in``) may hold."""


def check_limit(max_samples: Any) -> int:
    """``max_samples`` as a whole number >= 1 (``--max-samples``), or :class:`InputError`."""
    if isinstance(max_samples, bool) or not isinstance(max_samples, (int, np.integer)) or max_samples < 1:
        raise InputError(f"--max-samples must be a whole number >= 1, got {max_samples!r}")
    return int(max_samples)


ARRAY_CHANNELS = 8
"""An array of channels (``--channels-in``) holds at most this many channels of ``max_samples``."""
SCALAR_BYTES = 4096
"""The widest value a scalar's dataset may have (a number, or its text)."""


def check_numbers(entry: Entry) -> None:
    """Refuse a channel's dataset that does not hold plain numbers (integers, floats; 8 bytes at most each):
    text, records or objects would decode to anything."""
    try:
        dtype = np.dtype(entry.dtype)
    except TypeError:
        raise InputError(f"{entry.line()}: its values are not numbers") from None
    if dtype.kind not in "iuf" or dtype.itemsize > 8 or dtype.subdtype is not None:
        raise InputError(f"{entry.line()}: a channel holds real numeric values (integers or floats), not "
                         f"{entry.dtype}")


def check_samples(count: int, max_samples: int, what: str) -> None:
    """Refuse a channel of ``count`` samples over ``max_samples`` (``what`` names where it is), before it is
    decoded."""
    if count > max_samples:
        raise TooLarge(f"{what}: {count:,} samples a channel, over the limit of {max_samples:,} (--max-samples): "
                         "refused before decoding; raise --max-samples if the capture is that long")


def number(value: Any, where: str) -> float:
    """``value`` (a file's attribute, dataset or header text) as one float, or :class:`InputError` naming ``where``."""
    arr = np.asarray(value)
    if arr.dtype.kind in "SUO":
        try:
            arr = np.asarray(float(arr.reshape(-1)[0].decode() if isinstance(arr.reshape(-1)[0], bytes)
                                   else arr.reshape(-1)[0]))
        except (TypeError, ValueError):
            raise InputError(f"{where} is {_short(value)}, not a number") from None
    if arr.size != 1 or arr.dtype.kind not in "iuf":
        raise InputError(f"{where} is {_short(value)}, not one number")
    return float(arr.reshape(()))


def _short(value: Any) -> str:
    if isinstance(value, bytes):
        value = value.decode(errors="replace")
    text = repr(value.tolist() if isinstance(value, (np.ndarray, np.generic)) else value)
    return text if len(text) <= 60 else text[:57] + "..."


def channels_of(contents: Contents, layout: Layout,
                max_samples: int = MAX_SAMPLES) -> tuple[dict[str, np.ndarray], dict[str, str], tuple]:
    """The reference and measurement of ``contents`` per ``layout``, where each came from, and the paths of the
    datasets they are in; each dataset's size checked (:func:`check_samples`) before it is read."""
    entry: Entry | None
    if layout.channels_in is not None:
        entry = contents.find(layout.channels_in, option="--channels-in")
        if len(entry.shape) != 2:
            raise InputError(f"{entry.line()}: --channels-in needs a 2-D array, (N, channels) or (channels, N)")
        check_samples(max(entry.shape), max_samples, entry.line())
        check_numbers(entry)
        if min(entry.shape) > MAX_CHANNELS:
            raise InputError(f"{entry.line()}: {min(entry.shape)} channels, over {MAX_CHANNELS}: not one capture's "
                             "array of channels")
        if entry.size > ARRAY_CHANNELS * max_samples:
            raise TooLarge(f"{entry.line()}: {entry.size:,} values, over {ARRAY_CHANNELS} channels of --max-samples "
                           f"{max_samples:,}: refused before decoding")
        data = np.asarray(entry.read())
        by_rows = data.shape[0] < data.shape[1]
        count = min(data.shape)
        for name in ("reference_channel", "measurement_channel"):
            if getattr(layout, name) >= count:
                raise InputError(f"{entry.line()} has {count} channels; --{name.replace('_', '-')} "
                                 f"{getattr(layout, name)} is not one of them (0-based)")
        what = "row" if by_rows else "column"
        pick = (lambda i: data[i]) if by_rows else (lambda i: data[:, i])
        out = {"reference": np.ascontiguousarray(pick(layout.reference_channel)),
               "measurement": np.ascontiguousarray(pick(layout.measurement_channel))}
        return out, {"reference": f"{entry.path} {what} {layout.reference_channel}",
                     "measurement": f"{entry.path} {what} {layout.measurement_channel}"}, (entry.path,)
    out, sources, paths = {}, {}, []
    for name in ("reference", "measurement"):
        option = f"--{name}-key"
        key = layout.key(name)
        entry = contents.lookup(key)
        if entry is None:
            hint = (f"{option} maps it, or --channels-in KEY for one (N, 2) array" if key == name
                    else f"{option} maps it")
            raise InputError(f"no dataset {key!r} for the {name} channel ({hint}); {contents.listing()}")
        if entry.size != max(entry.shape or (1,)):
            raise InputError(f"{entry.line()} is not one channel; for an array of channels use --channels-in "
                             f"{entry.path}")
        check_samples(entry.size, max_samples, entry.line())
        check_numbers(entry)
        out[name] = np.asarray(entry.read()).reshape(-1)
        sources[name] = entry.path
        paths.append(entry.path)
    by_tail = [layout.key(n) for n in ("reference", "measurement") if "/" not in layout.key(n).strip("/")
               and "." not in layout.key(n)]
    if len(by_tail) == 2 and _parent(paths[0]) != _parent(paths[1]):
        raise InputError(f"the reference ({paths[0]}) and the measurement ({paths[1]}) are in different groups: "
                         "if they are one capture's, give both paths (--reference-key, --measurement-key)")
    return out, sources, tuple(paths)


def scalars_of(contents: Contents, layout: Layout, near: tuple[str, ...]) -> tuple[dict, dict]:
    """The scalars of ``contents`` that it holds (mapped names), and where each came from."""
    out, sources = {}, {}
    for name in SCALAR_KEYS:
        key = layout.key(name)
        hit = contents.scalar(key, near=near)
        if hit is None:
            mapped = {"fs": "--fs-key", "reference_delay_s": "--reference-delay-key"}.get(name)
            if mapped and key != name:
                raise InputError(f"no dataset or attribute {key!r} for {name} ({mapped}); {contents.listing()}")
            continue
        out[name], sources[name] = hit
    return out, sources


def resolve(contents: Contents, layout: Layout, max_samples: int = MAX_SAMPLES) -> tuple[dict, dict]:
    """The capture fields of a container file, and where each came from; a channel's dataset over
    ``max_samples`` values refused from its shape before it is read."""
    channels, sources, near = channels_of(contents, layout, max_samples)
    scalars, scalar_sources = scalars_of(contents, layout, near)
    return {**channels, **scalars}, {**sources, **scalar_sources}


def describe(record: dict[str, str]) -> str:
    """``reference <- /acq/aux, fs <- /@sample_rate, ...``: where each field came from, one line."""
    return ", ".join(f"{k} <- {v}" for k, v in record.items())


__all__ = ["MAX_SAMPLES", "Layout", "Contents", "Entry", "check_limit", "check_numbers", "check_samples", "resolve",
           "describe"]
