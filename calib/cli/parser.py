"""Command line: ``calib simulate|calibrate|measure|repeat|compare|convert|report|demo|serve|token|submit``.

The parser: every command's options, each with its help and default (the first line above is ``calib --help``'s
description).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, NoReturn, cast

from calib.core.errors import InputError, check_choice
from calib.io.layout import MAX_SAMPLES
from calib.io.reading import OPTIONS, OptionError, parse_value
from calib.service.client import TOKEN_VARIABLE

if TYPE_CHECKING:
    from calib.io.reading import Option
    from estimators.nlopt import NLopt


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2
        raise InputError(f"{message} (see '{self.prog} --help')")


class _Help(argparse.HelpFormatter):
    """Help with each option's default, where it has one."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if default is not None and default is not False and default is not argparse.SUPPRESS \
                and "%(default)" not in text and action.option_strings:
            text += " (default: %(default)s)"
        return text


def _choice(what: str, choices: Sequence[str]) -> Callable[[str], str]:
    """An argparse ``type`` that refuses a value outside ``choices`` with the library's own message."""
    def check(value: str) -> str:
        try:
            check_choice(value, choices, what)
        except InputError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return value
    return check


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``calib``: a subcommand each (:data:`SUBCOMMANDS`), every option with its help and default."""
    from calib.core.version import installed_version

    parser = _Parser(prog="calib", description=__doc__.splitlines()[0], formatter_class=_Help)
    parser.add_argument("--version", action="version", version=f"fmcw-calib {installed_version()}")
    common = argparse.ArgumentParser(add_help=False)
    noise = common.add_mutually_exclusive_group()
    noise.add_argument("-q", "--quiet", action="store_true", help="no progress bars or logs on stderr (errors only)")
    noise.add_argument("-v", "--verbose", action="store_true", help="log each stage's timing on stderr")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, add_options, text, description in SUBCOMMANDS:
        # typeshed wants the parents of the subparsers' own class; argparse takes any ArgumentParser
        command = sub.add_parser(name, parents=[common], formatter_class=_Help,  # type: ignore[list-item]
                                 help=text, description=description)
        add_options(command)
    return parser


def _simulate_options(p: argparse.ArgumentParser) -> None:
    """``calib simulate``'s arguments."""
    p.add_argument("scene", help="preset (paper-table1, paper-experiment) or a .toml scene file")
    p.add_argument("-o", "--output", required=True, help="capture file to write (.npz, .h5, .mat, .csv, .i16)")
    p.add_argument("--seed", type=int, default=None, help="seed of the noise (default: fresh entropy)")
    p.add_argument("--measurement-snr-db", type=float, help="override: per-sample SNR of the target beat (dB)")
    p.add_argument("--reference-snr-db", type=float, help="override: per-sample SNR of the reference beat (dB)")
    p.add_argument("--target-air-range", type=float, dest="target_air_range_m",
                     help="override: air range of the (first) target beyond the end face (m)")
    p.add_argument("--mat-version", default="5", choices=("5", "7.3"), help="MATLAB file version for .mat")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")


def _calibrate_options(p: argparse.ArgumentParser) -> None:
    """``calib calibrate``'s arguments."""
    p.add_argument("capture", nargs="?", help="capture file (.npz, .h5, .mat, .csv, .i16)")
    p.add_argument("--joint", nargs="+", metavar="FILE", help="calibrate one coefficient over these captures "
                     "(and the positional one) of one instrument, a distance each")
    add_capture_options(p)
    _add_calibration_options(p)
    p.add_argument("--save", metavar="CAL.json", help="write the calibration record (to apply with 'calib measure')")
    _add_sweep_options(p)


def _measure_options(p: argparse.ArgumentParser) -> None:
    """``calib measure``'s arguments."""
    p.add_argument("captures", nargs="+", help="capture files")
    p.add_argument("--calibration", required=True, metavar="CAL.json", help="record written by 'calibrate --save'")
    add_capture_options(p)
    _add_hint_options(p)
    _add_motion_options(p)
    p.add_argument("--json", action="store_true", help="one JSON object per capture per line on stdout")


def _repeat_options(p: argparse.ArgumentParser) -> None:
    """``calib repeat``'s arguments."""
    p.add_argument("captures", nargs="+", help="capture files of one target, measured repeatedly")
    p.add_argument("--calibration", metavar="CAL.json", help="stored calibration (default: calibrate on the first)")
    add_capture_options(p)
    _add_hint_options(p)
    p.add_argument("--json", action="store_true", help="one JSON object per capture per line, then the summary")


def _compare_options(p: argparse.ArgumentParser) -> None:
    """``calib compare``'s arguments."""
    p.add_argument("capture", help="capture file")
    add_capture_options(p)
    _add_preparation_options(p)
    p.add_argument("--steps", type=int, help="emcee: steps per walker")
    p.add_argument("--no-fwhm", action="store_false", dest="fwhm",
                      help="leave out the FWHM-criterion rows (each costs 24 noise replicates of its search)")
    p.add_argument("--json", action="store_true", help="one JSON object per strategy per line on stdout")


def _batch_options(p: argparse.ArgumentParser) -> None:
    """``calib batch``'s arguments."""
    p.add_argument("paths", nargs="+", help="capture files, directories (their capture files) and globs")
    p.add_argument("--output", required=True, metavar="ROWS.jsonl|.csv",
                     help="one row per capture, written as each finishes")
    p.add_argument("--calibration", metavar="CAL.json", help="measure with this calibration (no search)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, help="local cluster: process workers, one thread each "
                       "(default: the core count)")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="an existing Dask scheduler instead")
    p.add_argument("--keep-going", action="store_true",
                     help="a row for every capture (exit 1 if any failed); default: stop at the first failure")
    p.add_argument("--resume", action="store_true", help="skip captures whose sha256 has a row in the output")
    p.add_argument("--joint", action="store_true", help="one coefficient per instrument (captures grouped by "
                     "reference delay, prepared on the workers, each group searched jointly): a row per instrument")
    add_capture_options(p)
    _add_calibration_options(p, json_option=False)
    _add_sweep_options(p)


def _inspect_options(p: argparse.ArgumentParser) -> None:
    """``calib inspect``'s arguments."""
    p.add_argument("capture", help="capture file of any format")
    add_capture_options(p)


def _convert_options(p: argparse.ArgumentParser) -> None:
    """``calib convert``'s arguments."""
    p.add_argument("input", help="capture file to read")
    p.add_argument("output", help="capture file to write (.npz, .h5, .mat, .csv, .i16)")
    add_capture_options(p)
    p.add_argument("--mat-version", default="5", choices=("5", "7.3"), help="MATLAB file version for .mat")


def _report_options(p: argparse.ArgumentParser) -> None:
    """``calib report``'s arguments."""
    p.add_argument("captures", nargs="+", help="capture files (several: a table of each and repeat statistics)")
    p.add_argument("-o", "--output", required=True, metavar="PAGE.html",
                     help="the page to write (a directory: DIR/index.html)")
    p.add_argument("--instrument", default="", metavar="NAME",
                   help="the instrument calibrated, as the certificate's uncertainty table names it")
    add_capture_options(p)
    _add_calibration_options(p, json_option=False)


def _serve_options(p: argparse.ArgumentParser) -> None:
    """``calib serve``'s arguments."""
    p.add_argument("--host", default="127.0.0.1", help="address to listen on")
    p.add_argument("--port", type=int, default=8000, help="port to listen on")
    _add_registry_options(p)
    p.add_argument("--max-upload-mb", type=float, default=1024, help="largest capture upload accepted (MiB)")
    jobs_on = p.add_mutually_exclusive_group()
    jobs_on.add_argument("--workers", type=int, help="jobs on this many spawned worker processes (default: the "
                         "core count)")
    jobs_on.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="jobs on an existing Dask scheduler's "
                         "workers instead (they must see --data-dir)")
    p.add_argument("--drain-s", type=float, default=60.0, help="on SIGTERM, how long running jobs are waited "
                     "for (what is left runs again at the next start)")
    add_max_samples(p)
    p.add_argument("--decode-memory-mb", type=float, default=2048, help="memory an upload's decoding may take in "
                   "its worker process (MiB); a file that needs more is refused with 413")
    p.add_argument("--root-path", default="", metavar="PATH", help="the path a reverse proxy serves the service "
                   "under (/calib): the schema, /docs and the dashboard's requests use it")
    p.add_argument("--allowed-host", action="append", dest="allowed_hosts", metavar="HOST", help="a Host header "
                   "to answer (repeat; others get 400); default: localhost and the loopback addresses when "
                   "--host is a loopback address, any host otherwise")
    p.add_argument("--log-format", choices=("json", "text"), default="json", help="the server's log lines: one "
                   "JSON object each (request id, route, status, latency, token id; job lifecycle), or text")
    p.add_argument("--body-idle-s", type=float, default=30.0, help="how long a request's body may pause between "
                   "two chunks before it is answered 408 (s)")
    p.add_argument("--lease-s", type=float, default=30.0, help="how long this server's hold on a running job lasts "
                   "unless renewed: on a shared PostgreSQL registry another replica takes a dead server's jobs "
                   "after it (s)")
    p.add_argument("--queue-per-token", type=_whole, default=100, metavar="N", help="jobs one token may have "
                   "queued or running; one more is refused with 429 and Retry-After")


def _token_options(p: argparse.ArgumentParser) -> None:
    """``calib token``'s arguments."""
    tokens = p.add_subparsers(dest="token_command", required=True, parser_class=_Parser)
    new = tokens.add_parser("create", formatter_class=_Help, help="a new token, printed as the last line of stdout")
    _add_registry_options(new)
    new.add_argument("--name", required=True, help="who or what holds it (a person, a lab script)")
    new.add_argument("--role", required=True, metavar="read|calibrate|admin",
                     help="read: GET; calibrate: also upload and start jobs; admin: also manage tokens")
    listing = tokens.add_parser("list", formatter_class=_Help, help="every token (never a secret)")
    _add_registry_options(listing)
    listing.add_argument("--json", action="store_true", help="one JSON object per token per line on stdout")
    revoke = tokens.add_parser("revoke", formatter_class=_Help, help="revoke a token (it stays listed)")
    _add_registry_options(revoke)
    revoke.add_argument("id", help="the token's id (the part before the '.')")


def _submit_options(p: argparse.ArgumentParser) -> None:
    """``calib submit``'s arguments."""
    import estimators

    p.add_argument("capture", help="capture file (.npz, .h5, .mat, .csv, .i16)")
    p.add_argument("--server", required=True, metavar="URL", help="the service: http://HOST:PORT")
    p.add_argument("--token", help="a token with the role calibrate ('calib token create'); default: the "
                     f"environment variable {TOKEN_VARIABLE}, which keeps it out of process lists")
    p.add_argument("--instrument", required=True, metavar="ID", help="the instrument the capture is of")
    add_capture_options(p)
    p.add_argument("--method", default="sweep", type=_choice("method", estimators.METHODS),
                     choices=estimators.METHODS, help="search strategy")
    p.add_argument("--options", type=_json_object, default={}, metavar="JSON",
                     help="the calibration's other options, a JSON object of calib calibrate's keyword names: "
                          "'{\"points\": 5}', '{\"bounds\": [[1e-11, 4e-11]], \"order\": 1}'")
    p.add_argument("--wait", action="store_true", help="wait for the calibration and print its record "
                     "(default: print the job's id and return)")
    p.add_argument("--timeout", type=float, default=600.0, metavar="S", help="--wait: how long to wait (s)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout: the calibration record "
                     "with --wait, else the job's record")


def _demo_options(p: argparse.ArgumentParser) -> None:
    """``calib demo``'s arguments."""
    p.add_argument("--scene", default="paper-table1", help="preset or .toml scene")
    p.add_argument("--seed", type=int, default=0, help="noise seed, for scenes with noise")
    _add_calibration_options(p)


def add_capture_options(p: argparse.ArgumentParser) -> None:
    """The mapping and reading options (:data:`calib.io.reading.OPTIONS`, the table the service's upload
    parameters are parsed by too) on a parser, each value parsed by :func:`calib.io.reading.parse_value`."""
    g = p.add_argument_group("reading the capture (what a calibration saved with --save remembers)")
    for option in OPTIONS:
        g.add_argument(f"--{option.flag}", dest=option.name, type=_parsed(option), choices=option.choices,
                       metavar=option.metavar, help=option.help)
    add_max_samples(g)


def add_max_samples(p: Any) -> None:
    """``--max-samples``: the longest channel a file may hold, refused from its headers before decoding."""
    p.add_argument("--max-samples", type=_whole, default=MAX_SAMPLES, metavar="N",
                   help=f"refuse a capture whose channel holds more than N samples, from the file's own "
                        f"headers before any sample is decoded (default {MAX_SAMPLES:,}: four times the paper's 2 s "
                        "at 8 MHz)")


def _whole(text: str) -> int:
    """An argparse ``type``: a whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a whole number >= 1, not {text[:40]!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"a whole number >= 1, not {value}")
    return value


def _parsed(option: Option) -> Callable[[str], Any]:
    """An argparse ``type`` for ``option``: :func:`calib.io.reading.parse_value`, its message argparse's own."""
    def parse(text: str) -> Any:
        try:
            return parse_value(option, text)
        except OptionError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    parse.__name__ = option.kind.__name__
    return parse


def _json_object(value: str) -> dict:
    """``--options``: a JSON object."""
    import json

    try:
        options = json.loads(value)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"not JSON ({exc.msg} at character {exc.pos})") from None
    if not isinstance(options, dict):
        raise argparse.ArgumentTypeError(f"a JSON object ({{\"points\": 5}}), not {type(options).__name__}")
    return options


def _add_registry_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data-dir", required=True, metavar="DIR", help="the service's directory: its SQLite registry "
                   "(DIR/registry.sqlite) and its captures (DIR/captures)")
    p.add_argument("--database", metavar="URL", help="an SQLAlchemy URL for the registry instead "
                   "(postgresql://user@host/db); default $CALIB_DATABASE_URL, or the first line of the file "
                   "$CALIB_DATABASE_URL_FILE (so that a password stays out of the process list)")


def _add_hint_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fiber-range", type=float, dest="fiber_range_m", help="hint: end-face range (m)")
    p.add_argument("--target-range", type=float, dest="target_range_m",
                   help="hint: target range on the reference-resampled axis, fibre included (m)")


ESTIMATOR_OPTIONS = {  # command-line flag -> estimator option
    "points": "points", "finish": "finish", "algorithm": "algorithm", "maxeval": "maxeval", "solver": "solver",
    "walkers": "walkers", "steps": "steps", "mcmc_seed": "seed",
}


FINISHES = ("brent", "nlopt", "optimistix", "none")


def _sweeps(value: str) -> str | int:
    """``--sweeps``: ``auto`` or a whole number >= 1 (refused at parsing, before any capture is read)."""
    if value == "auto":
        return value
    try:
        count = int(value)
    except ValueError:
        count = 0
    if count < 1:
        raise argparse.ArgumentTypeError(f"'auto' or a number of sweeps >= 1, not {value!r}")
    return count


def _add_sweep_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sweeps", default="auto", type=_sweeps, metavar="auto|N",
                   help="sweeps in a record: 'auto' finds them from the reference (turns of a triangle, fly-backs of "
                        "a sawtooth) and calibrates them jointly; N: the first N; 1: the record is one sweep, "
                        "no looking")
    p.add_argument("--sweep-index", type=int, metavar="I", help="calibrate sweep I (from 0) of the record alone")
    _add_motion_options(p)


def _add_motion_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--wavelength", type=float, dest="wavelength_m", metavar="M",
                   help="the laser's wavelength at the first sweep's start (m, e.g. 1.55e-6): a record of up- and "
                        "down-sweeps then gives the target's velocity in m/s (without it, its Doppler shift in Hz); "
                        "default: the capture's wavelength_m")
    p.add_argument("--target-velocity", type=float, dest="target_velocity_m_per_s", metavar="V",
                   help="the target's velocity during the capture, known from outside (m/s, positive receding): a "
                        "single sweep's distance moves by nu0/mu V (hundreds of seconds), which is taken out, and its "
                        "coefficient by the chirp V puts on the sweep; a triangle's fit takes it as a prior (needs "
                        "the wavelength)")
    p.add_argument("--target-velocity-std", type=float, dest="target_velocity_std_m_per_s", metavar="S",
                   help="standard uncertainty of that velocity (m/s; alone: a target at rest to within S): joins the "
                        "uncertainty budget with c = -nu0/mu")


def _add_calibration_options(p: argparse.ArgumentParser, *, json_option: bool = True) -> None:
    import dataclasses

    import estimators
    from estimators.nlopt import ALGORITHMS, DEFAULT_ALGORITHMS, MAXEVAL_GLOBAL, MAXEVAL_LOCAL
    from estimators.optimistix import SOLVERS
    from estimators.sweep import default_finish

    emcee = {f.name: f.default for f in dataclasses.fields(estimators.Emcee)}
    solver = {f.name: f.default for f in dataclasses.fields(estimators.Optimistix)}["solver"]

    p.add_argument("--method", default="sweep", type=_choice("method", estimators.METHODS),
                   choices=estimators.METHODS, help="search strategy")
    p.add_argument("--points", type=int, help="sweep: grid points (5: the paper's sweep; default dense)")
    p.add_argument("--finish", type=_choice("finish", FINISHES), choices=FINISHES,
                   help=f"sweep: local strategy that polishes the best point (default nlopt's "
                        f"{cast('NLopt', default_finish(1)).algorithm}; its {DEFAULT_ALGORITHMS[2]} along the k-k2 "
                        "ridge for --order 2)")
    p.add_argument("--algorithm", type=_choice("nlopt algorithm", ALGORITHMS), choices=ALGORITHMS,
                   help=f"nlopt: the algorithm (default {DEFAULT_ALGORITHMS[1]}; {DEFAULT_ALGORITHMS[2]} for "
                        "--order 2)")
    p.add_argument("--maxeval", type=int,
                   help=f"nlopt: evaluation budget (default {MAXEVAL_LOCAL}; {MAXEVAL_GLOBAL} for GN_DIRECT_L)")
    p.add_argument("--solver", type=_choice("optimistix solver", SOLVERS), choices=SOLVERS,
                   help=f"optimistix: the solver (default {solver})")
    p.add_argument("--walkers", type=int, help=f"emcee: walkers (default {emcee['walkers']})")
    p.add_argument("--steps", type=int, help=f"emcee: steps per walker (default {emcee['steps']})")
    p.add_argument("--mcmc-seed", type=int, dest="mcmc_seed",
                   help=f"emcee: seed of the sampler (default {emcee['seed']})")
    _add_preparation_options(p)
    if json_option:
        p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        p.add_argument("-o", "--output", help="also write the JSON record to this file (atomically)")


def _fibre_name(value: str) -> str:
    from calib.core.fibres import fibre

    try:
        return fibre(value).name
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _add_preparation_options(p: argparse.ArgumentParser) -> None:
    from calib.core.fibres import FIBRES
    from calib.dsp.spectrum import WINDOWS
    from calib.pipeline.compensation import CLOCKS
    from calib.pipeline.objective import CRITERIA

    p.add_argument("--bounds", type=float, nargs="+", metavar="X",
                   help="search bounds: LO HI for k, or LO HI LO2 HI2 with --order 2 (default from physics)")
    p.add_argument("--order", type=int, choices=(1, 2),
                   help="coefficients to search (2: third-order dispersion; default: the data choose, by a "
                        "likelihood-ratio test)")
    p.add_argument("--fiber", metavar="NAME", type=_fibre_name,
                   help="the reference fibre's type in the fibre table (" + ", ".join(FIBRES) + "): its datasheet "
                        "tolerances become priors on k and k2, and a coefficient outside them a warning")
    p.add_argument("--criterion", default="amplitude", choices=CRITERIA,
                   help="what a coefficient is judged by: the compensated peak's amplitude (the paper's peak "
                        "variation; closed-form uncertainty) or its FWHM (uncertainty from 24 noise replicates: "
                        "~25x the search time; sweep, brent and nlopt)")
    p.add_argument("--clock", default="auto", choices=("auto",) + CLOCKS,
                   help="modulated clock: auto (synthetic when the end face is a tone, else end-face), synthetic "
                        "(the fitted end-face tone, the paper's Discussion) or end-face (the paper's main method)")
    p.add_argument("--density", type=float, help="synthetic clock density (half cycles per sample)")
    p.add_argument("--window", default="rectangular", type=_choice("window", WINDOWS), choices=WINDOWS,
                   help="spectral window (rectangular, as the paper)")
    _add_hint_options(p)
    p.add_argument("--half-width", type=float, dest="half_width_bins", help="band-pass half width (bins)")
    p.add_argument("--reference-delay-std", type=float, default=0.0, dest="reference_delay_std_s",
                   help="standard uncertainty of tau_ref (s): a systematic part of every distance, which is "
                        "proportional to tau_ref")
    p.add_argument("--channel-skew", type=float, default=0.0, dest="channel_skew_s", metavar="S",
                   help="known lag of the measurement channel behind the reference (s; a cable, a filter's "
                        "latency), taken out before resampling and stored in the calibration file; one capture "
                        "cannot see it")
    p.add_argument("--channel-skew-std", type=float, default=0.0, dest="channel_skew_std_s", metavar="S",
                   help="standard uncertainty of that lag (s): its effect on the distance is measured (the capture "
                        "calibrated once more with the skew moved by S) and joins the uncertainty budget")
    p.add_argument("--peak-map", metavar="CAL.json",
                   help="a stored calibration of the same instrument: its end face is matched first (its fibre does "
                        "not move), the roles listed with the match")


SUBMIT = ("Upload a capture to a calibration service and start its calibration (a job). The token may come from the "
          f"environment variable {TOKEN_VARIABLE} instead of --token, so that it appears in no process list. Exit "
          "status with --wait: 0 the calibration succeeded, 1 it ran but did not (its status says why) or the job "
          "failed, 2 a request refused (the server's message) or no server answering.")
SUBCOMMANDS: tuple[tuple[str, Callable[[argparse.ArgumentParser], None], str, str | None], ...] = (
    ("simulate", _simulate_options, "simulate a scene (preset name or TOML file) into a capture", None),
    ("calibrate", _calibrate_options,
     "find the dispersion coefficient of a capture and the target distance", None),
    ("measure", _measure_options, "distances of captures with a stored calibration (no search)", None),
    ("repeat", _repeat_options,
     "repeatability: distances before and after compensation, their mean and std", None),
    ("compare", _compare_options, "run every search strategy on one capture: speed, result, uncertainty", None),
    ("batch", _batch_options,
     "calibrate (or measure, with --calibration) many captures on Dask, a row each", None),
    ("inspect", _inspect_options, "what a capture file holds, and what the tool would read from it", None),
    ("convert", _convert_options, "convert a capture between formats (by suffix)", None),
    ("report", _report_options, "one self-contained HTML page of a calibration (figures embedded)", None),
    ("serve", _serve_options,
     "the calibration service: an HTTP API on a registry of captures (FastAPI, uvicorn)", None),
    ("token", _token_options, "the service's API tokens: create (shown once), list, revoke", None),
    ("submit", _submit_options,
     "upload a capture to a calibration service (calib serve) and calibrate it there", SUBMIT),
    ("demo", _demo_options, "simulate the paper's Table-1 scene at full size and calibrate it", None),
)
"""Each subcommand: its name, what adds its arguments, its help and its description (``None``: the help), in
``calib --help``'s order."""
