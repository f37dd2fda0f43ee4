"""A client of the calibration service (``calib serve``), for notebooks and lab scripts: :class:`Client`.

>>> with calib.Client("http://127.0.0.1:8000", token) as service:          # doctest: +SKIP
...     capture = service.upload("capture.npz", "bench-7")
...     job = service.wait(service.calibrate(capture["id"]))
...     record = service.calibration(job["result"])

Each method is one route of ``/api/v1`` and returns its JSON: the same records the routes answer, which are
those ``calib calibrate --json`` and ``calib measure --json`` print (plus ``id``, ``instrument``,
``capture``, ``created_at``). A refusal is a :class:`calib.core.errors.ServiceError` (an :class:`InputError`)
carrying the HTTP status and the server's ``detail``; a job that fails is a :class:`calib.core.errors.JobFailed`
from :meth:`Client.wait`. Needs httpx (``pip install 'fmcw-calib[service]'``).
"""

from __future__ import annotations

import contextlib
import os
import random
import time
import uuid
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any
from urllib.parse import quote

from calib.core.errors import InputError, JobFailed, ServiceError
from calib.io.reading import OPTIONS, query_params

if TYPE_CHECKING:
    import httpx

API = "/api/v1"
TOKEN_VARIABLE = "CALIB_TOKEN"
"""The environment variable a token is read from when none is given (it then appears in no process list)."""
FINISHED = ("succeeded", "failed", "cancelled")
RETRIED = (429, 502, 503, 504)
"""Answers a request is tried again after (:class:`Client`'s ``retries``)."""
MAX_WAIT_S = 30.0
"""The longest wait between two tries (s)."""


def _keyed() -> dict[str, str]:
    """The headers of a job request: a fresh ``Idempotency-Key``, the same for each of its tries."""
    return {"Idempotency-Key": str(uuid.uuid4())}
CHUNK_BYTES = 1 << 20


CAPTURE_FLAGS = {option.name: option.flag for option in OPTIONS}
"""Mapping option -> query parameter of ``POST /captures``: ``reference_delay_s`` -> ``reference-delay``
(:data:`calib.io.reading.OPTIONS`)."""


def capture_params(**options: Any) -> dict[str, str]:
    """An upload's query parameters from the command line's mapping options, by their destination
    (``reference_delay_s``, ``columns``) or their flag's name (``reference_delay``); ``None`` is left out, a
    list of columns is joined with commas (:func:`calib.io.reading.query_params`)."""
    return query_params(options)


def _httpx() -> ModuleType:
    """httpx, imported when a client is made (the command line's parser names this module's constants)."""
    try:
        import httpx
    except ModuleNotFoundError as exc:      # pragma: no cover - the extra not installed
        raise InputError(f"the service's client needs {exc.name}: pip install 'fmcw-calib[service]'") from None
    return httpx


def _detail(answer: httpx.Response) -> str:
    """The server's message: ``detail`` of its JSON (FastAPI's validation errors joined), else its text."""
    try:
        detail = answer.json().get("detail")
    except (ValueError, AttributeError):
        detail = None
    if isinstance(detail, list):            # a request FastAPI's own validation refused
        detail = "; ".join(f"{'.'.join(map(str, d.get('loc', ())))}: {d.get('msg')}" if isinstance(d, dict)
                           else str(d) for d in detail)
    if not detail:
        detail = answer.text.strip()[:200] or answer.reason_phrase
    return str(detail)


class Client:
    """The calibration service at ``url``, with a bearer token.

    Parameters
    ----------
    url : str
        The server, ``http://HOST:PORT`` (the routes' ``/api/v1`` is added).
    token : str, optional
        A token of ``calib token create`` (``<id>.<secret>``); default: the environment variable
        ``CALIB_TOKEN``.
    timeout : float
        Seconds each request may wait for the connection and for each read or write (s).
    retries : int
        How often a request that may be repeated is tried again, with exponential backoff (0.5, 1, 2, ... s with
        jitter; a ``Retry-After`` is honoured, up to :data:`MAX_WAIT_S`), when no server answers (a replica
        restarting) or one answers 429, 502, 503 or 504: reads, an upload (content-addressed: the same bytes are
        the same capture) and job requests, which carry an ``Idempotency-Key`` so that a retry makes no second
        job.

    A context manager: leaving it closes the connection (or call :meth:`close`).
    """

    def __init__(self, url: str, token: str | None = None, *, timeout: float = 60.0, retries: int = 4) -> None:
        token = token or os.environ.get(TOKEN_VARIABLE)
        if not token:
            raise InputError(f"no token: give one (calib token create makes it) or set {TOKEN_VARIABLE}")
        if not url.startswith(("http://", "https://")):
            raise InputError(f"the server's URL must start with http:// or https://, got {url[:80]!r}")
        self.url = url.rstrip("/")
        self.retries = max(0, int(retries))
        self._http: httpx.Client = _httpx().Client(base_url=self.url + API, timeout=timeout,
                                                   headers={"Authorization": f"Bearer {token}"})

    def __repr__(self) -> str:
        return f"Client({self.url!r})"

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the connection (what leaving the context manager does)."""
        self._http.close()

    @staticmethod
    def _pause(attempt: int, retry_after: str | None) -> None:
        """Wait before try ``attempt + 2``: the server's ``Retry-After`` (seconds), else 0.5 s doubled each try,
        with jitter; at most :data:`MAX_WAIT_S`."""
        try:
            wait = float(retry_after) if retry_after is not None else 0.5 * 2**attempt * (0.5 + random.random())
        except ValueError:
            wait = 0.5 * 2**attempt
        time.sleep(min(max(wait, 0.0), MAX_WAIT_S))

    def _request(self, method: str, route: str, **kwargs: Any) -> Any:
        """The JSON answer of ``method route`` (under ``/api/v1``); a refusal or no answer as :class:`ServiceError`."""
        return self._answer(method, route, **kwargs).json()

    def _all(self, route: str, params: dict[str, str] | None = None) -> list[dict]:
        """Every row of a list, page after page (its ``X-Next-Cursor``, :mod:`calib.service.pages`)."""
        params = dict(params or {}, limit="1000")
        rows: list[dict] = []
        while True:
            answer = self._answer("GET", route, params=params)
            rows += answer.json()
            cursor = answer.headers.get("x-next-cursor")
            if not cursor:
                return rows
            params["cursor"] = cursor

    def _answer(self, method: str, route: str, *, body: Callable[[], Any] | None = None, **kwargs: Any) -> Any:
        """The answer of ``method route``, tried again as :attr:`retries` says; a refusal or no answer as
        :class:`ServiceError`. ``body()`` makes the request's content afresh for each try (a file's chunks)."""
        httpx = _httpx()
        for attempt in range(self.retries + 1):
            last = attempt == self.retries
            try:
                with contextlib.ExitStack() as stack:
                    content = {"content": stack.enter_context(body())} if body is not None else {}
                    answer = self._http.request(method, route, **kwargs, **content)
            except httpx.TimeoutException as exc:
                if not last and not isinstance(exc, httpx.ReadTimeout):
                    self._pause(attempt, None)
                    continue
                raise ServiceError(f"the service at {self.url} did not answer {method} {API}{route} in time "
                                   f"({type(exc).__name__})") from None
            except httpx.TransportError as exc:
                if not last:
                    self._pause(attempt, None)
                    continue
                raise ServiceError(f"no calibration service answers at {self.url} ({type(exc).__name__}: {exc})") \
                    from None
            if answer.status_code in RETRIED and not last:
                self._pause(attempt, answer.headers.get("retry-after"))
                continue
            break
        if answer.status_code >= 400:
            detail = _detail(answer)
            raise ServiceError(f"{method} {API}{route}: {answer.status_code} {detail}", status=answer.status_code,
                               detail=detail)
        return answer

    # -- captures -------------------------------------------------------------------------------------

    def upload(self, source: str | os.PathLike | bytes, instrument: str, **options: Any) -> dict:
        """Store a capture file (a path, or its bytes) for ``instrument``: its record (``id`` is its sha256;
        the same bytes again are the same capture).

        Parameters
        ----------
        source : str, os.PathLike or bytes
            The capture file: its path, or its bytes.
        instrument : str
            The id of the instrument it was taken with.
        **options
            The command line's mapping options (``format``, ``fs``, ``reference_delay_s``, ``columns``,
            ``dtype``, ...), for files that need them (CSV, raw binary).
        """
        params = dict(capture_params(**options), instrument=instrument)
        headers = {"Content-Type": "application/octet-stream"}
        if isinstance(source, (bytes, bytearray, memoryview)):
            return self._request("POST", "/captures", params=params, content=bytes(source), headers=headers)
        path = Path(source)
        headers["Content-Length"] = str(path.stat().st_size)    # a body over the limit is refused at once

        @contextlib.contextmanager
        def chunks() -> Iterator[Iterator[bytes]]:               # the file read afresh for each try
            with open(path, "rb") as fh:
                yield iter(lambda: fh.read(CHUNK_BYTES), b"")

        return self._answer("POST", "/captures", params=params, body=chunks, headers=headers).json()

    def captures(self, instrument: str | None = None) -> list[dict]:
        """The stored captures (of ``instrument``), newest first."""
        return self._all("/captures", {} if instrument is None else {"instrument": instrument})

    def capture(self, capture_id: str) -> dict:
        """A stored capture's record."""
        return self._request("GET", f"/captures/{_segment(capture_id)}")

    # -- jobs -----------------------------------------------------------------------------------------

    def calibrate(self, capture_id: str, method: str = "sweep", **options: Any) -> str:
        """Start calibrating a stored capture: the job's id.

        Parameters
        ----------
        capture_id : str
            The stored capture's id.
        method : str
            The search strategy, one of ``estimators.METHODS`` (``calib calibrate --method``).
        **options
            Those of ``calib calibrate`` (``points``, ``bounds``, ``order``, ``criterion``, ``window``, ...),
            checked before the job exists.
        """
        return self._request("POST", "/calibrations", json={"capture": capture_id, "method": method,
                                                            "options": options}, headers=_keyed())["job"]

    def calibrate_joint(self, capture_ids: Iterable[str], **options: Any) -> str:
        """Start one calibration over several captures of one instrument: the job's id."""
        return self._request("POST", "/calibrations", json={"captures": list(capture_ids), "joint": True,
                                                            "options": options}, headers=_keyed())["job"]

    def measure(self, capture_id: str, calibration_id: str) -> str:
        """Start measuring a stored capture with a stored calibration of its instrument: the job's id."""
        return self._request("POST", "/measurements", json={"capture": capture_id,
                                                            "calibration": calibration_id}, headers=_keyed())["job"]

    def job(self, job_id: str) -> dict:
        """A job's record: ``state`` (queued, running, succeeded, failed), ``progress``, ``result``, ``error``."""
        return self._request("GET", f"/jobs/{_segment(job_id)}")

    def jobs(self, state: str | None = None, limit: int = 50) -> list[dict]:
        """The most recent jobs (in ``state``), newest first."""
        params = {"limit": limit} if state is None else {"limit": limit, "state": state}
        return self._request("GET", "/jobs", params=params)

    def wait(self, job_id: str, *, timeout: float = 600.0, poll: float = 0.25) -> dict:
        """Poll a job until it has finished: its record, ``succeeded`` (its ``result`` is the record's id).

        Parameters
        ----------
        timeout : float
            How long to wait (s): past it, :class:`TimeoutError` (the job goes on on the server).
        poll : float
            Seconds between polls (s).

        Raises
        ------
        calib.core.errors.JobFailed
            The job failed, or was cancelled: its ``error`` says why.
        """
        deadline = time.monotonic() + timeout
        while True:
            record = self.job(job_id)
            if record["state"] in ("failed", "cancelled"):
                raise JobFailed(record)
            if record["state"] == "succeeded":
                return record
            if time.monotonic() + poll > deadline:
                raise TimeoutError(f"job {job_id} is still {record['state']} after {timeout:g} s (it goes on: "
                                   f"GET {API}/jobs/{job_id})")
            time.sleep(poll)

    # -- records --------------------------------------------------------------------------------------

    def calibration(self, calibration_id: str) -> dict:
        """A calibration's record: every key of ``calib calibrate --json``, and ``id``, ``instrument``,
        ``capture``, ``created_at``."""
        return self._request("GET", f"/calibrations/{_segment(calibration_id)}")

    def measurement(self, measurement_id: str) -> dict:
        """A measurement's record: every key of ``calib measure --json``, and its ids."""
        return self._request("GET", f"/measurements/{_segment(measurement_id)}")

    def instruments(self) -> list[dict]:
        """Every instrument a capture was uploaded for, with its number of captures."""
        return self._all("/instruments")

    def calibrations(self, instrument: str) -> list[dict]:
        """The instrument's calibrations, newest first."""
        return self._all(f"/instruments/{_segment(instrument)}/calibrations")

    def drift(self, instrument: str) -> dict:
        """The coefficient of the instrument's successful calibrations over time, with ``alert`` where one
        differs from the one before by more than 3 combined standard deviations."""
        return self._request("GET", f"/instruments/{_segment(instrument)}/drift")


def _segment(value: str) -> str:
    """``value`` as one path segment: a ``/`` in it cannot reach another route, nor can ``..``."""
    if str(value) in ("", ".", ".."):
        raise InputError(f"{str(value)!r} is not an id")
    return quote(str(value), safe="")


__all__ = ["Client", "CAPTURE_FLAGS", "TOKEN_VARIABLE", "capture_params"]
