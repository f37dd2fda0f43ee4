"""The commands of ``calib``: each reads its options, calls the library and prints what :mod:`calib.cli.text`
makes of the result (or, with ``--json``, the record).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from collections.abc import Callable
from types import ModuleType
from typing import TYPE_CHECKING

from calib.calibration.settings import Settings, split_bounds
from calib.core.errors import InputError, check_choice
from calib.io.layout import MAX_SAMPLES
from calib.io.reading import ReadingOptions

from .parser import ESTIMATOR_OPTIONS

if TYPE_CHECKING:
    from calib.calibration.calfile import Calibration
    from calib.calibration.work import WorkSpec
    from calib.core.capture import Capture

EXIT_OK, EXIT_UNSUCCESSFUL, EXIT_USAGE, EXIT_INTERNAL = 0, 1, 2, 70


def _load(path: str | os.PathLike[str], args: argparse.Namespace,
          calibration: Calibration | None = None) -> tuple[Capture, float]:
    from calib.core.progress import log
    from calib.io.formats import load_capture

    layout, options, origins = ReadingOptions.from_namespace(args).resolve(calibration)
    start = time.perf_counter()
    capture = load_capture(path, layout=layout, origins=origins, max_samples=getattr(args, "max_samples", MAX_SAMPLES),
                           **options)
    log(f"{path}: {capture.n_samples:,} samples a channel loaded in {time.perf_counter() - start:.2f} s")
    return capture, time.perf_counter() - start


def _preparation_kwargs(args: argparse.Namespace) -> dict:
    peak_map: tuple = ()
    if getattr(args, "peak_map", None):
        from calib.calibration.calfile import Calibration

        peak_map = Calibration.load(args.peak_map).peak_map_pairs()
    return dict(clock=args.clock, density=args.density, window=args.window, fiber_range_m=args.fiber_range_m,
                target_range_m=args.target_range_m, half_width_bins=args.half_width_bins,
                reference_delay_std_s=args.reference_delay_std_s, channel_skew_s=args.channel_skew_s,
                channel_skew_std_s=args.channel_skew_std_s, peak_map=peak_map)


def _hints(args: argparse.Namespace) -> dict:
    return dict(fiber_range_m=args.fiber_range_m, target_range_m=args.target_range_m)


def _loader(args: argparse.Namespace,
            calibration: Calibration | None = None) -> Callable[[str | os.PathLike[str]], Capture]:
    """``load(path)`` with the command's format options, for the workflows that load one capture at a time."""
    return lambda path: _load(path, args, calibration)[0]


def _estimator_options(args: argparse.Namespace) -> dict:
    return {option: getattr(args, flag) for flag, option in ESTIMATOR_OPTIONS.items()
            if getattr(args, flag, None) is not None}


def _settings(args: argparse.Namespace) -> Settings:
    """The calibration's settings from the command's options, built and checked once, before any file is read."""
    return Settings.build(args.method, bounds=split_bounds(args.bounds), order=args.order, criterion=args.criterion,
                          fiber=getattr(args, "fiber", None),
                          sweeps=getattr(args, "sweeps", "auto"), sweep_index=getattr(args, "sweep_index", None),
                          wavelength_m=getattr(args, "wavelength_m", None),
                          target_velocity_m_per_s=getattr(args, "target_velocity_m_per_s", None),
                          target_velocity_std_m_per_s=getattr(args, "target_velocity_std_m_per_s", None),
                          **_preparation_kwargs(args), **_estimator_options(args))


def _refuse_motion(args: argparse.Namespace, what: str) -> None:
    """Refuse ``--target-velocity(-std)`` where ``what`` does not take them (rather than ignore them)."""
    given = [flag for flag, name in (("--target-velocity", "target_velocity_m_per_s"),
                                     ("--target-velocity-std", "target_velocity_std_m_per_s"))
             if getattr(args, name, None) is not None]
    if given:
        raise InputError(f"{' and '.join(given)} are not taken by {what}")


def _print_json(record: dict) -> None:
    from calib.core.fileio import dumps

    sys.stdout.write(dumps(record) + "\n")
    sys.stdout.flush()


def _write_output(args: argparse.Namespace, record: dict) -> None:
    if getattr(args, "output", None):
        from calib.core.fileio import write_json

        write_json(args.output, record)


def _said(message: str) -> None:
    """A note on stderr ("wrote X"); ``-q`` silences it."""
    from calib.core.progress import enabled_notes

    if enabled_notes():
        print(message, file=sys.stderr)


def _simulate(args: argparse.Namespace) -> int:
    from calib.io.formats import save_capture
    from calib.sim.scene import load_scene
    from calib.sim.simulate import simulate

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


def _calibrate_joint(args: argparse.Namespace) -> int:
    from calib.calibration.joint import calibrate_joint

    paths = ([args.capture] if args.capture else []) + list(args.joint)
    if args.save:
        raise InputError("--save stores one capture's calibration; a joint calibration's record is its --json")
    if getattr(args, "fiber", None):
        raise InputError("--fiber sets the priors of one capture's order test; a joint calibration takes --order")
    _refuse_motion(args, "a joint calibration over captures (each capture's own target moves as it does)")
    captures = [_load(path, args)[0] for path in paths]
    result = calibrate_joint(captures, labels=[str(p) for p in paths], order=args.order,
                             bounds=split_bounds(args.bounds), **_preparation_kwargs(args))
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


def _calibrate(args: argparse.Namespace) -> int:
    if args.joint:
        return _calibrate_joint(args)
    if not args.capture:
        raise InputError("calibrate needs a capture file (or --joint FILE...)")

    from calib.calibration.records import SweepsResult, calibrate_record
    from calib.core.progress import log

    from .text import timings_text

    settings = _settings(args)  # fail fast, before loading
    start = time.perf_counter()
    capture, loaded = _load(args.capture, args)
    result = calibrate_record(capture, settings=settings)
    header = (f"{args.capture}: {capture.n_samples:,} samples at {capture.fs / 1e6:g} MHz, "
              f"tau_ref {capture.reference_delay_s * 1e9:.6g} ns")
    if isinstance(result, SweepsResult):
        record = dict(result.to_dict(), capture=str(args.capture))
    else:
        result = result.replace(elapsed_s=time.perf_counter() - start, timings_s=dict(result.timings_s, load=loaded))
        log(timings_text(result))
        record = dict(result.to_dict(), capture=str(args.capture))
    if args.save:
        from calib.calibration.calfile import Calibration

        layout, scalars, _ = ReadingOptions.from_namespace(args).resolve()
        Calibration.made(result, capture, settings, source=args.capture, layout=layout, scalars=scalars).save(args.save)
        record["calibration_file"] = str(args.save)
    _write_output(args, record)
    if args.json:
        _print_json(record)
    else:
        print(result.summary(header))
    return EXIT_OK if result.success else EXIT_UNSUCCESSFUL


def _compare(args: argparse.Namespace) -> int:
    from calib.calibration.workflows import compare
    from calib.pipeline.preparation import prepare

    from .text import COMPARE_HEADER, compare_row

    capture, _ = _load(args.capture, args)
    start = time.perf_counter()
    prepared = prepare(capture, **_preparation_kwargs(args))
    prepare_s = time.perf_counter() - start
    if not args.json:
        _said(f"{args.capture}: prepared in {prepare_s:.2f} s (stages shared by every strategy below)")
        print(COMPARE_HEADER)
    worst = EXIT_OK
    for label, result in compare(prepared, order=args.order, bounds=split_bounds(args.bounds), steps=args.steps,
                                 fwhm=args.fwhm, fiber=args.fiber):
        if not result.success:
            worst = EXIT_UNSUCCESSFUL
        if args.json:
            _print_json(dict(result.to_dict(), label=label, capture=str(args.capture), prepare_s=prepare_s))
        else:
            print(compare_row(label, result))
    return worst


def _measure(args: argparse.Namespace) -> int:
    from calib.calibration.calfile import Calibration
    from calib.calibration.workflows import apply_to_files

    from .text import measure_table

    calibration = Calibration.load(args.calibration)
    records = []
    motion = dict(wavelength_m=args.wavelength_m, target_velocity_m_per_s=args.target_velocity_m_per_s or 0.0,
                  target_velocity_std_m_per_s=args.target_velocity_std_m_per_s or 0.0)
    for path, result in apply_to_files(calibration, args.captures, load=_loader(args, calibration),
                                       **_hints(args), **motion):
        record = dict(result.to_dict(), capture=str(path), calibration=str(args.calibration))
        records.append(record)
        if args.json:
            _print_json(record)
    if not args.json:
        print(measure_table(records))
    return EXIT_OK


def _repeat(args: argparse.Namespace) -> int:
    from calib.calibration.calfile import Calibration
    from calib.calibration.single import calibrate
    from calib.calibration.workflows import repeat_rows, repeat_summary

    from .text import repeat_table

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


def _batch(args: argparse.Namespace) -> int:
    from calib.calibration.batches import RowWriter, done_digests, expand, run_batch
    from calib.calibration.calfile import Calibration, sha256
    from calib.calibration.work import WorkSpec

    files = expand(args.paths)
    calibration = Calibration.load(args.calibration) if args.calibration else None
    if calibration is not None or args.joint:
        _refuse_motion(args, "calib batch --calibration or --joint (calibrate or measure the moving target's "
                             "capture alone)")
    layout, scalars, _ = ReadingOptions.from_namespace(args).resolve(calibration)
    spec = WorkSpec(layout=layout, scalars=scalars, calibration=calibration, max_samples=args.max_samples,
                    settings=None if calibration else _settings(args), **_hints(args))  # fail fast, before any worker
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


def _batch_joint(args: argparse.Namespace, files: list[str], spec: WorkSpec, calibration: Calibration | None) -> int:
    from calib.calibration.batches import RowWriter, dask_client, joint_by_instrument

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


def _inspect(args: argparse.Namespace) -> int:
    from calib.io.formats import inspect_capture

    layout, options, _ = ReadingOptions.from_namespace(args).resolve()
    text, readable = inspect_capture(args.capture, layout, **options)
    print(text)
    return EXIT_OK if readable else EXIT_USAGE


def _convert(args: argparse.Namespace) -> int:
    from calib.io.formats import save_capture

    capture, _ = _load(args.input, args)
    path = save_capture(capture, args.output, mat_version=args.mat_version)
    _said(f"wrote {path}: {capture.n_samples:,} samples a channel, fs {capture.fs:g} Hz, "
          f"reference delay {capture.reference_delay_s:.9g} s")
    return EXIT_OK


def _report(args: argparse.Namespace) -> int:
    from calib.calibration.calfile import Calibration, sha256
    from calib.calibration.single import calibrate_prepared
    from calib.calibration.workflows import repeat_rows
    from calib.core.version import installed_version
    from calib.pipeline.preparation import prepare
    from calib.report.page import write_report

    settings = _settings(args)
    first = _load(args.captures[0], args)[0]
    start = time.perf_counter()
    prepared = prepare(first, settings.prepare)
    result = calibrate_prepared(prepared, settings=settings.search)
    result = result.replace(elapsed_s=time.perf_counter() - start)
    repeats = []
    if len(args.captures) > 1 and result.success:
        calibration = Calibration.from_result(result, first, window=args.window, density=args.density)
        repeats = repeat_rows(calibration, args.captures, load=_loader(args), first=first, first_prepared=prepared,
                              **_hints(args))
    shown = {k: v for k, v in dict(method=args.method, order=args.order, criterion=args.criterion,
                                   bounds=split_bounds(args.bounds), **_preparation_kwargs(args),
                                   **_estimator_options(args)).items() if v not in (None, 0.0)}
    layout, options, _ = ReadingOptions.from_namespace(args).resolve()
    shown.update(layout.record(), **options)
    inputs = [(str(path), sha256(path)) for path in args.captures]
    index = write_report(args.output, prepared, result, repeats=repeats, inputs=inputs, settings=shown,
                         title=str(args.captures[0]), version=installed_version(), instrument=args.instrument)
    _said(f"wrote {index}")
    return EXIT_OK if result.success else EXIT_UNSUCCESSFUL


def _service_module(name: str) -> ModuleType:
    """``calib.service.<name>``, or an error naming the extra it needs."""
    import importlib

    try:
        return importlib.import_module(f"calib.service.{name}")
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.split(".")[0] in ("fastapi", "uvicorn", "sqlalchemy", "alembic", "starlette"):
            raise InputError(f"the service needs {exc.name}: pip install 'fmcw-calib[service]'") from None
        raise


def database_url(args: argparse.Namespace) -> str | None:
    """The registry's URL: ``--database``, else the environment's
    (:func:`calib.service.registry.environment_url`); ``None``: the data directory's SQLite file."""
    return str(args.database) if args.database else _service_module("registry").environment_url()


LOOPBACK = ("127.0.0.1", "localhost", "::1")


def allowed_hosts(args: argparse.Namespace) -> tuple[str, ...] | None:
    """The Host headers the server answers: ``--allowed-host``, else the loopback names when it listens on a
    loopback address (a page of another site that rebinds its name to 127.0.0.1 is refused), else any."""
    if args.allowed_hosts:
        return tuple(args.allowed_hosts)
    if args.host in LOOPBACK or args.host.startswith("127."):
        return (*LOOPBACK, "[::1]", args.host)
    return None


def _serve(args: argparse.Namespace) -> int:
    service = _service_module("app")
    import uvicorn

    from calib.service.observe import configure_logging

    database = database_url(args)
    configure_logging(args.log_format, logging.WARNING if args.quiet else logging.INFO)
    app = service.create_app(args.data_dir, database_url=database, max_upload_mb=args.max_upload_mb,
                             workers=args.workers, scheduler=args.scheduler, drain_s=args.drain_s,
                             max_samples=args.max_samples, decode_memory_mb=args.decode_memory_mb,
                             queue_per_token=args.queue_per_token, body_idle_s=args.body_idle_s,
                             root_path=args.root_path, allowed_hosts=allowed_hosts(args), lease_s=args.lease_s)
    shown = app.state.registry.url if database else args.data_dir
    _said(f"calib serve: registry {shown}, listening on http://{args.host}:{args.port}{args.root_path}")
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning" if args.quiet else "info",
                log_config=None, access_log=False)
    return EXIT_OK


def _token(args: argparse.Namespace) -> int:
    tokens = _service_module("tokens")
    from .text import token_table

    if args.token_command == "create":
        check_choice(args.role, tokens.ROLES, "token role")      # before the registry is made
    with _service_module("registry").Registry(args.data_dir, database_url(args)) as registry:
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


def _submit(args: argparse.Namespace) -> int:
    from calib.core.errors import JobFailed, ServiceError
    from calib.service import client

    from .text import service_calibration_text

    options = {dest: getattr(args, dest) for dest in client.CAPTURE_FLAGS}
    if options["format"] is None:           # what the server cannot tell from the bytes, told by the suffix
        from pathlib import Path

        from calib.io.formats import FORMAT_OF_SUFFIX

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


def _demo(args: argparse.Namespace) -> int:
    from calib.calibration.records import calibrate_record
    from calib.sim.scene import load_scene
    from calib.sim.simulate import simulate

    scene = load_scene(args.scene)
    if args.fiber is None and scene.reference.fiber is not None:      # the scene names its reference fibre
        args.fiber = scene.reference.fiber
    settings = _settings(args)
    if not args.json:
        _said(f"simulating {scene.name}: {scene.n_samples:,} samples a channel at {scene.fs_hz / 1e6:g} MHz ...")
    start = time.perf_counter()
    capture = simulate(scene, rng=args.seed)
    simulated = time.perf_counter() - start
    result = calibrate_record(capture, settings=settings)
    truth = scene.truth()
    record = dict(result.to_dict(), scene=scene.name, simulate_s=simulated, truth=truth)
    _write_output(args, record)
    if args.json:
        _print_json(record)
    else:
        print(result.summary(f"{scene.name}: {capture.n_samples:,} samples at "
                                             f"{capture.fs / 1e6:g} MHz (simulated in {simulated:.2f} s)", truth=truth))
    return EXIT_OK if result.success else EXIT_UNSUCCESSFUL


COMMANDS = {"simulate": _simulate, "calibrate": _calibrate, "measure": _measure, "repeat": _repeat,
            "compare": _compare, "batch": _batch, "inspect": _inspect, "convert": _convert, "report": _report,
            "demo": _demo, "serve": _serve, "token": _token, "submit": _submit}
"""Each command's function, by name: it takes the parsed options and returns the exit status."""
