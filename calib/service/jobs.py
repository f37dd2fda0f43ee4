"""The service's jobs: calibrations, joint calibrations and measurements, whose state lives in the registry.

A job is a row of ``jobs`` (:class:`calib.service.registry.Job`) from the moment it is accepted: ``queued``, then
``running`` once a worker has it, then ``succeeded`` (with the id of the record it made, written in the same
transaction) or ``failed`` (with the reason). The work is the batch layer's own
(:func:`calib.calibration.batches.run_one`, :func:`calib.calibration.batches.run_joint`: the same reading,
calibration and measurement as ``calib batch`` and the command line), on a process pool of spawned workers or
on a Dask cluster (``--scheduler``).

Any number of servers may share one registry on PostgreSQL (replicas; SQLite stays the one-process default).
A server claims the oldest takeable job with ``SELECT ... FOR UPDATE SKIP LOCKED`` and a conditional update,
and holds it by a lease (:data:`LEASE_S`) that it renews while the job runs; a job whose lease runs out (its
server died) is taken by the next server that claims work. Server deaths and stops are counted as the job's
``interruptions``, never held against it; only its own failures (its worker process died,
:data:`MAX_ATTEMPTS` times) fail it. A job run twice all the same ends once: its result row and its
``succeeded`` are one transaction, conditional on the job not having ended, so the first run to finish writes
its result and a later one writes nothing.

On SIGTERM a server takes no new job and lets its running ones finish for up to ``drain_s`` seconds (its
workers ignore the signal, which systemd sends the whole group); what is still running then is handed back,
queued, for another server or the next start. On SQLite, a start queues again at once whatever was left
running (the registry is one process's).

``progress`` comes from the worker's stages (:mod:`calib.service.worker`): 0 while queued, :data:`STARTED`
once a worker has the job, then loading, the reference phase and the search, 1 when it is done.
"""

from __future__ import annotations

import concurrent.futures
import datetime as dt
import json
import logging
import multiprocessing
import os
import re
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from sqlalchemy import CursorResult, and_, func, or_, select, true, update
from sqlalchemy.exc import IntegrityError

from calib.core.errors import Conflict, Forbidden, InputError, NotFound, Overloaded
from calib.core.fileio import dumps

from .limits import clip
from .pages import Page, after_newest_first, cut
from .registry import JOB_STATES, Calibration, Capture, Job, Measurement, Registry, Token, found, iso, new_id, now
from .worker import end_pool, ignore_sigterm, run_job

KINDS = ("calibration", "joint", "measurement")
MAX_ATTEMPTS = 3
"""A job's own failures (its worker process died) that fail it; its server's deaths are not counted here."""
MAX_INTERRUPTIONS = 20
"""Runs a job may lose to its servers' deaths before it is failed (a job that takes every server down with it)."""
LEASE_S = 30.0
"""How long a server's hold on a running job lasts unless renewed (``--lease-s``); it is renewed every third of
that, so another server takes the job of a dead one within this long (plus a poll)."""
QUEUE_PER_TOKEN = 100
"""A token's jobs queued or running at most (``--queue-per-token``): one more is a 429."""
STARTED = 0.05
POLL_S = 0.25
RECORD_DROPPED = ("file", "sha256", "calibration_record")
"""Keys of a worker's row that are not the record (the server's path, the capture's id again, the stored
calibration kept apart for measurements)."""
log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from distributed import Client as DaskClient

    from calib.calibration.calfile import Calibration as CalibrationFile
    from calib.calibration.settings import Settings
    from calib.calibration.work import WorkSpec

    from .observe import Metrics
    from .store import CaptureStore


def check_calibration_options(method: str, options: Any, *, joint: bool = False) -> dict[str, Any]:
    """The options of a calibration job, refused (:class:`InputError`) before the job is accepted when a name
    or value is not one ``calib calibrate`` takes (:meth:`calib.calibration.settings.Settings.from_record`:
    the preparation's, the search's, the sweeps' and the method's own). A joint calibration has no method of
    its own. Returns what the job keeps: the options, with the method."""
    from calib.calibration.settings import Settings

    if not isinstance(options, dict):
        raise InputError(f"options must be a JSON object, got {type(options).__name__}")
    kept = dict(options) if joint else dict(options, method=method)
    Settings.from_record(kept, joint=joint)
    return kept


class JobRunner:
    """Runs the registry's jobs; one per server process.

    Parameters
    ----------
    registry : Registry
    store : calib.service.store.CaptureStore
        Where the captures' files are.
    workers : int, optional
        Spawned worker processes (default: the core count).
    scheduler : str, optional
        A Dask scheduler's address instead: the jobs run on its workers (which must see the data directory).
    max_attempts : int
    drain_s : float
        On a graceful stop, how long running jobs are waited for.
    queue_per_token : int
        The most jobs one token may have queued or running.
    """

    def __init__(self, registry: Registry, store: CaptureStore, *, workers: int | None = None,
                 scheduler: str | None = None, max_attempts: int = MAX_ATTEMPTS, drain_s: float = 60.0,
                 queue_per_token: int = QUEUE_PER_TOKEN, lease_s: float = LEASE_S) -> None:
        if workers is not None and workers < 1:
            raise InputError(f"--workers must be at least 1, got {workers}")
        if queue_per_token < 1:
            raise InputError(f"--queue-per-token must be at least 1, got {queue_per_token}")
        self.queue_per_token = int(queue_per_token)
        if not 1 <= lease_s <= 3600:
            raise InputError(f"--lease-s must lie in 1 to 3600 s, got {lease_s}")
        self.lease_s = float(lease_s)
        self.instance = new_id()                   # this server's name on its leases
        self._renewed = 0.0
        self.registry, self.store = registry, store
        # workers write progress with it; a Dask task's arguments pass through its scheduler (and its logs), so
        # they carry the URL without its password, which a Dask worker takes from its own environment
        self._worker_url = registry.engine.url.render_as_string(hide_password=scheduler is not None)
        self.workers = int(workers or os.cpu_count() or 1)
        self.capacity = self.workers
        self.scheduler = scheduler
        self.max_attempts = int(max_attempts)
        self.drain_s = float(drain_s)
        self._running: dict[str, Any] = {}         # job id -> future
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._executor: concurrent.futures.Executor | None = None
        self._dask: DaskClient | None = None
        self._started: dict[str, tuple[float, str]] = {}   # job id -> (when its run began, its kind)
        self._pool_of: dict[str, Any] = {}                 # job id -> the executor it was submitted to
        self.metrics: Metrics | None = None                # the app's, set by create_app

    # -- the life of the runner ---------------------------------------------------------------------------

    def start(self) -> None:
        """Queue again what a previous server left running, start the executor and the dispatcher."""
        self.recover()
        if self.scheduler is not None:
            from distributed import Client

            try:
                self._dask = Client(self.scheduler, timeout="20s")
            except (OSError, TimeoutError) as exc:
                raise InputError(f"no Dask scheduler answers at {self.scheduler} ({exc})") from None
            self._executor = self._dask.get_executor(pure=False)
            self.capacity = max(1, sum(self._dask.nthreads().values()))
        else:
            self._executor = self._pool()
            self.capacity = self.workers
        self._thread = threading.Thread(target=self._loop, name="calib-jobs", daemon=True)
        self._thread.start()

    def _pool(self) -> concurrent.futures.ProcessPoolExecutor:
        return concurrent.futures.ProcessPoolExecutor(max_workers=self.workers,
                                                      mp_context=multiprocessing.get_context("spawn"),
                                                      initializer=ignore_sigterm)

    def stop(self) -> None:
        """Stop taking jobs; wait up to ``drain_s`` for the running ones (their results are kept); what is
        still running after that is handed back, queued (:meth:`_hand_back`)."""
        self._stopping.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(self.drain_s + 5)
        if self._dask is not None:
            self._dask.close()
        elif self._executor is not None:
            if self._running:   # workers still running a job past the drain would hold the exit: ended
                end_pool(self._executor)
            else:               # idle workers: a clean exit (the pool's semaphores released, none leaked)
                self._executor.shutdown(wait=True)
        self._hand_back()

    def _hand_back(self) -> None:
        """The jobs still running when the drain ran out, queued again at once (another server, or this one's
        next start, takes them), their run not counted against them."""
        left = list(self._running)
        if not left:
            return
        with self.registry.session() as session, session.begin():
            session.execute(update(Job).where(Job.id.in_(left), Job.state == "running",
                                              Job.lease_owner == self.instance)
                            .values(state="queued", progress=0.0, updated_at=now(), lease_owner=None,
                                    lease_until=None, interruptions=Job.interruptions + 1))
        log.warning("%d running job(s) handed back at the end of the drain", len(left),
                    extra={"event": "handed_back", "jobs": left})
        self._running.clear()

    def cancel(self, job_id: str, token: Any) -> dict:
        """Cancel a queued or running job (``DELETE /jobs/{id}``) for its owner or an admin: a queued one is never
        run; a running one stops at its next progress step (:mod:`calib.service.worker`), its result never
        written. Its record; :class:`Conflict` for a job that has ended."""
        from .tokens import allows

        with self.registry.session() as session, session.begin():
            job = session.scalars(select(Job).where(Job.id == job_id).with_for_update()).first()
            if job is None:
                raise NotFound(f"no job {job_id}")
            if job.owner != token.id and not allows(token.role, "admin"):
                raise Forbidden(f"job {job_id} was queued by another token: only it or an admin may cancel it")
            done = cast(CursorResult[Any], session.execute(
                update(Job).where(Job.id == job_id, Job.state.in_(("queued", "running"))).values(
                    state="cancelled", progress=1.0, updated_at=now(), error=f"cancelled by token {token.id}",
                    lease_owner=None, lease_until=None))).rowcount
            if done != 1:
                raise Conflict(f"job {job_id} has ended ({job.state}): there is nothing to cancel")
            record = job_record(cast(Job, session.get(Job, job_id, populate_existing=True)))
        log.info("job %s cancelled", job_id, extra={"job": job_id, "event": "cancelled", "token": token.id})
        return record

    def recover(self) -> None:
        """Jobs left ``running`` when the registry is this server's alone (SQLite: one process): queued again at
        once, the run counted as an interruption, never as the job's failure. On a shared database nothing is
        touched here: a job whose lease runs out (its server died) is taken by whichever server claims it next
        (:meth:`_claim_one`), this one included."""
        if self.registry.engine.dialect.name != "sqlite":
            return
        with self.registry.session() as session, session.begin():
            stamp = now()
            session.execute(update(Job).where(Job.state == "running", Job.interruptions + 1 >= MAX_INTERRUPTIONS)
                            .values(**self._spent(stamp), interruptions=Job.interruptions + 1))
            moved = cast(CursorResult[Any], session.execute(
                update(Job).where(Job.state == "running")
                .values(state="queued", progress=0.0, updated_at=stamp, lease_owner=None, lease_until=None,
                        interruptions=Job.interruptions + 1))
            ).rowcount
        if moved:
            log.warning("%d interrupted job(s) queued again", moved, extra={"event": "recovered", "jobs": moved})

    def counts(self) -> dict[str, int]:
        """The registry's jobs by state (every state, 0 where none): the metrics' gauges."""
        with self.registry.session() as session:
            rows = session.execute(select(Job.state, func.count()).group_by(Job.state)).all()
        found = {state: int(count) for state, count in rows}
        return {state: found.get(state, 0) for state in JOB_STATES}

    def not_ready(self) -> str:
        """Why the runner takes no work now (draining, its dispatcher gone), or ``""``."""
        if self._stopping.is_set():
            return "draining (SIGTERM): no new work taken"
        if self._thread is None or not self._thread.is_alive():
            return "the job dispatcher is not running"
        return ""

    # -- accepting and reporting --------------------------------------------------------------------------

    def submit(self, kind: str, payload: dict, instrument: str, owner: str | None = None,
               key: str | None = None) -> dict:
        """Accept a job (its row, ``queued``): what :meth:`record` gives for it. ``owner``: the token that
        queues it, whose unfinished jobs may number at most :attr:`queue_per_token`
        (:class:`calib.core.errors.Overloaded`, a 429, beyond). ``key``: the request's ``Idempotency-Key``: the
        same key from the same token again is the job it made (a client's retry makes no second job); with
        another request, :class:`Conflict`."""
        if kind not in KINDS:
            raise InputError(f"unknown job kind {kind!r}")
        body = dumps(dict(payload, instrument=instrument))
        if key is not None:
            check_key(key)
            earlier = self._keyed(owner, key, kind, body)
            if earlier is not None:
                return earlier
        stamp = now()
        job = Job(id=new_id(), kind=kind, owner=owner, idempotency_key=key, state="queued", progress=0.0,
                  attempts=0, interruptions=0, failures=0, payload=body, created_at=stamp, updated_at=stamp)
        try:
            with self.registry.session() as session, session.begin():
                if owner is not None:      # the token's row locked (PostgreSQL): one count and insert at a time
                    session.execute(select(Token.id).where(Token.id == owner).with_for_update())
                    waiting = session.scalar(select(func.count()).select_from(Job).where(
                        Job.owner == owner, Job.state.in_(("queued", "running"))))
                    if (waiting or 0) >= self.queue_per_token:
                        raise Overloaded(f"this token has {waiting} jobs queued or running, its limit (the server's "
                                         f"--queue-per-token {self.queue_per_token}): wait for some to end",
                                         retry_after_s=max(5.0, 2.0 * (waiting or 0) / max(self.capacity, 1)))
                session.add(job)
        except IntegrityError:                       # the same key at the same moment: the other request's job
            earlier = self._keyed(owner, key, kind, body) if key is not None else None
            if earlier is None:
                raise
            return earlier
        log.info("job %s queued", job.id, extra={"job": job.id, "kind": kind, "event": "queued", "token": owner,
                                                 "instrument": instrument})
        self._wake.set()
        return job_record(job)

    def _keyed(self, owner: str | None, key: str, kind: str, body: str) -> dict | None:
        """The job an earlier request with this ``Idempotency-Key`` made, if any; :class:`Conflict` if that request
        was another."""
        with self.registry.session() as session:
            earlier = session.scalars(select(Job).where(Job.owner == owner, Job.idempotency_key == key)).first()
        if earlier is None:
            return None
        if earlier.kind != kind or json.loads(earlier.payload) != json.loads(body):
            raise Conflict(f"Idempotency-Key {key!r} was used for another request (job {earlier.id}): a key names "
                           "one request; use a new key for a new one")
        return job_record(earlier)

    def record(self, job_id: str) -> dict:
        """A job's record (:func:`job_record`); :class:`NotFound` if there is no such job."""
        with self.registry.session() as session:
            return job_record(found(session, Job, job_id, "job"))

    def recent(self, limit: int = 50, state: str | None = None) -> list[dict]:
        """The records of the ``limit`` most recent jobs (in ``state``, if given), newest first."""
        return self.page(Page(limit=int(limit)), state)[0]

    def page(self, page: Page, state: str | None = None) -> tuple[list[dict], str | None]:
        """A page of the jobs (in ``state``, if given), newest first, and the cursor after it."""
        query = select(Job) if state is None else select(Job).where(Job.state == state)
        with self.registry.session() as session:
            rows = list(session.scalars(after_newest_first(query, Job.created_at, Job.id, page)))
        kept, cursor = cut(rows, page, lambda row: (row.created_at, row.id))
        return [job_record(job) for job in kept], cursor

    # -- the dispatcher -----------------------------------------------------------------------------------

    def _renew(self) -> None:
        """This server's leases on its running jobs, renewed (every third of :attr:`lease_s`)."""
        if not self._running or time.monotonic() - self._renewed < self.lease_s / 3:
            return
        stamp = now()
        with self.registry.session() as session, session.begin():
            session.execute(update(Job).where(Job.id.in_(list(self._running)), Job.state == "running",
                                              Job.lease_owner == self.instance)
                            .values(lease_until=stamp + dt.timedelta(seconds=self.lease_s)))
        self._renewed = time.monotonic()

    def _loop(self) -> None:
        deadline = None
        while True:
            try:
                self._renew()
                self._collect()
                if self._stopping.is_set():
                    deadline = deadline or time.monotonic() + self.drain_s
                    if not self._running or time.monotonic() > deadline:
                        return
                else:
                    self._claim()
            except Exception:                       # the registry unreachable a moment: try again
                log.exception("job dispatcher")
            self._wake.wait(POLL_S)
            self._wake.clear()

    def _claim(self) -> None:
        while len(self._running) < self.capacity:
            claimed = self._claim_one()
            if claimed is None:
                return
            job, work = claimed
            try:
                future = cast(concurrent.futures.Executor, self._executor).submit(   # made by start()
                    run_job, job.id, self._worker_url, *work)
            except concurrent.futures.BrokenExecutor:      # a worker died: a new pool, the job (not run) queued
                self._restart_pool()
                self._requeue(job.id, "its worker pool broke before it started", failure=False)
                continue
            future.add_done_callback(lambda _f: self._wake.set())
            self._running[job.id] = future
            self._pool_of[job.id] = self._executor
            self._started[job.id] = (time.monotonic(), job.kind)
            log.info("job %s started", job.id, extra={"job": job.id, "kind": job.kind, "event": "started",
                                                      "attempt": job.attempts})      # the claim's, updated

    def _restart_pool(self) -> None:
        """A new worker pool after one of its workers died (counted in the metrics); the broken one shut down."""
        log.warning("a worker process died: its pool is made again", extra={"event": "worker_restart"})
        if self.metrics is not None:
            self.metrics.worker_restarts.inc()
        broken = self._executor
        self._executor = self._pool()
        if broken is not None:
            broken.shutdown(wait=False, cancel_futures=True)

    def _claim_one(self) -> tuple[Job, tuple[Any, ...]] | None:
        """The oldest job this server may run: queued, or running under a lease that ran out (its server died:
        an interruption, not a failure), locked with ``FOR UPDATE SKIP LOCKED`` where the database has it, and
        taken by a conditional update (of two servers, one gets it); then held by this server's lease. Each try
        is its own transaction, committed before the next (SQLite holds one writer at a time)."""
        while True:
            stamp = now()
            with self.registry.session() as session, session.begin():
                takeable = or_(Job.state == "queued", and_(Job.state == "running", Job.lease_until < stamp))
                job = session.scalars(select(Job).where(takeable).order_by(Job.created_at, Job.id).limit(1)
                                      .with_for_update(skip_locked=True)).first()
                if job is None:
                    return None
                lost, previous, state = job.state == "running", job.lease_owner, job.state
                spent = lost and job.interruptions + 1 >= MAX_INTERRUPTIONS
                taken = cast(CursorResult[Any], session.execute(
                    update(Job).where(Job.id == job.id, Job.state == state, takeable).values(
                        **(self._spent(stamp) if spent else dict(
                            state="running", attempts=Job.attempts + 1, progress=STARTED, updated_at=stamp,
                            lease_owner=self.instance, lease_until=stamp + dt.timedelta(seconds=self.lease_s),
                            interruptions=Job.interruptions + int(lost)))))
                ).rowcount
            if taken != 1 or spent:                  # another server took it, or it is failed: the next one
                continue
            if lost:
                log.warning("job %s taken over: its server's lease ran out", job.id,
                            extra={"job": job.id, "event": "taken_over", "from": previous})
            try:
                return job, self._work(job)
            except InputError as exc:                # its capture or calibration is gone: failed, said why
                self._finish(job.id, error=str(exc))
            except Exception as exc:                 # a payload this server cannot read: failed, not stuck
                self._finish(job.id, error=f"internal error: {type(exc).__name__}: {exc}")

    @staticmethod
    def _spent(stamp: dt.datetime) -> dict[str, Any]:
        """The columns of a job failed for its :data:`MAX_INTERRUPTIONS`."""
        return dict(state="failed", progress=1.0, updated_at=stamp, lease_owner=None, lease_until=None,
                    error=f"its server stopped while it ran {MAX_INTERRUPTIONS} times: not run again")

    def _work(self, job: Job) -> tuple:
        """What the worker runs for ``job``: the work layer's function and its arguments
        (:mod:`calib.calibration.work`, as ``calib batch`` runs it)."""
        from calib.calibration.settings import Settings
        from calib.calibration.work import run_joint, run_one

        payload = json.loads(job.payload)
        if job.kind == "joint":
            settings = Settings.from_record(payload.get("options", {}), joint=True)
            paths, specs = zip(*(self._capture_spec(c, settings) for c in payload["captures"]))
            return run_joint, list(map(str, paths)), list(specs), list(payload["captures"])
        if job.kind == "measurement":
            path, spec = self._capture_spec(payload["capture"], None)
            return run_one, str(path), replace(spec, calibration=self._calibration_file(payload["calibration"]))
        settings = Settings.from_record(payload.get("options", {}))
        if settings.prepare.fiber_range_m is None and not settings.prepare.peak_map:
            settings = settings.with_prepare(peak_map=self._peak_map(payload["capture"]))
        path, spec = self._capture_spec(payload["capture"], settings)
        return run_one, str(path), replace(spec, keep_calibration=True)

    def _peak_map(self, capture_id: str) -> tuple[tuple[float, str], ...]:
        """The peak map of the latest successful calibration of the capture's instrument (what a new calibration
        of it matches first), or none."""
        from calib.calibration.calfile import Calibration as CalibrationFile

        with self.registry.session() as session:
            capture = session.get(Capture, capture_id)
            if capture is None:
                return ()
            rows = session.scalars(select(Calibration).where(Calibration.instrument == capture.instrument)
                                   .order_by(Calibration.created_at.desc(), Calibration.id.desc()).limit(20)).all()
            records = [json.loads(row.record) for row in rows]
        for record in records:
            stored = record.get("calibration_record")
            if isinstance(stored, dict) and stored.get("peak_map"):
                try:
                    return CalibrationFile.from_record(stored).peak_map_pairs()
                except InputError:
                    continue
        return ()

    def _capture_spec(self, capture_id: str, settings: Settings | None) -> tuple[Path, WorkSpec]:
        """The stored capture's file and how to read it, with ``settings``."""
        from calib.calibration.work import WorkSpec
        from calib.io.layout import Layout

        with self.registry.session() as session:
            row = session.get(Capture, capture_id)
        if row is None:
            raise InputError(f"capture {capture_id} is no longer stored")
        reading = json.loads(row.reading)
        spec = WorkSpec(layout=Layout.from_record(reading["layout"]), scalars=reading["options"], settings=settings,
                        max_samples=self.store.max_samples, sha256=row.sha256)
        return self.store.root / row.path, spec

    def _calibration_file(self, calibration_id: str) -> CalibrationFile:
        """The stored calibration (what ``calib calibrate --save`` writes) of a calibration record."""
        from calib.calibration.calfile import Calibration as CalibrationFile

        try:
            with self.registry.session() as session:
                row = found(session, Calibration, calibration_id, "calibration")
        except NotFound:
            raise InputError(f"calibration {calibration_id} is no longer stored") from None
        record = json.loads(row.record)
        if record.get("calibration_record") is None:
            raise InputError(f"calibration {calibration_id} did not succeed ({record.get('status')}): it measures "
                             "nothing")
        return CalibrationFile.from_record(record["calibration_record"], origin=f"calibration {row.id}")

    def _collect(self) -> None:
        for job_id, future in list(self._running.items()):
            if not future.done():
                continue
            del self._running[job_id]
            began, kind = self._started.pop(job_id, (time.monotonic(), "?"))
            seconds = time.monotonic() - began
            pool = self._pool_of.pop(job_id, None)
            try:
                row = future.result()
            except concurrent.futures.BrokenExecutor:
                # every job on the broken pool fails alike, whichever worker died: the death is a job's own
                # failure only where it ran alone on that pool; else an interruption of each
                sharers = [j for j, p in self._pool_of.items() if p is pool]
                for other in sharers:
                    self._running.pop(other, None)
                    self._started.pop(other, None)
                    self._pool_of.pop(other, None)
                    self._requeue(other, "a worker process of its pool died", failure=False)
                if self._executor is pool:
                    self._restart_pool()
                self._requeue(job_id, "its worker process died", failure=not sharers)
                continue
            except Exception as exc:                  # a Dask worker lost, a cancelled future
                self._requeue(job_id, f"{type(exc).__name__}: {exc}", failure=False)
                continue
            state = "failed" if "error" in row else "succeeded"
            if self.metrics is not None:
                self.metrics.job_seconds.labels(kind, state).observe(seconds)
            log.info("job %s %s", job_id, state, extra={"job": job_id, "kind": kind, "event": state,
                                                        "seconds": round(seconds, 3)})
            if "error" in row:
                self._finish(job_id, error=row["error"])
            else:
                self._finish(job_id, row=row)

    def _requeue(self, job_id: str, reason: str, *, failure: bool = True) -> None:
        """A run that ended without a row: queued again, by a conditional update (a job cancelled, ended or
        taken by another server meanwhile is left as it is). ``failure``: the job's own (its worker died, and it
        alone ran on that pool), of which :attr:`max_attempts` fail it; else an interruption, never held
        against it but by :data:`MAX_INTERRUPTIONS`."""
        mine = and_(Job.id == job_id, Job.state == "running",
                    or_(Job.lease_owner.is_(None), Job.lease_owner == self.instance))
        stamp = now()
        with self.registry.session() as session, session.begin():
            job = session.scalars(select(Job).where(mine).with_for_update()).first()
            if job is None:
                return
            failures, interruptions = job.failures + int(failure), job.interruptions + int(not failure)
            if failures >= self.max_attempts:
                values: dict[str, Any] = dict(state="failed", progress=1.0, error=f"{reason}, {failures} times: "
                                              "not run again")
            elif interruptions >= MAX_INTERRUPTIONS:
                values = self._spent(stamp)
            else:
                values = dict(state="queued", progress=0.0)
            session.execute(update(Job).where(mine).values(
                **{"lease_owner": None, "lease_until": None, "updated_at": stamp, **values},
                failures=failures, interruptions=interruptions))
        self._wake.set()

    def _finish(self, job_id: str, *, row: dict | None = None, error: str | None = None) -> None:
        """The job's end, in one transaction with the record it made; nothing if a run of it ended it first
        (the conditional update: of two, the second waits for the first and then finds it ended). An error says
        no path of the server's (the capture's id instead) and is clipped (:func:`calib.service.limits.clip`)."""
        if error is not None:
            error = clip(self.store.scrub(error))
        with self.registry.session() as session, session.begin():
            stamp = now()
            made = new_id() if row is not None else None
            holder = or_(Job.lease_owner.is_(None), Job.lease_owner == self.instance)
            ended = cast(CursorResult[Any], session.execute(
                update(Job).where(Job.id == job_id, Job.state.in_(("running", "queued")),
                                  holder if row is None else true())
                .values(state="succeeded" if row is not None else "failed", result=made, error=error, progress=1.0,
                        updated_at=stamp))
            ).rowcount
            if ended != 1 or row is None:
                return
            job = cast(Job, session.get(Job, job_id))       # the row the update above just ended
            payload = json.loads(job.payload)
            record = {k: v for k, v in row.items() if k not in RECORD_DROPPED}
            if job.kind == "measurement":
                session.add(Measurement(id=made, instrument=payload["instrument"], capture=payload["capture"],
                                        calibration=payload["calibration"], record=dumps(record), created_at=stamp))
            else:
                kept = {**record, "calibration_record": row.get("calibration_record")}
                session.add(Calibration(id=made, instrument=payload["instrument"], capture=payload.get("capture"),
                                        record=dumps(kept), created_at=stamp))


IDEMPOTENCY_KEY = re.compile(r"[A-Za-z0-9._:-]{1,128}")


def check_key(key: str) -> str:
    """An ``Idempotency-Key``: 1 to 128 letters, digits, ``.``, ``_``, ``:``, ``-`` (a UUID is one)."""
    if not IDEMPOTENCY_KEY.fullmatch(key):
        raise InputError(f"Idempotency-Key {key[:40]!r} is not 1 to 128 letters, digits, '.', '_', ':' or '-' "
                         "(a UUID will do)")
    return key


def job_record(job: Job) -> dict:
    """What the API answers of a job: its columns but the payload and the lease, its instrument taken from it,
    ISO times."""
    return {"id": job.id, "kind": job.kind, "state": job.state, "progress": job.progress, "result": job.result,
            "error": job.error, "attempts": job.attempts, "interruptions": job.interruptions or 0,
            "failures": job.failures or 0, "instrument": json.loads(job.payload).get("instrument"),
            "created_at": iso(job.created_at), "updated_at": iso(job.updated_at)}


__all__ = ["JobRunner", "KINDS", "MAX_ATTEMPTS", "check_calibration_options", "job_record"]
