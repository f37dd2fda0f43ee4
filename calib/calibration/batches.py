"""Many captures at once (``calib batch``): each calibrated, or measured with a stored calibration, on Dask.

The work runs on a ``dask.distributed`` cluster: by default a
:class:`~distributed.LocalCluster` of process workers (spawned, one thread
each) on this machine, or an existing scheduler by its address, or a
:class:`~distributed.Client` the caller already holds. Paths are shipped, not
arrays: each worker loads its own capture with the same reader, the same
:func:`calib.calibrate` and :meth:`calib.calibration.calfile.Calibration.apply` as the
command line. Rows come back as captures finish; each is the record of
``calibrate --json`` (or ``measure --json``) with the file as given and its
sha256, or the file and the one-line ``error`` of a capture that failed.
"""

from __future__ import annotations

import contextlib
import csv
import glob
import json
import os
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from calib.core.errors import InputError
from calib.core.fileio import dumps
from calib.io.formats import SUFFIXES
from calib.io.layout import Layout

from .settings import Settings
from .work import WorkSpec, prepare_file, run_one

if TYPE_CHECKING:
    import pandas

    from calib.pipeline.preparation import Prepared

    from .calfile import Calibration

CSV_COLUMNS = ("file", "sha256", "success", "status", "message", "coefficient", "coefficient_std",
               "coefficient_std_stat", "coefficient_std_sys", "coefficient2", "coefficient2_std", "order", "clock",
               "distance_m", "distance_std_m", "distance_std_stat_m", "distance_std_sys_m", "fwhm_m",
               "reference_fwhm_m", "uncompensated_distance_m", "uncompensated_fwhm_m", "fiber_range_m", "method",
               "nfev", "elapsed_s", "error")
"""The columns of a CSV batch output (a JSONL row keeps every key of ``calibrate --json``)."""


def expand(paths: Iterable[str | os.PathLike]) -> list[str]:
    """Files named by ``paths``: files as given, directories' capture files (by suffix, sorted), globs expanded.
    A name that matches nothing is refused."""
    out: list[str] = []
    for item in paths:
        text = str(item)
        if Path(text).is_dir():
            found = sorted(str(p) for p in Path(text).iterdir() if p.is_file() and p.suffix.lower() in SUFFIXES)
        elif glob.has_magic(text):
            found = sorted(p for p in glob.glob(text) if Path(p).is_file())
        else:
            found = [text]
        if not found:
            raise InputError(f"{text}: matches no capture file ({', '.join(SUFFIXES)})")
        out += found
    return list(dict.fromkeys(out))


def done_digests(output: str | os.PathLike) -> set[str]:
    """sha256 of the captures that already have a successful-or-not row in ``output`` (``--resume``)."""
    path = Path(output)
    if not path.exists():
        return set()
    digests = set()
    if path.suffix.lower() == ".csv":
        with open(path, newline="") as fh:
            for row in csv.DictReader(fh):
                if row.get("sha256"):
                    digests.add(row["sha256"])
        return digests
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:     # a line an interrupted run left half-written
            continue
        if isinstance(row, dict) and row.get("sha256"):
            digests.add(row["sha256"])
    return digests


class RowWriter:
    """Appends rows to a ``.jsonl`` or ``.csv`` file as they come, each flushed (and fsynced) at once."""

    def __init__(self, output: str | os.PathLike, *, append: bool) -> None:
        self.path = Path(output)
        self.csv = self.path.suffix.lower() == ".csv"
        if self.path.suffix.lower() not in (".jsonl", ".csv"):
            raise InputError(f"{self.path}: a batch writes .jsonl (one JSON object per line) or .csv")
        fresh = not (append and self.path.exists() and self.path.stat().st_size > 0)
        self.fh = open(self.path, "w" if fresh else "a", newline="" if self.csv else None)
        if self.csv:
            self.writer = csv.DictWriter(self.fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
            if fresh:
                self.writer.writeheader()

    def write(self, row: dict) -> None:
        """Append ``row`` (a CSV line of :data:`CSV_COLUMNS`, or a JSON line) and flush it to disk."""
        if self.csv:
            self.writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in CSV_COLUMNS})
        else:
            self.fh.write(dumps(row) + "\n")
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self) -> None:
        """Close the file."""
        self.fh.close()


@contextlib.contextmanager
def dask_client(client: Any = None, *, workers: int | None = None, scheduler: str | None = None) -> Iterator[Any]:
    """The caller's ``client`` (left open), one of ``scheduler``'s (closed after), or a fresh local cluster's of
    ``workers`` spawned processes, one thread each (both closed after)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise InputError("batches run on Dask: pip install 'dask[distributed]'") from None
    if client is not None:
        yield client
        return
    if scheduler is not None:
        try:
            own = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise InputError(f"no Dask scheduler answers at {scheduler} ({exc}); start one with 'dask scheduler'") \
                from None
        with own:
            yield own
        return
    count = int(workers or os.cpu_count() or 1)
    if count < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    with LocalCluster(n_workers=count, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as own:
        yield own


def run_batch(paths: Sequence[str], spec: WorkSpec, *, client: Any = None, workers: int | None = None,
              scheduler: str | None = None, keep_going: bool = False,
              on_row: Callable[[dict], None] | None = None, digests: dict[str, str] | None = None) -> Iterator[dict]:
    """Rows of ``paths`` as they finish (:func:`run_one` on the cluster). Without ``keep_going`` the first
    failed row ends the batch: it is yielded and the captures not yet done are cancelled. ``digests``: the
    sha256 of files already hashed (the workers hash the others)."""
    from distributed import as_completed

    from calib.core.progress import progress

    if not paths:
        return
    with dask_client(client, workers=workers, scheduler=scheduler) as client:
        paths = list(paths)
        futures = client.map(run_one, paths, [spec] * len(paths), [(digests or {}).get(p) for p in paths], pure=False)
        try:
            with progress(len(futures), "captures") as bar:
                for future in as_completed(futures):
                    row = future.result()
                    bar.update()
                    if on_row is not None:
                        on_row(row)
                    yield row
                    if "error" in row and not keep_going:
                        break
        finally:
            for future in futures:
                future.cancel()


def batch(paths: str | os.PathLike | Iterable[str | os.PathLike], *,
          calibration: Calibration | str | os.PathLike | None = None, client: Any = None, workers: int | None = None,
          scheduler: str | None = None, keep_going: bool = True, layout: Layout | None = None,
          reading: dict | None = None, hints: dict | None = None,
          **calibrate_options: Any) -> list[dict] | pandas.DataFrame:
    """Calibrate (or, with ``calibration``, measure) every capture of ``paths`` on Dask; the rows.

    ``paths``: files, directories and globs; ``calibration``: a
    :class:`calib.calibration.calfile.Calibration` or the path of its file; ``client``: an
    existing ``dask.distributed.Client`` (else ``scheduler``'s address, else a
    local cluster of ``workers`` processes); ``layout``/``reading``: how to read
    the files (:class:`calib.io.layout.Layout`, ``fs=...``); the rest goes to
    :func:`calib.calibrate`. Returns a list of row dicts in the order of
    ``paths``, or a pandas DataFrame when pandas is installed.
    """
    from .calfile import Calibration

    files = expand([paths] if isinstance(paths, (str, os.PathLike)) else paths)
    if isinstance(calibration, (str, os.PathLike)):
        calibration = Calibration.load(calibration)
    if calibration is not None:         # the stored mapping, with the caller's on top
        layout, reading, _ = calibration.reading(layout.record() if layout is not None else None, reading)
    spec = batch_spec(calibration=calibration, layout=layout, reading=reading, hints=hints,
                      calibrate_options=calibrate_options)
    rows = {row["file"]: row for row in run_batch(files, spec, client=client, workers=workers, scheduler=scheduler,
                                                   keep_going=keep_going)}
    ordered = [rows[f] for f in files if f in rows]
    try:
        import pandas
    except ImportError:
        return ordered
    return pandas.DataFrame(ordered)


def batch_spec(*, calibration: Calibration | None = None, layout: Layout | None = None,
               reading: Mapping[str, float] | None = None, hints: Mapping[str, Any] | None = None,
               calibrate_options: Mapping[str, Any] | None = None) -> WorkSpec:
    """What every worker needs to read and calibrate (or measure) a capture (``layout`` and ``reading`` as they
    are: the caller merges them with what ``calibration`` stored); ``calibrate_options``:
    :func:`calib.calibrate`'s keyword names, ``method`` among them, built into settings and checked here."""
    hints = dict(hints or {})
    settings = None if calibration is not None else Settings.build(**dict(calibrate_options or {}))
    return WorkSpec(layout=layout or Layout(), scalars=dict(reading or {}), settings=settings,
                    calibration=calibration, fiber_range_m=hints.get("fiber_range_m"),
                    target_range_m=hints.get("target_range_m"))


# -- joint calibration per instrument, prepared on the workers ---------------------------------


def joint_by_instrument(paths: Sequence[str], spec: WorkSpec, *, client: Any) -> list[dict]:
    """The captures of ``paths`` prepared on the Dask ``client``'s workers, grouped by reference delay (one
    instrument each), each group of two or more calibrated jointly here; one record per instrument."""
    from .calfile import TAU_REF_TOLERANCE
    from .joint import joint_from_prepared

    prepared = client.gather(client.map(prepare_file, list(paths), spec=spec, pure=False))
    groups: list[list[tuple[str, float, Prepared]]] = []
    for item in prepared:
        for group in groups:
            if abs(item[1] / group[0][1] - 1) <= TAU_REF_TOLERANCE:
                group.append(item)
                break
        else:
            groups.append([item])
    search = spec.calibration_settings().search
    records = []
    for group in groups:
        instrument = {"reference_delay_s": group[0][1], "files": [path for path, _, _ in group]}
        if len(group) < 2:
            records.append({"instrument": instrument, "success": False, "status": "failed",
                            "error": f"{group[0][0]}: the only capture of its instrument (reference delay "
                                     f"{group[0][1]:.9g} s): a joint calibration needs two or more"})
            continue
        result = joint_from_prepared([p for _, _, p in group], labels=[path for path, _, _ in group],
                                     order=search.order, bounds=search.bounds)
        records.append({"instrument": instrument, **result.to_dict()})
    return records
