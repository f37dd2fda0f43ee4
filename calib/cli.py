"""Command line: ``calib simulate``, ``calib calibrate``, ``calib compare``, ``calib demo``.

Exit status: 0 success, 1 calibration not successful (the status says why),
2 bad input or usage (one line on stderr, no traceback), 70 internal error.
With ``--json`` stdout holds exactly one JSON object; everything else goes
to stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from .errors import InputError

EXIT_OK, EXIT_UNSUCCESSFUL, EXIT_USAGE, EXIT_INTERNAL = 0, 1, 2, 70


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        raise InputError(f"{message} (see '{self.prog} --help')")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="calib", description=__doc__.splitlines()[0])
    from . import __version__

    parser.add_argument("--version", action="version", version=f"fmcw-calib {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    noise = common.add_mutually_exclusive_group()
    noise.add_argument("-q", "--quiet", action="store_true", help="no progress bars or logs on stderr (errors only)")
    noise.add_argument("-v", "--verbose", action="store_true", help="log each stage's timing on stderr")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sim = sub.add_parser("simulate", parents=[common], help="simulate a scene (preset name or TOML file) into a capture")
    sim.add_argument("scene", help="preset (paper-table1, paper-experiment) or a .toml scene file")
    sim.add_argument("-o", "--output", required=True, help="capture file to write (.npz, .h5, .mat, .csv, .i16)")
    sim.add_argument("--seed", type=int, default=None, help="seed of the noise (default: fresh entropy)")
    sim.add_argument("--measurement-snr-db", type=float, help="override: per-sample SNR of the target beat (dB)")
    sim.add_argument("--reference-snr-db", type=float, help="override: per-sample SNR of the reference beat (dB)")
    sim.add_argument("--target-air-range", type=float, dest="target_air_range_m",
                     help="override: air range of the (first) target beyond the end face (m)")
    sim.add_argument("--mat-version", default="5", choices=("5", "7.3"), help="MATLAB file version for .mat")
    sim.add_argument("--json", action="store_true", help="print a JSON summary on stdout")

    cal = sub.add_parser("calibrate", parents=[common],
                         help="find the dispersion coefficient of a capture and the target distance")
    cal.add_argument("capture", help="capture file (.npz, .h5, .mat, .csv, .i16)")
    _add_capture_options(cal)
    _add_calibration_options(cal)
    cal.add_argument("--save", metavar="CAL.json", help="write the calibration record (to apply with 'calib measure')")

    mea = sub.add_parser("measure", parents=[common], help="distances of captures with a stored calibration (no search)")
    mea.add_argument("captures", nargs="+", help="capture files")
    mea.add_argument("--calibration", required=True, metavar="CAL.json", help="record written by 'calibrate --save'")
    _add_capture_options(mea)
    _add_hint_options(mea)
    mea.add_argument("--json", action="store_true", help="one JSON object per capture per line on stdout")

    rep = sub.add_parser("repeat", parents=[common],
                         help="repeatability: distances before and after compensation, their mean and std")
    rep.add_argument("captures", nargs="+", help="capture files of one target, measured repeatedly")
    rep.add_argument("--calibration", metavar="CAL.json", help="stored calibration (default: calibrate on the first)")
    _add_capture_options(rep)
    _add_hint_options(rep)
    rep.add_argument("--json", action="store_true", help="one JSON object per capture per line, then the summary")

    cmp_ = sub.add_parser("compare", parents=[common],
                          help="run every search strategy on one capture: speed, result, uncertainty")
    cmp_.add_argument("capture", help="capture file")
    _add_capture_options(cmp_)
    _add_preparation_options(cmp_)
    cmp_.add_argument("--steps", type=int, help="emcee: steps per walker")
    cmp_.add_argument("--json", action="store_true", help="one JSON object per strategy per line on stdout")

    con = sub.add_parser("convert", parents=[common], help="convert a capture between formats (by suffix)")
    con.add_argument("input", help="capture file to read")
    con.add_argument("output", help="capture file to write (.npz, .h5, .mat, .csv, .i16)")
    _add_capture_options(con)
    con.add_argument("--mat-version", default="5", choices=("5", "7.3"), help="MATLAB file version for .mat")

    rpt = sub.add_parser("report", parents=[common], help="figures and an HTML page of a calibration")
    rpt.add_argument("captures", nargs="+", help="capture files (several: repeat statistics too)")
    rpt.add_argument("-o", "--output", required=True, metavar="DIR", help="directory for the PNGs and index.html")
    _add_capture_options(rpt)
    _add_calibration_options(rpt, json_option=False)

    demo = sub.add_parser("demo", parents=[common], help="simulate the paper's Table-1 scene at full size and calibrate it")
    demo.add_argument("--scene", default="paper-table1", help="preset or .toml scene (default paper-table1)")
    demo.add_argument("--seed", type=int, default=0, help="noise seed, for scenes with noise (default 0)")
    _add_calibration_options(demo)
    return parser


def _add_capture_options(p):
    p.add_argument("--fs", type=float, help="sampling rate (Hz), for files that do not hold it (CSV, raw)")
    p.add_argument("--reference-delay", type=float, dest="reference_delay_s",
                   help="reference delay tau_ref (s), for files that do not hold it")
    p.add_argument("--reference-scale", type=float, help="reference units per count (raw counts)")
    p.add_argument("--measurement-scale", type=float, help="measurement units per count (raw counts)")


def _add_hint_options(p):
    p.add_argument("--fiber-range", type=float, dest="fiber_range_m", help="hint: end-face range (m)")
    p.add_argument("--target-range", type=float, dest="target_range_m",
                   help="hint: target range on the reference-resampled axis, fibre included (m)")


def _load(path, args):
    from .capture import load_capture
    from .progress import log

    start = time.perf_counter()
    capture = load_capture(path, fs=args.fs, reference_delay_s=args.reference_delay_s,
                           reference_scale=args.reference_scale, measurement_scale=args.measurement_scale)
    log(f"{path}: {capture.n_samples:,} samples a channel loaded in {time.perf_counter() - start:.2f} s")
    return capture, time.perf_counter() - start


ESTIMATOR_OPTIONS = {  # command-line flag -> estimator option
    "points": "points", "finish": "finish", "algorithm": "algorithm", "maxeval": "maxeval", "solver": "solver",
    "walkers": "walkers", "steps": "steps", "mcmc_seed": "seed",
}


def _add_calibration_options(p, *, json_option: bool = True):
    import estimators

    p.add_argument("--method", default="sweep", help=f"search strategy: {', '.join(estimators.METHODS)} (default sweep)")
    p.add_argument("--points", type=int, help="sweep: grid points (5: the paper's sweep; default dense)")
    p.add_argument("--finish", help="sweep: local strategy that polishes the best point (brent, nlopt, none)")
    p.add_argument("--algorithm", help="nlopt: LN_SBPLX, LN_COBYLA, LN_NELDERMEAD, GN_DIRECT_L, LN_BOBYQA (order 2)")
    p.add_argument("--maxeval", type=int, help="nlopt: evaluation budget")
    p.add_argument("--solver", help="optimistix: bfgs or golden")
    p.add_argument("--walkers", type=int, help="emcee: walkers")
    p.add_argument("--steps", type=int, help="emcee: steps per walker")
    p.add_argument("--mcmc-seed", type=int, dest="mcmc_seed", help="emcee: seed of the sampler")
    _add_preparation_options(p)
    if json_option:
        p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        p.add_argument("-o", "--output", help="also write the JSON record to this file (atomically)")


def _add_preparation_options(p):
    p.add_argument("--bounds", type=float, nargs="+", metavar="X",
                   help="search bounds: LO HI for k, or LO HI LO2 HI2 with --order 2")
    p.add_argument("--order", type=int, choices=(1, 2), help="coefficients to search (2: third-order dispersion)")
    p.add_argument("--clock", default="synthetic", choices=("synthetic", "end-face"),
                   help="modulated clock: synthetic (default, the paper's Discussion) or end-face (the paper's main method)")
    p.add_argument("--density", type=float, help="synthetic clock density (half cycles per sample)")
    p.add_argument("--window", default="rectangular", help="spectral window (default rectangular, as the paper)")
    _add_hint_options(p)
    p.add_argument("--half-width", type=float, dest="half_width_bins", help="band-pass half width (bins)")


def main(argv=None) -> int:
    from .progress import configure

    try:
        args = build_parser().parse_args(argv)
        configure(quiet=args.quiet, verbose=args.verbose)
        commands = {"simulate": _simulate, "calibrate": _calibrate, "measure": _measure, "repeat": _repeat,
                    "compare": _compare, "convert": _convert, "report": _report_command, "demo": _demo}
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


def _simulate(args) -> int:
    from .capture import save_capture
    from .scene import Noise, load_scene
    from .simulate import simulate

    scene = load_scene(args.scene)
    if args.measurement_snr_db is not None or args.reference_snr_db is not None:
        noise = scene.noise
        scene = scene.replace(noise=Noise(
            reference_snr_db=args.reference_snr_db if args.reference_snr_db is not None else noise.reference_snr_db,
            measurement_snr_db=(args.measurement_snr_db if args.measurement_snr_db is not None
                                else noise.measurement_snr_db)))
    if args.target_air_range_m is not None:
        from .scene import Reflector

        reflectors, done = [], False
        for r in scene.reflectors:
            if r.kind == "target" and not done:
                r, done = Reflector(**{**r.__dict__, "range_m": args.target_air_range_m}), True
            reflectors.append(r)
        if not done:
            raise InputError("--target-air-range: the scene has no target")
        scene = scene.replace(reflectors=tuple(reflectors))
    start = time.perf_counter()
    capture = simulate(scene, rng=args.seed)
    path = save_capture(capture, args.output, mat_version=args.mat_version)
    summary = {"output": str(path), "scene": scene.name, "samples": capture.n_samples, "fs": capture.fs,
               "reference_delay_s": capture.reference_delay_s, "elapsed_s": time.perf_counter() - start,
               "truth": scene.truth()}
    if args.json:
        _print_json(summary)
    else:
        print(f"wrote {path}: {capture.n_samples:,} samples a channel at {capture.fs / 1e6:g} MHz "
              f"({summary['elapsed_s']:.2f} s)", file=sys.stderr)
    return EXIT_OK


def _preparation_kwargs(args) -> dict:
    return dict(clock=args.clock, density=args.density, window=args.window, fiber_range_m=args.fiber_range_m,
                target_range_m=args.target_range_m, half_width_bins=args.half_width_bins)


def _bounds(args):
    if args.bounds is None:
        return None
    values = list(args.bounds)
    if len(values) not in (2, 4):
        raise InputError(f"--bounds takes 2 numbers (LO HI) or 4 with --order 2, got {len(values)}")
    return [tuple(values[i:i + 2]) for i in range(0, len(values), 2)]


def _calibration_kwargs(args) -> dict:
    kwargs = dict(method=args.method, bounds=_bounds(args), order=args.order, **_preparation_kwargs(args))
    for flag, option in ESTIMATOR_OPTIONS.items():
        value = getattr(args, flag, None)
        if value is not None:
            kwargs[option] = value
    return kwargs


def _estimator_options(kwargs) -> dict:
    return {k: v for k, v in kwargs.items() if k in ESTIMATOR_OPTIONS.values()}


def _calibrate(args) -> int:
    import estimators

    from .calibration import calibrate

    kwargs = _calibration_kwargs(args)
    estimators.get(kwargs["method"], order=args.order or 1, **_estimator_options(kwargs))  # fail fast
    start = time.perf_counter()
    capture, loaded = _load(args.capture, args)
    result = calibrate(capture, **kwargs)
    result = result.replace(elapsed_s=time.perf_counter() - start, timings_s=dict(result.timings_s, load=loaded))
    _log_timings(result)
    record = dict(result.to_dict(), capture=str(args.capture))
    if args.save:
        from .calfile import Calibration

        Calibration.from_result(result, capture, source=args.capture, settings=_estimator_options(kwargs),
                                window=args.window, density=args.density).save(args.save)
        record["calibration_file"] = str(args.save)
    _write_output(args, record)
    if args.json:
        _print_json(record)
    else:
        print(_report(result, title=f"{args.capture}: {capture.n_samples:,} samples at {capture.fs / 1e6:g} MHz, "
                                    f"tau_ref {capture.reference_delay_s * 1e9:.6g} ns"))
    return EXIT_OK if result.success else EXIT_UNSUCCESSFUL


COMPARED = (  # (label, method, options): the strategies of `calib compare`
    ("sweep (paper, 5 points)", "sweep", {"points": 5, "finish": "none"}),
    ("sweep (5 points) + brent", "sweep", {"points": 5}),
    ("sweep (dense) + brent", "sweep", {}),
    ("brent", "brent", {}),
    ("nlopt LN_SBPLX", "nlopt", {"algorithm": "LN_SBPLX"}),
    ("nlopt LN_COBYLA", "nlopt", {"algorithm": "LN_COBYLA"}),
    ("nlopt LN_NELDERMEAD", "nlopt", {"algorithm": "LN_NELDERMEAD"}),
    ("nlopt GN_DIRECT_L", "nlopt", {"algorithm": "GN_DIRECT_L"}),
    ("optimistix BFGS", "optimistix", {"solver": "bfgs"}),
    ("emcee", "emcee", {}),
)
COMPARED_ORDER2 = (
    ("sweep (dense) + nlopt BOBYQA", "sweep", {}),
    ("nlopt LN_BOBYQA", "nlopt", {"algorithm": "LN_BOBYQA"}),
    ("nlopt LN_SBPLX", "nlopt", {"algorithm": "LN_SBPLX"}),
    ("optimistix BFGS", "optimistix", {"solver": "bfgs"}),
    ("emcee", "emcee", {}),
)


def _compare(args) -> int:
    from .calibration import calibrate_prepared, prepare, scene_order

    capture, _ = _load(args.capture, args)
    order = args.order or scene_order(capture)
    start = time.perf_counter()
    prepared = prepare(capture, **_preparation_kwargs(args))
    prepare_s = time.perf_counter() - start
    if not args.json:
        print(f"{args.capture}: prepared in {prepare_s:.2f} s (stages shared by every strategy below)", file=sys.stderr)
        print(f"{'method':30}{'coefficient':>26}{'distance (m)':>30}{'FWHM (um)':>11}{'nfev':>8}{'time (s)':>10}  status")
    worst = EXIT_OK
    for label, method, options in (COMPARED if order == 1 else COMPARED_ORDER2):
        if method == "emcee" and args.steps is not None:
            options = dict(options, steps=args.steps)
        t0 = time.perf_counter()
        result = calibrate_prepared(prepared, method, bounds=_bounds(args), order=order, **options)
        elapsed = time.perf_counter() - t0
        result = result.replace(elapsed_s=elapsed)
        if not result.success:
            worst = EXIT_UNSUCCESSFUL
        if args.json:
            _print_json(dict(result.to_dict(), label=label, capture=str(args.capture), prepare_s=prepare_s))
        else:
            k = f"{result.coefficient:.5e} ± {result.coefficient_std:.1e}"
            d = f"{result.distance_m:.7f} ± {result.distance_std_m:.1e}"
            print(f"{label:30}{k:>26}{d:>30}{result.fwhm_m * 1e6:11.2f}{result.nfev:8d}{elapsed:10.3f}  "
                  f"{result.status.name.lower()}")
    return worst


def _log_timings(result) -> None:
    from .progress import log

    log("stages: " + ", ".join(f"{k} {v:.3f} s" for k, v in result.timings_s.items())
        + f"; {result.nfev} evaluations; {result.status.name.lower()}")


def _measure(args) -> int:
    from .calfile import Calibration
    from .progress import progress

    calibration = Calibration.load(args.calibration)
    rows = []
    with progress(len(args.captures), "measure") as bar:
        for path in args.captures:
            capture, _ = _load(path, args)
            result = calibration.apply(capture, fiber_range_m=args.fiber_range_m, target_range_m=args.target_range_m)
            record = dict(result.to_dict(), capture=str(path), calibration=str(args.calibration))
            rows.append(record)
            bar.update()
            if args.json:
                _print_json(record)
    if not args.json:
        print(f"{'capture':40}{'distance (m)':>18}{'std (um)':>12}{'FWHM (um)':>12}{'targets':>9}")
        for r in rows:
            print(f"{r['capture'][-40:]:40}{r['distance_m']:18.9f}{r['distance_std_m'] * 1e6:12.3f}"
                  f"{r['fwhm_m'] * 1e6:12.2f}{len(r['targets']):9d}")
    return EXIT_OK


def _repeat(args) -> int:
    import numpy as np

    from .calfile import Calibration
    from .calibration import calibrate

    first = None
    if args.calibration:
        calibration = Calibration.load(args.calibration)
    else:
        first = _load(args.captures[0], args)[0]
        found = calibrate(first, fiber_range_m=args.fiber_range_m, target_range_m=args.target_range_m)
        calibration = Calibration.from_result(found, first)
    rows = _apply_rows(calibration, args.captures, args, first=first)
    before = np.array([r["uncompensated_distance_m"] for r in rows])
    after = np.array([r["distance_m"] for r in rows])
    ddof = 1 if len(rows) > 1 else 0
    summary = {"captures": len(rows), "coefficient": calibration.coefficient,
               "before": {"mean_m": before.mean(), "std_m": before.std(ddof=ddof)},
               "after": {"mean_m": after.mean(), "std_m": after.std(ddof=ddof)},
               "calibrated_on": args.calibration or str(args.captures[0])}
    if args.json:
        for r in rows:
            _print_json(r)
        _print_json({"summary": summary})
    else:
        print(f"{'capture':40}{'before (m)':>16}{'after (m)':>16}")
        for r in rows:
            print(f"{r['capture'][-40:]:40}{r['uncompensated_distance_m']:16.9f}{r['distance_m']:16.9f}")
        print(f"{'mean':40}{before.mean():16.9f}{after.mean():16.9f}")
        print(f"{'std (um)':40}{before.std(ddof=ddof) * 1e6:16.3f}{after.std(ddof=ddof) * 1e6:16.3f}")
    return EXIT_OK


def _apply_rows(calibration, paths, args, *, first=None) -> list[dict]:
    """Distance of each capture before and after compensation with ``calibration`` (no search), loading one
    capture at a time; ``first``, when given, is the capture of ``paths[0]``, already loaded."""
    from .progress import progress

    rows = []
    with progress(len(paths), "repeat") as bar:
        for i, path in enumerate(paths):
            capture = first if i == 0 and first is not None else _load(path, args)[0]
            result = calibration.apply(capture, fiber_range_m=args.fiber_range_m, target_range_m=args.target_range_m)
            rows.append({"capture": str(path), "uncompensated_distance_m": result.uncompensated_distance_m,
                         "distance_m": result.distance_m, "distance_std_m": result.distance_std_m})
            bar.update()
    return rows


def _convert(args) -> int:
    from .capture import save_capture

    capture, _ = _load(args.input, args)
    path = save_capture(capture, args.output, mat_version=args.mat_version)
    print(f"wrote {path}: {capture.n_samples:,} samples a channel, fs {capture.fs:g} Hz, "
          f"reference delay {capture.reference_delay_s:.9g} s", file=sys.stderr)
    return EXIT_OK


def _report_command(args) -> int:
    from .calfile import Calibration
    from .calibration import calibrate_prepared, prepare, scene_order
    from .report import write_report

    kwargs = _calibration_kwargs(args)
    first = _load(args.captures[0], args)[0]
    order = args.order or scene_order(first)
    prepared = prepare(first, **_preparation_kwargs(args))
    result = calibrate_prepared(prepared, kwargs["method"], bounds=kwargs["bounds"], order=order,
                                **_estimator_options(kwargs))
    repeats = []
    if len(args.captures) > 1 and result.success:
        calibration = Calibration.from_result(result, first, window=args.window, density=args.density)
        repeats = _apply_rows(calibration, args.captures, args, first=first)
    index = write_report(args.output, prepared, result, repeats=repeats, title=str(args.captures[0]))
    print(f"wrote {index}", file=sys.stderr)
    return EXIT_OK if result.success else EXIT_UNSUCCESSFUL


def _demo(args) -> int:
    from .calibration import calibrate
    from .scene import load_scene
    from .simulate import simulate

    scene = load_scene(args.scene)
    if not args.json:
        print(f"simulating {scene.name}: {scene.n_samples:,} samples a channel at {scene.fs_hz / 1e6:g} MHz ...",
              file=sys.stderr)
    start = time.perf_counter()
    capture = simulate(scene, rng=args.seed)
    simulated = time.perf_counter() - start
    result = calibrate(capture, **_calibration_kwargs(args))
    truth = scene.truth()
    record = dict(result.to_dict(), scene=scene.name, simulate_s=simulated, truth=truth)
    _write_output(args, record)
    if args.json:
        _print_json(record)
    else:
        print(_report(result, title=f"{scene.name}: {capture.n_samples:,} samples at {capture.fs / 1e6:g} MHz "
                                    f"(simulated in {simulated:.2f} s)", truth=truth))
    return EXIT_OK if result.success else EXIT_UNSUCCESSFUL


def _report(result, *, title: str, truth: dict | None = None) -> str:
    um = 1e6
    lines = [title, f"method       {result.method}, {result.clock} clock: {result.message} "
                    f"({result.nfev} evaluations, {result.elapsed_s:.2f} s)"]
    k_line = f"coefficient  k = {result.coefficient:.6e} ± {result.coefficient_std:.2e}"
    if truth is not None:
        k_line += (f"   (scene: {truth['coefficient']:.6e}, "
                   f"{100 * (result.coefficient / truth['coefficient'] - 1):+.3f} %)")
    lines.append(k_line)
    lines.append(f"end face     range {result.fiber_range_m:.6f} m, FWHM {result.reference_fwhm_m * um:.2f} um")
    header = f"{'':22}{'before':>14}{'after':>14}"
    if truth is not None:
        header += f"{'scene':>14}"
    lines.append(header)
    distance = f"{'target distance (m)':22}{result.uncompensated_distance_m:14.7f}{result.distance_m:14.7f}"
    fwhm = f"{'target FWHM (um)':22}{result.uncompensated_fwhm_m * um:14.2f}{result.fwhm_m * um:14.2f}"
    if truth is not None:
        ranges = truth.get("target_air_ranges_m") or [float("nan")]
        distance += f"{ranges[0]:14.7f}"
        fwhm += f"{truth['rectangular_fwhm_m'] * um:14.2f}"
    lines += [distance, fwhm, f"{'distance std (um)':22}{'':14}{result.distance_std_m * um:14.3f}"]
    if len(result.targets) > 1:
        lines.append("all targets (one coefficient): " + "; ".join(
            f"{t['distance_m']:.7f} ± {t['distance_std_m'] * um:.3f} um (at {t['range_m']:.4f} m)"
            for t in result.targets))
    if truth is not None:
        ranges = truth.get("target_air_ranges_m") or [float("nan")]
        lines.append(f"{'distance error (um)':22}{(result.uncompensated_distance_m - ranges[0]) * um:14.3f}"
                     f"{(result.distance_m - ranges[0]) * um:14.3f}")
    timings = ", ".join(f"{k} {v:.3f}" for k, v in result.timings_s.items())
    lines.append(f"elapsed      {result.elapsed_s:.3f} s ({timings})")
    return "\n".join(lines)


def _write_output(args, record: dict) -> None:
    if getattr(args, "output", None):
        from .capture import write_json

        write_json(args.output, record)


def _print_json(record: dict) -> None:
    from .result import jsonable

    sys.stdout.write(json.dumps(jsonable(record), allow_nan=False) + "\n")
    sys.stdout.flush()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
