"""Helpers of the service's tests: ``calib`` in this process, a registry's place (a data directory and its
database), tokens, and ``calib serve`` in a subprocess on a free 127.0.0.1 port."""

import contextlib
import dataclasses
import io
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

from calib.cli.main import main
from calib.service.registry import default_url

API = "/api/v1"


def cli(*args) -> tuple[int, str, str]:
    """``calib ARGS`` in this process: exit status, stdout, stderr."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(list(args))
    return status, out.getvalue(), err.getvalue()


@dataclasses.dataclass
class Place:
    """A data directory and the database of its registry: ``database`` is the ``--database`` URL, or ``None``
    for the default, ``DIR/registry.sqlite``."""

    data_dir: Path
    database: str | None
    postgresql: object = None
    """The server a ``postgresql://`` database is on (tests/pg.py)."""

    @property
    def options(self) -> list[str]:
        """``calib serve``'s and ``calib token``'s options for this registry."""
        return ["--data-dir", str(self.data_dir), *(["--database", self.database] if self.database else [])]

    @property
    def url(self) -> str:
        return self.database or default_url(self.data_dir)

    def contents(self) -> bytes:
        """Everything the database holds, as bytes: the SQLite file, or PostgreSQL's dump of the database."""
        if self.database is None:
            return (self.data_dir / "registry.sqlite").read_bytes()
        return self.postgresql.dump(self.database)


def as_place(where) -> Place:
    """``where`` if it is a :class:`Place`; a data directory's path as the place of its default SQLite registry."""
    return where if isinstance(where, Place) else Place(Path(where), None)


def new_token(place: Place | Path, role: str) -> str:
    status, out, err = cli("token", "create", *as_place(place).options, "--name", f"test {role}", "--role", role)
    assert status == 0, err
    return out.splitlines()[-1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``calib serve`` in a subprocess on a free loopback port, on the registry of ``place`` (a data directory:
    its SQLite file)."""

    def __init__(self, place: Place | Path, *options, session: bool = False, port: int | None = None):
        self.port = port            # a fixed port (a restart where clients expect it), or a free one
        self.place = as_place(place)
        self.data_dir, self.options = self.place.data_dir, options
        self.session = session      # a process group of its own: signal() reaches its workers too
        self.proc = None

    def start(self) -> "Server":
        port = self.port or free_port()
        self.url = f"http://127.0.0.1:{port}"
        self.log = open(self.data_dir.parent / f"serve-{port}.log", "w+")
        self.proc = subprocess.Popen([sys.executable, "-m", "calib", "serve", "--host", "127.0.0.1", "--port",
                                      str(port), *self.place.options, *self.options],
                                     stdout=self.log, stderr=subprocess.STDOUT, start_new_session=self.session)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                self.log.seek(0)
                raise AssertionError(f"calib serve exited {self.proc.returncode}: {self.log.read()}")
            with contextlib.suppress(httpx.TransportError):
                if httpx.get(self.url + "/healthz", timeout=2).status_code == 200:
                    return self
            time.sleep(0.1)
        self.stop()
        raise AssertionError("calib serve did not answer /healthz within 60 s")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()

    def signal(self, number: int) -> None:
        """Send ``number`` to the server (its whole group if it has its own session), and wait for it to end."""
        if self.session:
            os.killpg(self.proc.pid, number)
        else:
            self.proc.send_signal(number)
        self.proc.wait(timeout=120)
        self.log.close()

    def client(self, token: str | None = None) -> httpx.Client:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=60)


@contextlib.contextmanager
def serving(place: Place | Path, *options):
    server = Server(place, *options).start()
    try:
        yield server
    finally:
        server.stop()
