"""Writing files safely: atomic replacement, and JSON that is always valid.

Every file the tool writes (captures, calibration records, results, reports)
goes through :class:`atomic_path`: an interrupted run leaves the old file or
none, never half of one. JSON is written from :func:`jsonable` values with
``allow_nan=False``: numpy scalars become Python numbers, NaN becomes ``null``.
"""

from __future__ import annotations

import enum
import json
import math
import os
import tempfile
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np


def jsonable(value: Any) -> Any:
    """Plain Python types for ``json.dumps(..., allow_nan=False)``; non-finite floats become ``None``."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, enum.Enum):
        return value.name.lower()
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    return value


def dumps(record: Any, *, indent: int | None = None) -> str:
    """``record`` as JSON text: numpy scalars cast, no NaN."""
    return json.dumps(jsonable(record), indent=indent, allow_nan=False)


def write_json(path: str | os.PathLike, record: Any) -> Path:
    """Write ``record`` as JSON (numpy scalars cast, no NaN) atomically: the old file or the new, never half."""
    return write_text(path, dumps(record, indent=1) + "\n")


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return path


class atomic_path:
    """Context manager yielding a temporary path that replaces ``path`` on success."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)

    def __enter__(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part", dir=self.path.parent)
        os.close(fd)
        self.tmp = Path(tmp)
        return self.tmp

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> Literal[False]:
        if exc_type is None:
            place(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)
        return False


def place(tmp: str | os.PathLike, path: str | os.PathLike, *, durable: bool = False) -> None:
    """Move the finished temporary file ``tmp`` to ``path`` on the same file system in one step, with the
    permissions a new file gets. ``durable``: its bytes are on disk before the rename, and the rename after."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)   # mkstemp's 0600 is for the temporary only
    if durable:
        _fsync(tmp)
    os.replace(tmp, path)
    if durable:
        _fsync(Path(path).parent)


def _fsync(path: str | os.PathLike) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
