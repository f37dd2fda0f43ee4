"""Command line: ``calib simulate|calibrate|measure|repeat|compare|convert|report|demo|serve|token|submit``.

The parser and the dispatch only: each command calls the library
(:mod:`calib.calibration`, :mod:`calib.workflows`, :mod:`calib.calfile`) and
prints what :mod:`calib.render` makes of the result.

Exit status: 0 success, 1 calibration not successful (the status says why),
2 bad input or usage (one line on stderr, no traceback), 70 internal error.
With ``--json`` stdout holds exactly one JSON object per record; everything
else goes to stderr.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from .errors import InputError, check_choice
from .client import TOKEN_VARIABLE
from .layout import add_capture_options, reading_options

EXIT_OK, EXIT_UNSUCCESSFUL, EXIT_USAGE, EXIT_INTERNAL = 0, 1, 2, 70


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        raise InputError(f"{message} (see '{self.prog} --help')")


class _Help(argparse.HelpFormatter):
    """Help with each option's default, where it has one."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if default is not None and default is not False and default is not argparse.SUPPRESS \
                and "%(default)" not in text and action.option_strings:
            text += " (default: %(default)s)"
        return text


def _choice(what: str, choices):
    """An argparse ``type`` that refuses a value outside ``choices`` with the library's own message."""
    def check(value: str) -> str:
        try:
            check_choice(value, choices, what)
        except InputError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return value
    return check


def build_parser() -> argparse.ArgumentParser:
    import estimators

    from . import __version__

    parser = _Parser(prog="calib", description=__doc__.splitlines()[0], formatter_class=_Help)
    parser.add_argument("--version", action="version", version=f"fmcw-calib {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    noise = common.add_mutually_exclusive_group()
    noise.add_argument("-q", "--quiet", action="store_true", help="no progress bars or logs on stderr (errors only)")
    noise.add_argument("-v", "--verbose", action="store_true", help="log each stage's timing on stderr")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def command(name, **kwargs):
        return sub.add_parser(name, parents=[common], formatter_class=_Help, **kwargs)

    sim = command("simulate", help="simulate a scene (preset name or TOML file) into a capture")
    sim.add_argument("scene", help="preset (paper-table1, paper-experiment) or a .toml scene file")
    sim.add_argument("-o", "--output", required=True, help="capture file to write (.npz, .h5, .mat, .csv, .i16)")
    sim.add_argument("--seed", type=int, default=None, help="seed of the noise (default: fresh entropy)")
    sim.add_argument("--measurement-snr-db", type=float, help="override: per-sample SNR of the target beat (dB)")
    sim.add_argument("--reference-snr-db", type=float, help="override: per-sample SNR of the reference beat (dB)")
    sim.add_argument("--target-air-range", type=float, dest="target_air_range_m",
                     help="override: air range of the (first) target beyond the end face (m)")
    sim.add_argument("--mat-version", default="5", choices=("5", "7.3"), help="MATLAB file version for .mat")
    sim.add_argument("--json", action="store_true", help="print a JSON summary on stdout")

    cal = command("calibrate", help="find the dispersion coefficient of a capture and the target distance")
    cal.add_argument("capture", nargs="?", help="capture file (.npz, .h5, .mat, .csv, .i16)")
    cal.add_argument("--joint", nargs="+", metavar="FILE", help="calibrate one coefficient over these captures "
                     "(and the positional one) of one instrument, a distance each")
    add_capture_options(cal)
    _add_calibration_options(cal)
    cal.add_argument("--save", metavar="CAL.json", help="write the calibration record (to apply with 'calib measure')")
    _add_sweep_options(cal)

    mea = command("measure", help="distances of captures with a stored calibration (no search)")
    mea.add_argument("captures", nargs="+", help="capture files")
    mea.add_argument("--calibration", required=True, metavar="CAL.json", help="record written by 'calibrate --save'")
    add_capture_options(mea)
    _add_hint_options(mea)
    mea.add_argument("--json", action="store_true", help="one JSON object per capture per line on stdout")

    rep = command("repeat", help="repeatability: distances before and after compensation, their mean and std")
    rep.add_argument("captures", nargs="+", help="capture files of one target, measured repeatedly")
    rep.add_argument("--calibration", metavar="CAL.json", help="stored calibration (default: calibrate on the first)")
    add_capture_options(rep)
    _add_hint_options(rep)
    rep.add_argument("--json", action="store_true", help="one JSON object per capture per line, then the summary")

    cmp_ = command("compare", help="run every search strategy on one capture: speed, result, uncertainty")
    cmp_.add_argument("capture", help="capture file")
    add_capture_options(cmp_)
    _add_preparation_options(cmp_)
    cmp_.add_argument("--steps", type=int, help="emcee: steps per walker")
    cmp_.add_argument("--no-fwhm", action="store_false", dest="fwhm",
                      help="leave out the FWHM-criterion rows (each costs 24 noise replicates of its search)")
    cmp_.add_argument("--json", action="store_true", help="one JSON object per strategy per line on stdout")

    bat = command("batch", help="calibrate (or measure, with --calibration) many captures on Dask, a row each")
    bat.add_argument("paths", nargs="+", help="capture files, directories (their capture files) and globs")
    bat.add_argument("--output", required=True, metavar="ROWS.jsonl|.csv",
                     help="one row per capture, written as each finishes")
    bat.add_argument("--calibration", metavar="CAL.json", help="measure with this calibration (no search)")
    where = bat.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, help="local cluster: process workers, one thread each "
                       "(default: the core count)")
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="an existing Dask scheduler instead")
    bat.add_argument("--keep-going", action="store_true",
                     help="a row for every capture (exit 1 if any failed); default: stop at the first failure")
    bat.add_argument("--resume", action="store_true", help="skip captures whose sha256 has a row in the output")
    bat.add_argument("--joint", action="store_true", help="one coefficient per instrument (captures grouped by "
                     "reference delay, prepared on the workers, each group searched jointly): a row per instrument")
    add_capture_options(bat)
    _add_calibration_options(bat, json_option=False)
    _add_sweep_options(bat)

    ins = command("inspect", help="what a capture file holds, and what the tool would read from it")
    ins.add_argument("capture", help="capture file of any format")
    add_capture_options(ins)

    con = command("convert", help="convert a capture between formats (by suffix)")
    con.add_argument("input", help="capture file to read")
    con.add_argument("output", help="capture file to write (.npz, .h5, .mat, .csv, .i16)")
    add_capture_options(con)
    con.add_argument("--mat-version", default="5", choices=("5", "7.3"), help="MATLAB file version for .mat")

    rpt = command("report", help="one self-contained HTML page of a calibration (figures embedded)")
    rpt.add_argument("captures", nargs="+", help="capture files (several: a table of each and repeat statistics)")
    rpt.add_argument("-o", "--output", required=True, metavar="PAGE.html",
                     help="the page to write (a directory: DIR/index.html)")
    add_capture_options(rpt)
    _add_calibration_options(rpt, json_option=False)

    srv = command("serve", help="the calibration service: an HTTP API on a registry of captures (FastAPI, uvicorn)")
    srv.add_argument("--host", default="127.0.0.1", help="address to listen on")
    srv.add_argument("--port", type=int, default=8000, help="port to listen on")
    _add_registry_options(srv)
    srv.add_argument("--max-upload-mb", type=float, default=1024, help="largest capture upload accepted (MiB)")
    jobs_on = srv.add_mutually_exclusive_group()
    jobs_on.add_argument("--workers", type=int, help="jobs on this many spawned worker processes (default: the "
                         "core count)")
    jobs_on.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="jobs on an existing Dask scheduler's "
                         "workers instead (they must see --data-dir)")
    srv.add_argument("--drain-s", type=float, default=60.0, help="on SIGTERM, how long running jobs are waited "
                     "for (what is left runs again at the next start)")

    tok = command("token", help="the service's API tokens: create (shown once), list, revoke")
    tokens = tok.add_subparsers(dest="token_command", required=True, parser_class=_Parser)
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

    sbm = command("submit", help="upload a capture to a calibration service (calib serve) and calibrate it there",
                  description="Upload a capture to a calibration service and start its calibration (a job). The "
                              f"token may come from the environment variable {TOKEN_VARIABLE} instead of --token, "
                              "so that it appears in no process list. Exit status with --wait: 0 the calibration "
                              "succeeded, 1 it ran but did not (its status says why) or the job failed, 2 a "
                              "request refused (the server's message) or no server answering.")
    sbm.add_argument("capture", help="capture file (.npz, .h5, .mat, .csv, .i16)")
    sbm.add_argument("--server", required=True, metavar="URL", help="the service: http://HOST:PORT")
    sbm.add_argument("--token", help="a token with the role calibrate ('calib token create'); default: the "
                     f"environment variable {TOKEN_VARIABLE}, which keeps it out of process lists")
    sbm.add_argument("--instrument", required=True, metavar="ID", help="the instrument the capture is of")
    add_capture_options(sbm)
    sbm.add_argument("--method", default="sweep", type=_choice("method", estimators.METHODS),
                     choices=estimators.METHODS, help="search strategy")
    sbm.add_argument("--options", type=_json_object, default={}, metavar="JSON",
                     help="the calibration's other options, a JSON object of calib calibrate's keyword names: "
                          "'{\"points\": 5}', '{\"bounds\": [[1e-11, 4e-11]], \"order\": 1}'")
    sbm.add_argument("--wait", action="store_true", help="wait for the calibration and print its record "
                     "(default: print the job's id and return)")
    sbm.add_argument("--timeout", type=float, default=600.0, metavar="S", help="--wait: how long to wait (s)")
    sbm.add_argument("--json", action="store_true", help="print one JSON object on stdout: the calibration record "
                     "with --wait, else the job's record")

    demo = command("demo", help="simulate the paper's Table-1 scene at full size and calibrate it")
    demo.add_argument("--scene", default="paper-table1", help="preset or .toml scene")
    demo.add_argument("--seed", type=int, default=0, help="noise seed, for scenes with noise")
    _add_calibration_options(demo)
    return parser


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


def _add_registry_options(p):
    p.add_argument("--data-dir", required=True, metavar="DIR", help="the service's directory: its SQLite registry "
                   "(DIR/registry.sqlite) and its captures (DIR/captures)")
    p.add_argument("--database", metavar="URL", help="an SQLAlchemy URL for the registry instead "
                   "(postgresql://user@host/db)")


def _add_hint_options(p):
    p.add_argument("--fiber-range", type=float, dest="fiber_range_m", help="hint: end-face range (m)")
    p.add_argument("--target-range", type=float, dest="target_range_m",
                   help="hint: target range on the reference-resampled axis, fibre included (m)")


ESTIMATOR_OPTIONS = {  # command-line flag -> estimator option
    "points": "points", "finish": "finish", "algorithm": "algorithm", "maxeval": "maxeval", "solver": "solver",
    "walkers": "walkers", "steps": "steps", "mcmc_seed": "seed",
}
FINISHES = ("brent", "nlopt", "optimistix", "none")


def _sweeps(value: str):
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


def _add_sweep_options(p):
    p.add_argument("--sweeps", default="auto", type=_sweeps, metavar="auto|N",
                   help="sweeps in a record: 'auto' finds them from the reference (turns of a triangle, fly-backs of "
                        "a sawtooth) and calibrates them jointly; N: the first N; 1: the record is one sweep, "
                        "no looking")
    p.add_argument("--sweep-index", type=int, metavar="I", help="calibrate sweep I (from 0) of the record alone")


def _add_calibration_options(p, *, json_option: bool = True):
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
                        f"{default_finish(1).algorithm}; its {DEFAULT_ALGORITHMS[2]} along the k-k2 ridge for --order 2)")
    p.add_argument("--algorithm", type=_choice("nlopt algorithm", ALGORITHMS), choices=ALGORITHMS,
                   help=f"nlopt: the algorithm (default {DEFAULT_ALGORITHMS[1]}; {DEFAULT_ALGORITHMS[2]} for --order 2)")
    p.add_argument("--maxeval", type=int,
                   help=f"nlopt: evaluation budget (default {MAXEVAL_LOCAL}; {MAXEVAL_GLOBAL} for GN_DIRECT_L)")
    p.add_argument("--solver", type=_choice("optimistix solver", SOLVERS), choices=SOLVERS,
                   help=f"optimistix: the solver (default {solver})")
    p.add_argument("--walkers", type=int, help=f"emcee: walkers (default {emcee['walkers']})")
    p.add_argument("--steps", type=int, help=f"emcee: steps per walker (default {emcee['steps']})")
    p.add_argument("--mcmc-seed", type=int, dest="mcmc_seed", help=f"emcee: seed of the sampler (default {emcee['seed']})")
    _add_preparation_options(p)
    if json_option:
        p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        p.add_argument("-o", "--output", help="also write the JSON record to this file (atomically)")


def _add_preparation_options(p):
    from .compensation import CLOCKS
    from .objective import CRITERIA
    from .spectrum import WINDOWS

    p.add_argument("--bounds", type=float, nargs="+", metavar="X",
                   help="search bounds: LO HI for k, or LO HI LO2 HI2 with --order 2 (default from physics)")
    p.add_argument("--order", type=int, choices=(1, 2),
                   help="coefficients to search (2: third-order dispersion; default: the data choose, by a "
                        "likelihood-ratio test)")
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


def main(argv=None) -> int:
    from .progress import configure

    try:
        args = build_parser().parse_args(argv)
        configure(quiet=args.quiet, verbose=args.verbose)
        commands = {"simulate": _simulate, "calibrate": _calibrate, "measure": _measure, "repeat": _repeat,
                    "compare": _compare, "batch": _batch, "inspect": _inspect, "convert": _convert, "report": _report, "demo": _demo,
                    "serve": _serve, "token": _token, "submit": _submit}
        return commands[args.command](args)
    except InputError as exc:
        print(f"calib: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"calib: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return EXIT_USAGE
    except MemoryError:
        print("calib: error: out of memory: the capture is too large for this machine", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("calib: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: say so in one line, traceback on request
        if os.environ.get("CALIB_DEBUG"):
            raise
        print(f"calib: internal error: {type(exc).__name__}: {exc} (set CALIB_DEBUG=1 for the traceback)",
              file=sys.stderr)
        return EXIT_INTERNAL


# -- helpers shared by the commands ------------------------------------------------------

def _load(path, args, calibration=None):
    from .formats import load_capture
    from .progress import log

    layout, options, origins = reading_options(args, calibration)
    start = time.perf_counter()
    capture = load_capture(path, layout=layout, origins=origins, **options)
    log(f"{path}: {capture.n_samples:,} samples a channel loaded in {time.perf_counter() - start:.2f} s")
    return capture, time.perf_counter() - start


def _preparation_kwargs(args) -> dict:
    return dict(clock=args.clock, density=args.density, window=args.window, fiber_range_m=args.fiber_range_m,
                target_range_m=args.target_range_m, half_width_bins=args.half_width_bins,
                reference_delay_std_s=args.reference_delay_std_s)


def _hints(args) -> dict:
    return dict(fiber_range_m=args.fiber_range_m, target_range_m=args.target_range_m)


def _loader(args, calibration=None):
    """``load(path)`` with the command's format options, for the workflows that load one capture at a time."""
    return lambda path: _load(path, args, calibration)[0]


def _bounds(args):
    if args.bounds is None:
        return None
    values = list(args.bounds)
    if len(values) not in (2, 4):
        raise InputError(f"--bounds takes 2 numbers (LO HI) or 4 with --order 2, got {len(values)}")
    return [tuple(values[i:i + 2]) for i in range(0, len(values), 2)]


def _estimator_options(args) -> dict:
    return {option: getattr(args, flag) for flag, option in ESTIMATOR_OPTIONS.items()
            if getattr(args, flag, None) is not None}


def _calibration_kwargs(args) -> dict:
    return dict(method=args.method, bounds=_bounds(args), order=args.order, criterion=args.criterion,
                **_preparation_kwargs(args), **_estimator_options(args))


def _record_kwargs(args) -> dict:
    """:func:`calib.sweeps.calibrate_record`'s: the calibration's and the sweeps'."""
    return dict(_calibration_kwargs(args), sweeps=getattr(args, "sweeps", "auto"),
                sweep_index=getattr(args, "sweep_index", None))


def _print_json(record: dict) -> None:
    from .fileio import dumps

    sys.stdout.write(dumps(record) + "\n")
    sys.stdout.flush()


def _write_output(args, record: dict) -> None:
    if getattr(args, "output", None):
        from .fileio import write_json

        write_json(args.output, record)


def _said(message: str) -> None:
    """A note on stderr ("wrote X"); ``-q`` silences it."""
    from .progress import enabled_notes

    if enabled_notes():
        print(message, file=sys.stderr)


# -- the commands ------------------------------------------------------------------------

def _simulate(args) -> int:
    from .formats import save_capture
    from .scene import load_scene
    from .simulate import simulate

    scene = load_scene(args.scene).with_overrides(measurement_snr_db=args.measurement_snr_db,
                                                  reference_snr_db=args.reference_snr_db,
                                                  target_air_range_m=args.target_air_range_m)
    start = time.perf_counter()
    capture = simulate(scene, rng=args.seed)
    path = save_capture(capture, args.output, mat_version=args.mat_version)
    summary = {"output": str(path), "scene": scene.name, "samples": capture.n_samples, "fs": capture.fs,
               "reference_delay_s": capture.reference_delay_s, "elapsed_s": time.perf_counter() - start,
               "truth": scene.truth()}
    if args.json:
        _print_json(summary)
    else:
        _said(f"wrote {path}: {capture.n_samples:,} samples a channel at {capture.fs / 1e6:g} MHz "
              f"({summary['elapsed_s']:.2f} s)")
    return EXIT_OK


def _calibrate_joint(args) -> int:
    from .joint import calibrate_joint

    paths = ([args.capture] if args.capture else []) + list(args.joint)
    if args.save:
        raise InputError("--save stores one capture's calibration; a joint calibration's record is its --json")
    captures = [_load(path, args)[0] for path in paths]
    result = calibrate_joint(captures, labels=[str(p) for p in paths], order=args.order, bounds=_bounds(args),
                             **_preparation_kwargs(args))
    record = result.to_dict()
    _write_output(args, record)
    if args.json:
        _print_json(record)
    else:
        lines = [f"joint calibration over {len(paths)} captures: {result.message}",
                 f"coefficient  k = {result.coefficient:.6e} ± {result.coefficient_std:.2e} (order {result.order})"]
        if result.order == 2:
            lines.append(f"             k2 = {result.coefficient2:.6e} ± {result.coefficient2_std:.2e}")
        lines.append(f"{'capture':40}{'distance (m)':>16}{'std (um)':>12}{'FWHM (um)':>12}")
        lines += [f"{c['file'][-40:]:40}{c['distance_m']:16.7f}{c['distance_std_m'] * 1e6:12.3f}"
                  f"{c['fwhm_m'] * 1e6:12.2f}" for c in result.captures]
        print("\n".join(lines))
    return EXIT_OK if result.success else EXIT_UNSUCCESSFUL


def _calibrate(args) -> int:
    import estimators

    if args.joint:
        return _calibrate_joint(args)
    if not args.capture:
        raise InputError("calibrate needs a capture file (or --joint FILE...)")

    from .progress import log
    from .render import timings_text
    from .sweeps import SweepsResult, calibrate_record

    estimators.get(args.method, **_estimator_options(args))  # fail fast, before loading
    start = time.perf_counter()
    capture, loaded = _load(args.capture, args)
    result = calibrate_record(capture, **_record_kwargs(args))
    header = (f"{args.capture}: {capture.n_samples:,} samples at {capture.fs / 1e6:g} MHz, "
              f"tau_ref {capture.reference_delay_s * 1e9:.6g} ns")
    if isinstance(result, SweepsResult):
        record = dict(result.to_dict(), capture=str(args.capture))
    else:
        result = result.replace(elapsed_s=time.perf_counter() - start, timings_s=dict(result.timings_s, load=loaded))
        log(timings_text(result))
        record = dict(result.to_dict(), capture=str(args.capture))
    if args.save:
        from .calfile import Calibration

        layout, options, _ = reading_options(args)
        Calibration.from_result(result, capture, source=args.capture, settings=_estimator_options(args),
                                window=args.window, density=args.density,
                                reference_delay_std_s=args.reference_delay_std_s,
                                input_layout=layout.record(), input_options=options).save(args.save)
        record["calibration_file"] = str(args.save)
    _write_output(args, record)
    if args.json:
        _print_json(record)
    else:
        print(result.summary(header))
    return EXIT_OK if result.success else EXIT_UNSUCCESSFUL


def _compare(args) -> int:
    from .calibration import prepare
    from .render import COMPARE_HEADER, compare_row
    from .workflows import compare

    capture, _ = _load(args.capture, args)
    start = time.perf_counter()
    prepared = prepare(capture, **_preparation_kwargs(args))
    prepare_s = time.perf_counter() - start
    if not args.json:
        _said(f"{args.capture}: prepared in {prepare_s:.2f} s (stages shared by every strategy below)")
        print(COMPARE_HEADER)
    worst = EXIT_OK
    for label, result in compare(prepared, order=args.order, bounds=_bounds(args), steps=args.steps,
                                 fwhm=args.fwhm):
        if not result.success:
            worst = EXIT_UNSUCCESSFUL
        if args.json:
            _print_json(dict(result.to_dict(), label=label, capture=str(args.capture), prepare_s=prepare_s))
        else:
            print(compare_row(label, result))
    return worst


def _measure(args) -> int:
    from .calfile import Calibration
    from .render import measure_table
    from .workflows import apply_to_files

    calibration = Calibration.load(args.calibration)
    records = []
    for path, result in apply_to_files(calibration, args.captures, load=_loader(args, calibration),
                                       **_hints(args)):
        record = dict(result.to_dict(), capture=str(path), calibration=str(args.calibration))
        records.append(record)
        if args.json:
            _print_json(record)
    if not args.json:
        print(measure_table(records))
    return EXIT_OK


def _repeat(args) -> int:
    from .calfile import Calibration
    from .calibration import calibrate
    from .render import repeat_table
    from .workflows import repeat_rows, repeat_summary

    first = None
    if args.calibration:
        calibration = Calibration.load(args.calibration)
    else:
        first = _load(args.captures[0], args)[0]
        calibration = Calibration.from_result(calibrate(first, **_hints(args)), first)
    rows = repeat_rows(calibration, args.captures, load=_loader(args, calibration if args.calibration else None),
                       first=first, **_hints(args))
    summary = repeat_summary(rows, coefficient=calibration.coefficient,
                             calibrated_on=args.calibration or str(args.captures[0]))
    if args.json:
        for r in rows:
            _print_json(r)
        _print_json({"summary": summary})
    else:
        print(repeat_table(rows, summary))
    return EXIT_OK


def _batch(args) -> int:
    from .batches import RowWriter, batch_spec, done_digests, expand, run_batch
    from .calfile import Calibration, sha256

    files = expand(args.paths)
    calibration = Calibration.load(args.calibration) if args.calibration else None
    layout, options, _ = reading_options(args, calibration)
    spec = batch_spec(calibration=calibration, layout=layout, reading=options, hints=_hints(args),
                      calibrate_options=None if calibration else _record_kwargs(args))
    if calibration is None:
        import estimators

        estimators.get(args.method, **_estimator_options(args))  # fail fast, before any worker starts
    if args.joint:
        return _batch_joint(args, files, spec, calibration)
    digests = None
    if args.resume:
        done = done_digests(args.output)
        digests = {f: sha256(f) for f in files}         # hashed once: the workers are given them
        skipped = [f for f in files if digests[f] in done]
        files = [f for f in files if f not in skipped]
        _said(f"--resume: {len(skipped)} of {len(skipped) + len(files)} captures already have a row in {args.output}")
    writer = RowWriter(args.output, append=args.resume)
    failed, first_error = 0, None
    try:
        for row in run_batch(files, spec, workers=args.workers, scheduler=args.scheduler, keep_going=args.keep_going,
                             digests=digests):
            writer.write(row)
            if "error" in row or not row.get("success"):
                failed += 1
                if "error" in row and first_error is None:
                    first_error = row
    finally:
        writer.close()
    _said(f"wrote {args.output}: {len(files)} captures, {failed} not successful")
    if first_error is not None and not args.keep_going:
        message = first_error["error"]
        where = "" if message.startswith(first_error["file"]) else f"{first_error['file']}: "
        print(f"calib: error: {where}{message}", file=sys.stderr)
        return EXIT_USAGE if first_error.get("error_kind") == "input" else EXIT_INTERNAL
    return EXIT_UNSUCCESSFUL if failed else EXIT_OK


def _batch_joint(args, files, spec, calibration) -> int:
    from .batches import RowWriter, dask_client, joint_by_instrument

    if calibration is not None or args.resume:
        raise InputError("--joint calibrates: leave out --calibration and --resume")
    with dask_client(workers=args.workers, scheduler=args.scheduler) as client:
        records = joint_by_instrument(files, spec, client=client)
    writer = RowWriter(args.output, append=False)
    try:
        for record in records:
            writer.write(record)
    finally:
        writer.close()
    _said(f"wrote {args.output}: {len(records)} instrument(s) over {len(files)} captures")
    return EXIT_OK if all(r.get("success") for r in records) else EXIT_UNSUCCESSFUL


def _inspect(args) -> int:
    from .formats import inspect_capture

    layout, options, _ = reading_options(args)
    text, readable = inspect_capture(args.capture, layout, **options)
    print(text)
    return EXIT_OK if readable else EXIT_USAGE


def _convert(args) -> int:
    from .formats import save_capture

    capture, _ = _load(args.input, args)
    path = save_capture(capture, args.output, mat_version=args.mat_version)
    _said(f"wrote {path}: {capture.n_samples:,} samples a channel, fs {capture.fs:g} Hz, "
          f"reference delay {capture.reference_delay_s:.9g} s")
    return EXIT_OK


def _report(args) -> int:
    from . import __version__
    from .calfile import Calibration, sha256
    from .calibration import calibrate_prepared, prepare
    from .report import write_report
    from .workflows import repeat_rows

    first = _load(args.captures[0], args)[0]
    start = time.perf_counter()
    prepared = prepare(first, **_preparation_kwargs(args))
    result = calibrate_prepared(prepared, args.method, bounds=_bounds(args), order=args.order,
                                criterion=args.criterion, **_estimator_options(args))
    result = result.replace(elapsed_s=time.perf_counter() - start)
    repeats = []
    if len(args.captures) > 1 and result.success:
        calibration = Calibration.from_result(result, first, window=args.window, density=args.density)
        repeats = repeat_rows(calibration, args.captures, load=_loader(args), first=first, first_prepared=prepared,
                              **_hints(args))
    settings = {k: v for k, v in dict(method=args.method, order=args.order, criterion=args.criterion,
                                      bounds=_bounds(args), **_preparation_kwargs(args),
                                      **_estimator_options(args)).items() if v not in (None, 0.0)}
    layout, options, _ = reading_options(args)
    settings.update(layout.record(), **options)
    inputs = [(str(path), sha256(path)) for path in args.captures]
    index = write_report(args.output, prepared, result, repeats=repeats, inputs=inputs, settings=settings,
                         title=str(args.captures[0]), version=__version__)
    _said(f"wrote {index}")
    return EXIT_OK if result.success else EXIT_UNSUCCESSFUL


def _service_module(name: str):
    """``calib.<name>`` of the service, or an error naming the extra it needs."""
    import importlib

    try:
        return importlib.import_module(f".{name}", __package__)
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.split(".")[0] in ("fastapi", "uvicorn", "sqlalchemy", "alembic", "starlette"):
            raise InputError(f"the service needs {exc.name}: pip install 'fmcw-calib[service]'") from None
        raise


def _serve(args) -> int:
    service = _service_module("service")
    import uvicorn

    app = service.create_app(args.data_dir, database_url=args.database, max_upload_mb=args.max_upload_mb,
                             workers=args.workers, scheduler=args.scheduler, drain_s=args.drain_s)
    _said(f"calib serve: registry {args.database or args.data_dir}, listening on http://{args.host}:{args.port}")
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning" if args.quiet else "info")
    return EXIT_OK


def _token(args) -> int:
    tokens = _service_module("tokens")
    from .render import token_table

    if args.token_command == "create":
        check_choice(args.role, tokens.ROLES, "token role")      # before the registry is made
    with _service_module("registry").Registry(args.data_dir, args.database) as registry:
        if args.token_command == "create":
            token, record = tokens.create(registry, args.name, args.role)
            _said(f"token {record['id']} ({record['role']}) for {record['name']!r}: it is shown once, below")
            print(token)
        elif args.token_command == "revoke":
            record = tokens.revoke(registry, args.id)
            _said(f"revoked token {record['id']} ({record['role']}, {record['name']!r})")
        elif args.json:
            for record in tokens.listed(registry):
                _print_json(record)
        else:
            print(token_table(tokens.listed(registry)))
    return EXIT_OK


def _submit(args) -> int:
    from . import client
    from .errors import JobFailed, ServiceError
    from .render import service_calibration_text

    options = {dest: getattr(args, dest) for dest in client.CAPTURE_FLAGS}
    if options["format"] is None:           # what the server cannot tell from the bytes, told by the suffix
        from pathlib import Path

        from .formats import FORMAT_OF_SUFFIX

        suffix = Path(args.capture).suffix.lower()
        if FORMAT_OF_SUFFIX.get(suffix) in ("csv", "raw"):
            options["format"] = FORMAT_OF_SUFFIX[suffix]
        if suffix == ".i16" and options["dtype"] is None:
            options["dtype"] = "int16"
    try:
        with client.Client(args.server, args.token) as service:
            capture = service.upload(args.capture, args.instrument, **options)
            job_id = service.calibrate(capture["id"], args.method, **args.options)
            _said(f"{args.capture}: capture {capture['id']} of {args.instrument}, calibration job {job_id}")
            if not args.wait:
                if args.json:
                    _print_json(service.job(job_id))
                else:
                    print(job_id)
                return EXIT_OK
            try:
                job = service.wait(job_id, timeout=args.timeout)
            except (JobFailed, TimeoutError) as exc:
                if args.json:
                    _print_json(service.job(job_id))
                print(f"calib: error: {exc}", file=sys.stderr)
                return EXIT_UNSUCCESSFUL
            record = service.calibration(job["result"])
    except ServiceError as exc:
        if exc.status is None or exc.status < 500:
            raise                                   # refused, or no server: exit 2 with its message
        print(f"calib: error: the service failed: {exc}", file=sys.stderr)
        return EXIT_INTERNAL
    if args.json:
        _print_json(record)
    else:
        print(service_calibration_text(record))
    return EXIT_OK if record.get("success") else EXIT_UNSUCCESSFUL


def _demo(args) -> int:
    from .scene import load_scene
    from .simulate import simulate
    from .sweeps import calibrate_record

    scene = load_scene(args.scene)
    if not args.json:
        _said(f"simulating {scene.name}: {scene.n_samples:,} samples a channel at {scene.fs_hz / 1e6:g} MHz ...")
    start = time.perf_counter()
    capture = simulate(scene, rng=args.seed)
    simulated = time.perf_counter() - start
    result = calibrate_record(capture, **_calibration_kwargs(args))
    truth = scene.truth()
    record = dict(result.to_dict(), scene=scene.name, simulate_s=simulated, truth=truth)
    _write_output(args, record)
    if args.json:
        _print_json(record)
    else:
        print(result.summary(f"{scene.name}: {capture.n_samples:,} samples at "
                                             f"{capture.fs / 1e6:g} MHz (simulated in {simulated:.2f} s)", truth=truth))
    return EXIT_OK if result.success else EXIT_UNSUCCESSFUL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
