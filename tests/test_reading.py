"""One table of reading options: the command line's flags, the service's upload parameters and the client's
query parameters parse and name every option alike (calib.io.reading)."""

import pytest

from calib import InputError
from calib.cli.parser import build_parser
from calib.io.reading import OPTIONS, ReadingOptions, query_params
from calib.service.client import CAPTURE_FLAGS

VALID = {float: "2.5e6", int: "3", str: "data.aux"}
INVALID = {float: "fast", int: "3.0"}


def _text(option) -> str:
    return option.choices[-1] if option.choices else VALID[option.kind]


def _cli(*argv) -> ReadingOptions:
    return ReadingOptions.from_namespace(build_parser().parse_args(["inspect", "capture.npz", *argv]))


@pytest.mark.parametrize("option", OPTIONS, ids=[o.flag for o in OPTIONS])
def test_a_value_reads_the_same_from_the_command_line_and_a_query(option):
    text = _text(option)
    from_query = ReadingOptions.from_query([(option.flag, text), ("instrument", "lab-1")])
    assert from_query == _cli(f"--{option.flag}", text)
    assert getattr(from_query, option.name) is not None
    assert ReadingOptions.from_query([(option.flag.replace("-", "_"), text)]) == from_query


@pytest.mark.parametrize("option", [o for o in OPTIONS if o.choices or o.kind in INVALID], ids=lambda o: o.flag)
def test_a_bad_value_is_refused_with_the_command_lines_message(option):
    text = "tiff" if option.choices else INVALID[option.kind]
    with pytest.raises(InputError) as cli:
        _cli(f"--{option.flag}", text)
    with pytest.raises(InputError) as query:
        ReadingOptions.from_query([(option.flag, text)])
    detail = str(query.value).removeprefix(f"query parameter {option.flag}: ")
    assert str(query.value).startswith(f"query parameter {option.flag}: ")
    assert f"argument --{option.flag}: {detail}" in str(cli.value)


def test_unknown_repeated_and_odd_names_are_refused():
    with pytest.raises(InputError, match="unknown query parameter"):
        ReadingOptions.from_query([("colour", "red")])
    with pytest.raises(InputError, match="given twice"):
        ReadingOptions.from_query([("reference-delay", "1e-7"), ("reference_delay", "1e-7")])
    with pytest.raises(InputError, match="not allowed"):
        ReadingOptions.from_query([("FS", "1")])


def test_the_client_names_what_the_upload_parses():
    options = {o.name: o.kind(_text(o)) if o.kind is not str else _text(o) for o in OPTIONS}
    params = query_params(options)
    assert set(params) == {o.flag for o in OPTIONS} == set(CAPTURE_FLAGS.values())
    assert ReadingOptions.from_query(params.items()) == ReadingOptions(**{o.name: o.kind(_text(o)) for o in OPTIONS})
    with pytest.raises(InputError, match="unknown mapping option 'colour'"):
        query_params({"colour": "red"})


def test_mapping_and_scalars_split_the_table():
    options = ReadingOptions(fs=1e6, columns="t,u", dtype="int16")
    assert options.scalars() == {"fs": 1e6}
    assert options.mapping() == {"columns": ("t", "u"), "dtype": "int16"}
    layout, scalars, origins = options.resolve()
    assert layout.columns == ("t", "u") and scalars == {"fs": 1e6} and origins == {}
