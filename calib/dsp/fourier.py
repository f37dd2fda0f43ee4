"""The discrete Fourier transforms of every stage: numpy's pocketfft, a batch of rows split over threads.

numpy (2.x) and scipy carry the same pocketfft; scipy's adds ``workers=``
(a batch of transforms on several threads) and ``next_fast_len``, but its
import (with ``scipy.special`` and its array-API layer) is a sizeable part of
a fresh process's first calibration (docs/benchmarks.md). numpy's transforms
release the GIL, so a batch split
into :func:`fft_workers` parts on a thread pool runs as fast as scipy's
workers; :func:`fast_length` picks the same sizes as ``next_fast_len``
(tests/test_fourier.py compares both with scipy's).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from concurrent.futures import ThreadPoolExecutor

    import numpy.typing as npt

MIN_SPLIT_POINTS = 1 << 16
"""A batch smaller than this many points is transformed on the calling thread (a thread's hand-off costs
more than the transform)."""


def fft_workers() -> int:
    """Threads a batch of transforms is split over: the cores this process may use, at most 2."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return max(1, min(2, cores))


_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()


def _executor() -> ThreadPoolExecutor:
    global _pool
    with _pool_lock:
        if _pool is None:
            from concurrent.futures import ThreadPoolExecutor

            _pool = ThreadPoolExecutor(max_workers=fft_workers(), thread_name_prefix="calib-fft")
        return _pool


def _forget_pool() -> None:
    """In a forked child the pool's threads do not exist: start a new pool when one is needed."""
    global _pool, _pool_lock
    _pool, _pool_lock = None, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def _rows(transform: Callable[[np.ndarray, np.ndarray], Any], x: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``transform(x[rows], out=out[rows])`` over the rows of a 2-D batch, split over the thread pool."""
    workers = fft_workers()
    if x.ndim != 2 or x.shape[0] < 2 or workers < 2 or x.size < MIN_SPLIT_POINTS:
        transform(x, out)
        return out
    edges = np.linspace(0, x.shape[0], min(workers, x.shape[0]) + 1).astype(int)
    parts = [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:])]
    futures = [_executor().submit(transform, x[part], out[part]) for part in parts[1:]]
    transform(x[parts[0]], out[parts[0]])                 # the calling thread takes the first part
    for future in futures:
        future.result()
    return out


def rfft(x: npt.ArrayLike, n: int | None = None) -> np.ndarray:
    """``numpy.fft.rfft(x, n)`` along the last axis (zero-padded or cropped to ``n``); the rows of a 2-D
    batch on :func:`fft_workers` threads."""
    x = np.asarray(x)
    size = x.shape[-1] if n is None else int(n)
    out = np.empty(x.shape[:-1] + (size // 2 + 1,), dtype=np.complex128)
    return _rows(lambda part, into: np.fft.rfft(part, size, axis=-1, out=into), x, out)


def ifft(x: npt.ArrayLike) -> np.ndarray:
    """``numpy.fft.ifft(x)`` along the last axis; the rows of a 2-D batch on :func:`fft_workers` threads."""
    x = np.asarray(x)
    out = np.empty(x.shape, dtype=np.complex128)
    return _rows(lambda part, into: np.fft.ifft(part, axis=-1, out=into), x, out)


def fast_length(target: int, *, real: bool = False) -> int:
    """The smallest length ``>= target`` that pocketfft transforms fastest: a product of 2, 3 and 5 for a real
    transform, of 2, 3, 5, 7 and 11 for a complex one (``scipy.fft.next_fast_len``'s rule)."""
    target = int(target)
    if target <= 6:
        return max(target, 1)
    best = 1 << (target - 1).bit_length()             # a power of two is always one
    primes = (2, 3, 5) if real else (2, 3, 5, 7, 11)
    products = [1]
    for prime in primes:                              # every product of these primes below ``best``
        grown = []
        for value in products:
            while value < best:
                grown.append(value)
                value *= prime
        products = grown
    return min([best] + [value for value in products if value >= target])



def shift(x: npt.ArrayLike, samples: float) -> np.ndarray:
    """``x`` read ``samples`` later, band-limited: ``y[j] = x(j + samples)`` (a fractional delay of ``-samples``,
    exact for a signal below Nyquist), what lies beyond the record read as zero. The record is zero-padded by
    more than ``|samples|`` so that the transform's wrap falls in the padding."""
    x = np.asarray(x, dtype=np.float64)
    if samples == 0 or x.size == 0:
        return x.copy()
    if not abs(samples) < x.size:
        raise ValueError(f"a shift of {samples} samples leaves nothing of a record of {x.size}")
    size = fast_length(x.size + int(np.ceil(abs(samples))) + 1, real=True)
    spectrum = rfft(x, size)
    spectrum *= np.exp(2j * np.pi * samples * np.fft.rfftfreq(size))
    return np.fft.irfft(spectrum, size)[: x.size]
