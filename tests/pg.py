"""A PostgreSQL server of the test suite's own, for the service's tests on a real database.

Debian's server binaries (``apt-get install postgresql``) make a cluster in a temporary directory with
``initdb`` (trust authentication, superuser ``calib``, UTF-8, text sorted by ICU's en-US collation as on a
lab's server, not in SQLite's code-point order) and ``pg_ctl`` starts it on a free
127.0.0.1 port, its Unix socket in that directory too, durability off (a test cluster lives for one session).
initdb refuses to run as root: as root, the cluster belongs to the ``postgres`` user the package makes (or
``nobody`` without one), and initdb and pg_ctl run as that user.

The ``postgresql`` fixture of ``tests/conftest.py`` runs one for the test session (:func:`serve`). Without
the binaries what needs it skips, saying how to install them, or fails where ``CALIB_REQUIRE_SYSTEM=1``
(tests/system.py); ``CALIB_SKIP_POSTGRES=1`` in the environment skips it where they are there.
"""

from __future__ import annotations

import glob
import itertools
import os
import pwd
import shlex
import shutil
import socket
import subprocess
import tempfile
from pathlib import Path

from system import skipped_by, unavailable

SKIP_VARIABLE = "CALIB_SKIP_POSTGRES"
DEBIAN_BINARIES = "/usr/lib/postgresql/*/bin"
SUPERUSER = "calib"
SERVER_SETTINGS = ("fsync=off", "synchronous_commit=off", "full_page_writes=off")


def find_binaries() -> Path | None:
    """The directory of ``initdb`` and ``pg_ctl``: the one on PATH, else the newest ``/usr/lib/postgresql/*/bin``
    (Debian keeps them off PATH); ``None`` if neither has both."""
    candidates = [Path(found).resolve().parent for found in [shutil.which("initdb")] if found]   # past a symlink

    def version(path: str) -> tuple:
        return tuple(int(part) for part in Path(path).parent.name.split(".") if part.isdigit())

    candidates += [Path(d) for d in sorted(glob.glob(DEBIAN_BINARIES), key=version, reverse=True)]
    return next((d for d in candidates if all(os.access(d / name, os.X_OK) for name in ("initdb", "pg_ctl"))), None)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Cluster:
    """A PostgreSQL cluster in a temporary directory, on 127.0.0.1 (:meth:`start`, :meth:`stop`)."""

    def __init__(self, bin_dir: Path):
        self.bin_dir = bin_dir
        self.root = self.port = None
        self._names = itertools.count(1)
        self.owner = None
        if os.geteuid() == 0:
            try:
                self.owner = pwd.getpwnam("postgres")
            except KeyError:
                self.owner = pwd.getpwnam("nobody")

    def _run(self, name: str, *args: str, check: bool = True) -> subprocess.CompletedProcess:
        """``name`` from the binaries, as the cluster's owner when this process is root."""
        as_owner = {} if self.owner is None else {"user": self.owner.pw_uid, "group": self.owner.pw_gid,
                                                  "extra_groups": []}
        proc = subprocess.run([str(self.bin_dir / name), *args], cwd=self.root, capture_output=True, text=True,
                              timeout=120, **as_owner)
        if check and proc.returncode != 0:
            raise RuntimeError(f"{name} {' '.join(args)} exited {proc.returncode}: {proc.stderr or proc.stdout}"
                               f"{self._log_tail()}")
        return proc

    def _log_tail(self) -> str:
        log = self.root / "server.log"
        return f"\nserver log:\n{log.read_text()[-3000:]}" if log.exists() else ""

    def start(self) -> "Cluster":
        self.root = Path(tempfile.mkdtemp(prefix="calib-pg-"))
        if self.owner is not None:
            os.chown(self.root, self.owner.pw_uid, self.owner.pw_gid)
        self._run("initdb", "--pgdata", str(self.root / "data"), "--username", SUPERUSER, "--auth", "trust",
                  "--encoding", "UTF8", "--locale", "C", "--locale-provider", "icu", "--icu-locale", "en-US",
                  "--no-sync")
        settings = " ".join(f"-c {setting}" for setting in SERVER_SETTINGS)
        for attempts_left in (2, 1, 0):    # the free port may be taken by another process before the server binds it
            port = _free_port()
            started = self._run("pg_ctl", "start", "--pgdata", str(self.root / "data"), "--wait", "--timeout", "60",
                                "--log", str(self.root / "server.log"),
                                "-o", f"-h 127.0.0.1 -p {port} -k {shlex.quote(str(self.root))} {settings}",
                                check=attempts_left == 0)
            if started.returncode == 0:
                break
        self.port = port
        return self

    def stop(self) -> None:
        if self.root is None:
            return
        if self.port is not None:
            self._run("pg_ctl", "stop", "--pgdata", str(self.root / "data"), "--mode", "fast", "--wait")
        shutil.rmtree(self.root, ignore_errors=True)
        self.root = self.port = None

    def url(self, database: str) -> str:
        return f"postgresql://{SUPERUSER}@127.0.0.1:{self.port}/{database}"

    def new_database(self) -> str:
        """The URL of a new, empty database on the cluster."""
        import psycopg

        name = f"calib_{next(self._names)}"
        with psycopg.connect(self.url("postgres"), autocommit=True) as connection:
            connection.execute(f"CREATE DATABASE {name}")
        return self.url(name)

    def dump(self, url: str) -> bytes:
        """Everything the database at ``url`` holds, as ``pg_dump`` writes it."""
        return subprocess.run([str(self.bin_dir / "pg_dump"), "--dbname", url], capture_output=True, check=True,
                              timeout=60).stdout


def serve():
    """The ``postgresql`` fixture's body: a started :class:`Cluster`, stopped after the ``yield``."""
    skipped_by(SKIP_VARIABLE)
    bin_dir = find_binaries()
    if bin_dir is None:
        unavailable(f"the PostgreSQL tests need the server's initdb and pg_ctl, found neither on PATH nor in "
                    f"{DEBIAN_BINARIES}: install them (Debian: apt-get install postgresql; .ci/run does)")
    cluster = Cluster(bin_dir)
    try:
        yield cluster.start()
    finally:
        cluster.stop()
