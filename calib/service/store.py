"""Content-addressed capture storage: ``DIR/captures/<first 2 hex>/<sha256>.<ext>``, a registry row each.

An upload is received into a temporary file in the data directory, hashed and counted as it is written
(past the size limit it is refused at once); then read by the same reader the command line uses
(:func:`calib.io.formats.load_capture`, with the command line's mapping options); only a capture that reads
is moved into place (fsync, rename) and given its row. The reading runs in a memory-limited worker process
(:class:`calib.service.decoding.Decoder`), never in the API's, and a channel over ``max_samples`` is refused from
the file's headers before it is decoded. Whatever fails on the way, the temporary file is
deleted and neither a file nor a row is left. The same bytes again are the same capture: the same id, one
file.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import re
import tempfile
import threading
from collections.abc import Iterable
from dataclasses import replace
from pathlib import Path

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError

from calib.core.errors import Conflict, InputError, NoSpace, NotFound, TooLarge
from calib.core.fileio import dumps, place
from calib.io.layout import MAX_SAMPLES
from calib.io.reading import ReadingOptions

from .decoding import Decoder
from .pages import MAX_LIMIT, Page, after_newest_first, cut
from .registry import Capture, Instrument, Registry, check_capture_id, check_instrument, now

CAPTURES = "captures"
UPLOAD_PREFIX = ".upload-"
EXTENSIONS = {"npz": ".npz", "hdf5": ".h5", "mat": ".mat", "csv": ".csv", "raw": ".raw"}
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
SHOWN_AS = "upload"
"""How a refused upload is named in its message (the reader's message, with the temporary path replaced)."""


def sniff_format(path: str | os.PathLike) -> str | None:
    """The container format a file's first bytes announce (``npz``, ``hdf5``, ``mat``), or ``None`` (CSV and
    raw binary announce nothing: they need ``format`` said)."""
    with open(path, "rb") as fh:
        head = fh.read(len(HDF5_SIGNATURE))
    if head.startswith((b"PK\x03\x04", b"PK\x05\x06")):
        return "npz"
    if head.startswith(b"MATLAB"):       # v5 and v7.3 (HDF5 behind a 512-byte MATLAB header) alike
        return "mat"
    if head == HDF5_SIGNATURE:
        return "hdf5"
    return None


class Upload:
    """A capture's bytes being received: a temporary file in the data directory, hashed and counted as written.

    A context manager: on leaving, the temporary file is gone (moved into the store by
    :meth:`CaptureStore.add`, or deleted).
    """

    def __init__(self, directory: Path, max_bytes: int) -> None:
        fd, name = tempfile.mkstemp(prefix=UPLOAD_PREFIX, suffix=".part", dir=directory)
        self.path = Path(name)
        self.file = os.fdopen(fd, "wb")
        self.max_bytes = int(max_bytes)
        self.size_bytes = 0
        self.full = False
        self.digest = hashlib.sha256()

    def write(self, chunk: bytes) -> None:
        """Hash and write ``chunk``; :class:`TooLarge` once the upload is over ``max_bytes``. On a full disk the
        rest of the body is still taken (and dropped), so that the client hears why (:meth:`finish`) rather
        than a connection reset."""
        self.size_bytes += len(chunk)
        if self.size_bytes > self.max_bytes:
            raise TooLarge(f"the upload is over the limit of {self.max_bytes:,} bytes "
                           "(the server's --max-upload-mb)")
        self.digest.update(chunk)
        if self.full:
            return
        try:
            self.file.write(chunk)
        except OSError as exc:
            if exc.errno not in (errno.ENOSPC, errno.EDQUOT):
                raise
            self.full = True

    def finish(self) -> str:
        """Close the file; its sha256 (hex). :class:`NoSpace` where the disk filled up on the way."""
        try:
            self.file.close()
        except OSError as exc:
            if exc.errno not in (errno.ENOSPC, errno.EDQUOT):
                raise
            self.full = True
        if self.full:
            raise NoSpace("the server's disk is full: the upload was not stored; try again once space is freed")
        return self.digest.hexdigest()

    def __enter__(self) -> Upload:
        return self

    def __exit__(self, *exc: object) -> None:
        with contextlib.suppress(OSError):
            self.file.close()
        self.path.unlink(missing_ok=True)


class CaptureStore:
    """The captures of a registry's data directory.

    ``options`` below are the command line's reading options (:class:`calib.io.reading.ReadingOptions`:
    ``format``, ``fs``, ``columns``, ...).
    """

    def __init__(self, registry: Registry, *, max_samples: int = MAX_SAMPLES, decoder: Decoder | None = None) -> None:
        self.registry = registry
        self.root = registry.data_dir
        self.max_samples = int(max_samples)
        self.decoder = decoder if decoder is not None else Decoder()
        self._placing = threading.Lock()   # one rename-and-row at a time in this process
        roots = sorted({str(self.root), str(Path(self.root).resolve())}, key=len, reverse=True)
        alternatives = "|".join(re.escape(r) for r in roots)
        self._stored_path = re.compile(rf"(?:{alternatives})/{CAPTURES}/[0-9a-f]{{2}}/([0-9a-f]{{64}})\.\w+")
        self._root_path = re.compile(rf"(?:{alternatives})(?:/[^\s:'\"]*)?")

    def scrub(self, text: str) -> str:
        """``text`` with no path of the server's: a stored capture's file as ``capture ID``, anything else under
        the data directory as ``<data dir>``."""
        return self._root_path.sub("<data dir>", self._stored_path.sub(r"capture \1", text))

    def intact(self, row: Capture) -> bool:
        """Whether a stored capture's file is there and holds the bytes of its sha256."""
        from calib.calibration.calfile import sha256 as digest_of

        path = self.root / row.path
        return path.is_file() and digest_of(str(path)) == row.sha256

    def receive(self, *, max_bytes: int) -> Upload:
        """A new :class:`Upload` into the data directory, of at most ``max_bytes``."""
        return Upload(self.root, max_bytes)

    def put(self, chunks: Iterable[bytes], *, instrument: str, max_bytes: int,
            options: ReadingOptions | None = None) -> tuple[dict, bool]:
        """Store the bytes of ``chunks`` (an iterable of ``bytes``): :meth:`add` of one upload."""
        with self.receive(max_bytes=max_bytes) as upload:
            for chunk in chunks:
                upload.write(chunk)
            return self.add(upload, instrument=instrument, options=options)

    def add(self, upload: Upload, *, instrument: str, options: ReadingOptions | None = None) -> tuple[dict, bool]:
        """Validate ``upload`` and store it: its record, and whether it is new (``False``: the same bytes were
        stored already, for this instrument and with the same reading). Raises :class:`InputError` (nothing
        stored) for a capture that does not read, :class:`Conflict` for bytes stored already otherwise."""
        check_instrument(instrument)
        sha256 = upload.finish()
        if upload.size_bytes == 0:
            raise InputError("the upload is empty: send the capture file's bytes as the body "
                             "(Content-Type: application/octet-stream)")
        layout, scalars, _ = (options or ReadingOptions()).resolve()
        kind = layout.format or sniff_format(upload.path)
        if kind is None:
            raise InputError(f"{SHOWN_AS}: its format does not show in its first bytes (not npz, HDF5 or MATLAB): "
                             "say format=csv or format=raw (with its mapping options)")
        layout = replace(layout, format=kind)
        reading = dumps({"layout": layout.record(), "options": scalars})
        stored = self._stored(sha256)
        if stored is not None and self._same(stored, instrument, reading):
            if not self.intact(stored):          # the genuine bytes again: the missing or changed file repaired
                with self._placing:
                    final = self.root / stored.path
                    final.parent.mkdir(parents=True, exist_ok=True)
                    place(upload.path, final, durable=True)
            return stored.record(), False
        try:
            read = self.decoder.read(upload.path, layout.record(), dict(scalars), self.max_samples)
        except InputError as exc:
            raise type(exc)(str(exc).replace(str(upload.path), SHOWN_AS)) from None
        if stored is not None:
            self._same(stored, instrument, reading, conflict=True)
        relative = Path(CAPTURES, sha256[:2], sha256 + EXTENSIONS[kind])
        fields = dict(id=sha256, sha256=sha256, instrument=instrument, format=kind, samples=read["samples"],
                      fs=read["fs"], reference_delay_s=read["reference_delay_s"], size_bytes=upload.size_bytes,
                      path=relative.as_posix(), reading=reading)
        final = self.root / relative
        with self._placing:
            was_there = final.exists()
            final.parent.mkdir(parents=True, exist_ok=True)
            place(upload.path, final, durable=True)
            kept = False                # whether the placed file is a stored capture's (ours or another's)
            try:
                try:
                    result = self._insert(fields), True
                except IntegrityError:   # another process stored these bytes, or made the instrument, meanwhile
                    other = self._stored(sha256)
                    kept = other is not None
                    if other is None:
                        result = self._insert(fields), True
                    else:
                        self._same(other, instrument, reading, conflict=True)
                        result = other.record(), False
                kept = True
                return result
            finally:
                if not kept and not was_there:
                    final.unlink(missing_ok=True)

    def _insert(self, fields: dict) -> dict:
        with self.registry.session() as session, session.begin():
            row = Capture(**fields, created_at=now())
            if session.get(Instrument, row.instrument) is None:
                session.add(Instrument(id=row.instrument, created_at=row.created_at))
                session.flush()
            session.add(row)
        return row.record()

    def _stored(self, sha256: str) -> Capture | None:
        with self.registry.session() as session:
            return session.get(Capture, sha256)

    @staticmethod
    def _same(row: Capture, instrument: str, reading: str, *, conflict: bool = False) -> bool:
        """Whether ``row`` is these bytes for ``instrument`` read with ``reading``; ``conflict``: refuse if not."""
        same = row.instrument == instrument and json.loads(row.reading) == json.loads(reading)
        if conflict and not same:
            raise Conflict(f"these bytes are stored already as capture {row.id} of instrument {row.instrument!r}, "
                           f"read with {row.reading}: a capture belongs to one instrument and one reading")
        return same

    def row(self, capture_id: str) -> Capture:
        """The registry row of a stored capture (:class:`NotFound` if none; a malformed id refused)."""
        check_capture_id(capture_id)
        with self.registry.session() as session:
            row = session.get(Capture, capture_id)
        if row is None:
            raise NotFound(f"no capture {capture_id}")
        return row

    def get(self, capture_id: str) -> dict:
        """A stored capture's record (:meth:`row`'s)."""
        return self.row(capture_id).record()

    def file_of(self, capture_id: str) -> Path:
        """The stored file of a capture (what a worker reads, with the record's ``reading``)."""
        return self.root / self.row(capture_id).path

    def listed(self, instrument: str | None = None, page: Page | None = None) -> tuple[list[dict], str | None]:
        """The captures, of ``instrument`` if given, newest first: a page of them (:mod:`calib.service.pages`)
        and the cursor after it (``None``: the last)."""
        page = page or Page(limit=MAX_LIMIT)
        query = select(Capture)
        if instrument is not None:
            query = query.where(Capture.instrument == check_instrument(instrument))
        with self.registry.session() as session:
            rows = list(session.scalars(after_newest_first(query, Capture.created_at, Capture.id, page)))
        kept, cursor = cut(rows, page, lambda row: (row.created_at, row.id))
        return [row.record() for row in kept], cursor

    def instruments(self, page: Page | None = None) -> tuple[list[dict], str | None]:
        """Every instrument, with its number of captures, in the order of their ids (code points: sorted here, as
        an ORDER BY would follow the database's collation, which on PostgreSQL is often not SQLite's): a page
        and the cursor after it."""
        page = page or Page(limit=MAX_LIMIT)
        query = (select(Instrument, func.count(Capture.id)).outerjoin(Capture, Capture.instrument == Instrument.id)
                 .group_by(Instrument.id, Instrument.created_at))
        with self.registry.session() as session:
            rows = sorted(session.execute(query), key=lambda row: row[0].id)
            if page.after is not None:
                rows = [row for row in rows if row[0].id > page.after[1]]
            kept, cursor = cut(rows[: page.limit + 1], page, lambda row: (None, row[0].id))
            return [dict(row.record(), captures=count) for row, count in kept], cursor


__all__ = ["CaptureStore", "Upload", "sniff_format"]
