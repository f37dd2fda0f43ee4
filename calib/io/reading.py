"""How to read a capture file: the mapping options and the scalars a file lacks, one table for every entry point.

:class:`ReadingOptions` holds them; its fields are the one table the command line's flags
(:func:`calib.cli.parser.add_capture_options`), the service's upload parameters (:meth:`ReadingOptions.from_query`)
and the client's (:data:`calib.service.client.CAPTURE_FLAGS`) are made from: each field's flag, type, choices and
help. A value given as text is parsed by :func:`parse_value`, whoever gives it.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Protocol

from calib.core.errors import InputError

from .layout import BYTEORDERS, DTYPES, FORMATS, Layout

QUERY_NAME = re.compile(r"[a-z][a-z_-]{0,39}")
"""What an upload's query parameter may be called (anything else is refused before it is looked up)."""


class StoredReading(Protocol):
    """What kept how its capture was read (a calibration file, :class:`calib.calibration.calfile.Calibration`)."""

    def reading(self, given: dict[str, Any] | None = None,
                options: dict[str, float] | None = None) -> tuple[Layout, dict[str, float], dict[str, str]]:
        """The stored mapping with ``given`` on top, the stored scalars under ``options``, and their origins."""
        ...


class OptionError(ValueError):
    """A value that is not one of its option's type or choices; the message is the command line's."""


@dataclass(frozen=True)
class Option:
    """One reading option: its name (the field, and the command line's destination), flag (without the
    dashes), type, help, metavar and choices; ``scalar`` for a value the file lacks (the rest are mapping
    options, :class:`calib.io.layout.Layout`'s fields)."""

    name: str
    flag: str
    kind: type
    help: str
    metavar: str | None = None
    choices: tuple[str, ...] | None = None
    scalar: bool = False


def _option(flag: str, kind: type, help: str, *, metavar: str | None = None,
            choices: tuple[str, ...] | None = None, scalar: bool = False) -> Any:
    return field(default=None, metadata={"option": (flag, kind, help, metavar, choices, scalar)})


@dataclass(frozen=True)
class ReadingOptions:
    """How to read a capture: where its channels and scalars are, and the scalars it lacks (``None``: not given).

    The fields are the command line's options of the group "reading the capture", in its order; ``columns``
    is the text ``REF,MEAS``.
    """

    fs: float | None = _option("fs", float, "sampling rate (Hz), for files that do not hold it (CSV, raw)",
                               scalar=True)
    reference_delay_s: float | None = _option("reference-delay", float, "reference delay tau_ref (s), for files "
                                              "that do not hold it", scalar=True)
    reference_scale: float | None = _option("reference-scale", float, "reference units per count (raw counts)",
                                            scalar=True)
    measurement_scale: float | None = _option("measurement-scale", float, "measurement units per count (raw "
                                              "counts)", scalar=True)
    format: str | None = _option("format", str, "file format (default: by suffix; raw: binary of any suffix)",
                                 choices=FORMATS)
    reference_key: str | None = _option("reference-key", str, "npz key, HDF5 path (/acq/run_001/aux) or MATLAB "
                                        "variable/struct field (data.aux) of the reference channel (default: "
                                        "reference)", metavar="KEY")
    measurement_key: str | None = _option("measurement-key", str, "the same for the measurement channel "
                                          "(default: measurement)", metavar="KEY")
    fs_key: str | None = _option("fs-key", str, "name of the sampling rate: an attribute (file, group or dataset), "
                                 "a one-element dataset or a CSV '# NAME = ...' line (default: fs)", metavar="NAME")
    reference_delay_key: str | None = _option("reference-delay-key", str, "the same for tau_ref (default: "
                                              "reference_delay_s)", metavar="NAME")
    channels_in: str | None = _option("channels-in", str, "one (N, C) or (C, N) array holding the channels: "
                                      "columns (or rows) --reference-channel and --measurement-channel",
                                      metavar="KEY")
    columns: str | None = _option("columns", str, "CSV/TXT: the two columns, by header name or 0-based index",
                                  metavar="REF,MEAS")
    dtype: str | None = _option("dtype", str, "raw binary: sample type", choices=DTYPES)
    channels: int | None = _option("channels", int, "raw binary: interleaved channels per frame (default 2)")
    offset: int | None = _option("offset", int, "raw binary: header bytes to skip (default 0)", metavar="BYTES")
    byteorder: str | None = _option("byteorder", str, "raw binary: byte order (default little)", choices=BYTEORDERS)
    reference_channel: int | None = _option("reference-channel", int, "0-based channel of the reference "
                                            "(default 0)", metavar="I")
    measurement_channel: int | None = _option("measurement-channel", int, "0-based channel of the measurement "
                                              "(default 1)", metavar="J")

    @classmethod
    def from_namespace(cls, args: Any) -> ReadingOptions:
        """The options of an :class:`argparse.Namespace` (or any object) that has some of these attributes."""
        return cls(**{option.name: getattr(args, option.name, None) for option in OPTIONS})

    @classmethod
    def from_query(cls, items: Iterable[tuple[str, str]], *, skip: Iterable[str] = ("instrument",)) -> ReadingOptions:
        """An upload's query parameters (but those of ``skip``), each named as its flag (``reference-delay``;
        ``_`` for ``-`` too), parsed as the command line parses its flags.

        Raises
        ------
        InputError
            A parameter named twice or not as a flag, one that is no reading option, or a value of the wrong
            type or outside its choices (the command line's message, after ``query parameter NAME:``).
        """
        skipped, by_flag = set(skip), {option.flag: option for option in OPTIONS}
        given: dict[str, str] = {}
        for key, text in items:
            if key in skipped:
                continue
            flag = key.replace("_", "-")
            if not QUERY_NAME.fullmatch(key) or flag in given:
                raise InputError(f"query parameter {key[:40]!r} is not allowed, or given twice")
            given[flag] = text
        values = {}
        for flag, text in given.items():
            if flag in by_flag:
                try:
                    values[by_flag[flag].name] = parse_value(by_flag[flag], text)
                except OptionError as exc:
                    raise InputError(f"query parameter {flag}: {exc}") from None
        unknown = [flag for flag in given if flag not in by_flag]
        if unknown:
            raise InputError(f"unknown query parameter(s) {', '.join(unknown)}: the mapping options are those of "
                             "the command line (see GET /openapi.json)")
        return cls(**values)

    def mapping(self) -> dict[str, Any]:
        """The mapping options given (:class:`calib.io.layout.Layout`'s fields; ``columns`` as a pair)."""
        given = {option.name: getattr(self, option.name) for option in OPTIONS if not option.scalar}
        if isinstance(given["columns"], str):
            given["columns"] = tuple(given["columns"].split(","))
        return {name: value for name, value in given.items() if value is not None}

    def scalars(self) -> dict[str, float]:
        """The scalars given that a file may lack (``fs``, ``reference_delay_s``, the scales)."""
        return {option.name: getattr(self, option.name) for option in OPTIONS
                if option.scalar and getattr(self, option.name) is not None}

    def resolve(self, calibration: StoredReading | None = None) -> tuple[Layout, dict[str, float], dict[str, str]]:
        """The input mapping and the scalars, on top of what ``calibration`` stored (its
        :meth:`~calib.calibration.calfile.Calibration.reading`); and where each stored scalar came from."""
        if calibration is None:
            return Layout.from_record(self.mapping()), self.scalars(), {}
        return calibration.reading(self.mapping(), self.scalars())


OPTIONS: tuple[Option, ...] = tuple(Option(f.name, *f.metadata["option"]) for f in fields(ReadingOptions))
"""The table of reading options, in the command line's order."""


def parse_value(option: Option, text: str) -> Any:
    """``text`` as a value of ``option`` (its type, one of its choices), or :class:`OptionError` with the
    command line's message (``invalid float value: 'fast'``, ``invalid choice: 'tiff' (choose from ...)``)."""
    try:
        value = option.kind(text)
    except (TypeError, ValueError):
        raise OptionError(f"invalid {option.kind.__name__} value: {text!r}") from None
    if option.choices is not None and value not in option.choices:
        raise OptionError(f"invalid choice: {value!r} (choose from {', '.join(map(repr, option.choices))})")
    return value


def query_params(options: Mapping[str, Any]) -> dict[str, str]:
    """Query parameters of an upload from reading options named by field (``reference_delay_s``, ``columns``)
    or by flag with ``_`` for ``-`` (``reference_delay``); ``None`` is left out, a pair of columns joined by a
    comma."""
    by_name = {option.name: option for option in OPTIONS} | {option.flag.replace("-", "_"): option
                                                              for option in OPTIONS}
    params = {}
    for key, value in options.items():
        option = by_name.get(key)
        if option is None:
            raise InputError(f"unknown mapping option {key!r}; the upload takes "
                             f"{', '.join(sorted(o.name for o in OPTIONS))}")
        if value is None:
            continue
        if isinstance(value, (list, tuple)):
            value = ",".join(map(str, value))
        params[option.flag] = str(value)
    return params


__all__ = ["OPTIONS", "Option", "OptionError", "ReadingOptions", "StoredReading", "parse_value", "query_params"]
