"""What runs a job on a worker (a spawned process of the server's pool, or a Dask worker): the work layer's
function, with its stages reported to the registry as the job's ``progress`` and a cancel request heard.

:func:`run_job` listens to the library's progress steps (:func:`calib.core.progress.listening`): each stage
it knows (:data:`STAGES`) maps its own share done onto a span of the job's progress, written to the job's
row at most every :data:`REPORT_S` seconds. At each report the worker reads the job's state: a job
``cancelled`` meanwhile (``DELETE /api/v1/jobs/{id}``) stops at that step, its result never written.

The worker ignores SIGTERM (:func:`ignore_sigterm`, the pool's initializer): systemd's stop signals the whole
process group, and a worker that died with it could not finish the job the server's drain waits for; the
server ends its workers itself once the drain is over.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from typing import Any

from calib.core.errors import InputError

STAGES = {"loading": (0.05, 0.15), "reference phase": (0.15, 0.55), "emcee": (0.55, 0.95),
          "captures": (0.05, 0.95)}
"""The span of a job's progress each of the library's long steps covers (by its label's start)."""
REPORT_S = 0.5
"""The shortest time between two progress writes of one job."""

_engines: dict[str, Any] = {}


class JobCancelled(Exception):
    """The job was cancelled while it ran: its work stops here."""


def end_pool(pool: Any) -> None:
    """A process pool ended now, its running work lost: its workers killed (they ignore SIGTERM), its waiting
    work cancelled. Python 3.11's pool has no public way to end a worker busy with a task."""
    for process in list(getattr(pool, "_processes", {}).values()):
        process.kill()
    pool.shutdown(wait=False, cancel_futures=True)


def ignore_sigterm() -> None:
    """A worker's initializer: SIGTERM ignored (the server ends its workers itself, after its drain)."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def resolve_url(url: str) -> str:
    """The registry's URL for a worker: ``url``, or where it comes without its password (a Dask task's), the
    worker's own from its environment (:func:`calib.service.registry.environment_url`)."""
    if "***" not in url:
        return url
    from .registry import environment_url

    try:
        return environment_url() or url
    except InputError:   # no password to be had: progress writes fail, and the job goes on without them
        return url


def _engine(url: str) -> Any:
    from sqlalchemy import create_engine

    url = resolve_url(url)
    if url not in _engines:
        _engines[url] = create_engine(url, pool_size=1, max_overflow=0) if not url.startswith("sqlite") \
            else create_engine(url)
    return _engines[url]


class Reporter:
    """The listener of one job's progress steps: maps them onto the job's progress and writes it, throttled;
    raises :class:`JobCancelled` once the job's state is ``cancelled``."""

    def __init__(self, job_id: str, url: str) -> None:
        self.job_id, self.url = job_id, url
        self.progress, self.written_at = 0.0, 0.0

    def __call__(self, label: str, fraction: float) -> None:
        """A progress step moved: the job's progress, written if the last write is old enough."""
        span = next((s for name, s in STAGES.items() if label.startswith(name)), None)
        if span is not None:
            self.progress = max(self.progress, span[0] + (span[1] - span[0]) * fraction)
        if time.monotonic() - self.written_at >= REPORT_S:
            self.write()

    def write(self) -> None:
        """The job's progress in its row, and whether it was cancelled (:class:`JobCancelled`)."""
        from sqlalchemy import text

        self.written_at = time.monotonic()
        try:
            with _engine(self.url).begin() as connection:
                connection.execute(text("UPDATE jobs SET progress = :p WHERE id = :id AND state = 'running' "
                                        "AND progress < :p"), {"p": round(self.progress, 4), "id": self.job_id})
                state = connection.execute(text("SELECT state FROM jobs WHERE id = :id"),
                                           {"id": self.job_id}).scalar()
        except Exception:           # the registry unreachable a moment: the job goes on, its progress later
            return
        if state == "cancelled":
            raise JobCancelled(f"job {self.job_id} was cancelled")


def run_job(job_id: str, url: str, function: Callable[..., dict[str, Any]], *args: Any) -> dict[str, Any]:
    """``function(*args)`` (:func:`calib.calibration.work.run_one`, ``run_joint``) with the job's stages
    reported (:class:`Reporter`); a cancelled job's row is ``{"error": ..., "cancelled": True}``."""
    from calib.core.progress import listening

    reporter = Reporter(job_id, url)
    try:
        with listening(reporter):
            row = function(*args)
    except JobCancelled as exc:
        return {"error": str(exc), "cancelled": True}
    if "JobCancelled" in str(row.get("error", "")):     # raised inside the work layer's failure_in
        row = {"error": f"job {job_id} was cancelled", "cancelled": True}
    return row


__all__ = ["JobCancelled", "end_pool", "REPORT_S", "Reporter", "STAGES", "ignore_sigterm", "run_job"]
