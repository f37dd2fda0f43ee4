"""Reading an upload in a process of its own, under a memory limit: what a capture file decodes to never
lands in the API's process.

:class:`Decoder` keeps spawned worker processes (``spawn``, not ``fork``: the API's threads and sockets stay
behind), each limited to ``memory_mb`` of address space beyond what it holds once started
(``RLIMIT_AS``). A worker reads the file with the command line's own reader
(:func:`calib.io.formats.load_capture`, which refuses a channel over ``max_samples`` from the file's headers
before decoding it) and returns what the registry keeps of it. A file that needs more memory than the limit
fails in its worker, which answers :class:`calib.core.errors.TooLarge` (413); a worker that dies
(killed for memory, a crash in a C library) is replaced and the upload refused, saying so.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
import os
import threading
from typing import Any

from calib.core.errors import InputError, Overloaded, TooLarge

from .worker import end_pool

MEMORY_MB = 2048
"""A decoding worker's memory beyond its start (MiB): the paper's 2 s at 8 MHz are 256 MiB as float64."""
TIMEOUT_S = 300.0
"""The longest an upload's reading may take (s); its worker is ended after that."""
WAITING_PER_WORKER = 4
"""Uploads read or waiting per decoding worker; one more is 429 (the API's threads stay free)."""


def _limit_memory(memory_bytes: int) -> None:
    """A worker's initializer: its address space limited to what it holds now plus ``memory_bytes``."""
    try:
        import resource
    except ImportError:         # not POSIX: no limit to set
        return
    with open("/proc/self/status") as fh:
        size_kb = next((int(line.split()[1]) for line in fh if line.startswith("VmSize:")), 0)
    limit = size_kb * 1024 + int(memory_bytes)
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


def decode(path: str, layout_record: dict[str, Any], scalars: dict[str, Any], max_samples: int) -> dict[str, Any]:
    """On a worker: the capture file ``path`` read as ``layout_record`` and ``scalars`` say; what the registry
    keeps of it (``samples``, ``fs``, ``reference_delay_s``), or ``{"error": message, "status": 413 or 422}``."""
    from calib.io.formats import load_capture
    from calib.io.layout import Layout

    try:
        capture = load_capture(path, layout=Layout.from_record(layout_record), max_samples=max_samples, **scalars)
    except TooLarge as exc:
        return {"error": str(exc), "status": 413}
    except InputError as exc:
        return {"error": str(exc), "status": 422}
    except MemoryError:
        return {"error": "decoding it needs more memory than the server's decoding limit (--decode-memory-mb)",
                "status": 413}
    except Exception as exc:        # a reader's own error (h5py's RuntimeError, scipy's MatReadError): unreadable
        return {"error": f"not a readable capture ({type(exc).__name__}: {str(exc)[:300]})", "status": 422}
    return {"samples": capture.n_samples, "fs": capture.fs, "reference_delay_s": capture.reference_delay_s}


class Decoder:
    """Spawned, memory-limited workers that read uploads (:func:`decode`)."""

    def __init__(self, *, workers: int = 2, memory_mb: float = MEMORY_MB, timeout_s: float = TIMEOUT_S) -> None:
        if not memory_mb > 0:
            raise InputError(f"--decode-memory-mb must be > 0, got {memory_mb}")
        self.workers, self.memory_bytes = max(1, int(workers)), int(memory_mb * 2**20)
        self.timeout_s = float(timeout_s)
        self._slots = threading.BoundedSemaphore(WAITING_PER_WORKER * self.workers)
        self._lock = threading.Lock()
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None

    def _executor(self) -> concurrent.futures.ProcessPoolExecutor:
        with self._lock:
            if self._pool is None:
                self._pool = concurrent.futures.ProcessPoolExecutor(
                    max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
                    initializer=_limit_memory, initargs=(self.memory_bytes,))
            return self._pool

    def read(self, path: str | os.PathLike[str], layout_record: dict[str, Any], scalars: dict[str, Any],
             max_samples: int) -> dict[str, Any]:
        """What :func:`decode` gives for the file, read on a worker; :class:`TooLarge` or :class:`InputError`
        with the reader's message for a file that does not read within the limits."""
        if not self._slots.acquire(blocking=False):
            raise Overloaded(f"{WAITING_PER_WORKER * self.workers} uploads are being read already: try again "
                             "shortly", retry_after_s=5)
        try:
            pool = self._executor()
            future = pool.submit(decode, str(path), layout_record, dict(scalars), int(max_samples))
            try:
                out = future.result(timeout=self.timeout_s)
            except concurrent.futures.TimeoutError:
                self._discard(pool, kill=True)
                raise TooLarge(f"reading the upload took longer than {self.timeout_s:g} s: nothing was stored") \
                    from None
            except concurrent.futures.BrokenExecutor:
                self._discard(pool)
                raise TooLarge("the upload's decoding worker died (over its memory limit, --decode-memory-mb "
                               f"{self.memory_bytes // 2**20}, or a crash in a reader): nothing was stored") from None
        finally:
            self._slots.release()
        if "error" in out:
            raise (TooLarge if out["status"] == 413 else InputError)(out["error"])
        return out

    def _discard(self, pool: concurrent.futures.ProcessPoolExecutor, *, kill: bool = False) -> None:
        """A broken or stuck pool dropped (a new one is made for the next upload); ``kill``: its workers ended."""
        with self._lock:
            if self._pool is pool:
                self._pool = None
        if kill:
            end_pool(pool)
        else:
            pool.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        """End the workers."""
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


__all__ = ["Decoder", "MEMORY_MB", "decode"]
