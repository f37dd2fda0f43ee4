"""Test configuration: float64 JAX, a deterministic hypothesis profile, shared captures, a PostgreSQL server."""

import json

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, settings

import calib
import pg
import serving

jax.config.update("jax_enable_x64", True)

_approx = pytest.approx


def _no_default_absolute_tolerance(expected, rel=None, abs=None, nan_ok=False):
    """``pytest.approx`` without its default absolute tolerance of 1e-12, which is larger than every coefficient
    (~1e-11 and ~1e-19 per sample) and every std of a distance (~1e-9 m) these tests compare: with it a
    comparison of such values could not fail. A tolerance absolute or relative is given, or it is 1e-6
    relative."""
    if abs is None:
        return _approx(expected, rel=1e-6 if rel is None else rel, abs=0.0, nan_ok=nan_ok)
    return _approx(expected, rel=rel, abs=abs, nan_ok=nan_ok)


pytest.approx = _no_default_absolute_tolerance

settings.register_profile("ci", derandomize=True, deadline=None, max_examples=30,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ci")


def small_table1(**changes):
    """The paper's Table-1 scene sampled at 1 MHz: the same resampled record, 8x fewer raw samples."""
    return calib.preset("paper-table1").replace(**{"fs_hz": 1.0e6, **changes})


@pytest.fixture(scope="session")
def table1_scene():
    return calib.preset("paper-table1")


@pytest.fixture(scope="session")
def table1_capture(table1_scene):
    return calib.simulate(table1_scene)


@pytest.fixture(scope="session")
def small_scene():
    return small_table1()


@pytest.fixture(scope="session")
def small_capture(small_scene):
    return calib.simulate(small_scene)


@pytest.fixture(scope="session")
def small_prepared(small_capture):
    return calib.prepare(small_capture)


@pytest.fixture(scope="session")
def small_endface_prepared(small_prepared):
    """The paper's own clock: the measured end-face phase."""
    return small_prepared.with_clock("end-face")


@pytest.fixture(scope="session")
def postgresql():
    """A PostgreSQL server for the session, on 127.0.0.1 (tests/pg.py): ``new_database()`` gives the URL of an
    empty database. Skips without Debian's server binaries (fails where CALIB_REQUIRE_SYSTEM=1: tests/system.py)."""
    yield from pg.serve()


@pytest.fixture
def rng():
    return np.random.default_rng(20261214)


def down_sweep(scene):
    return scene.replace(sweep=scene.sweep.__class__(**{**scene.sweep.__dict__, "direction": "down"}))


@pytest.fixture(scope="session")
def small_down_prepared():
    return calib.prepare(calib.simulate(down_sweep(small_table1())))


@pytest.fixture(scope="session")
def noisy_scene():
    from calib.sim.scene import Noise

    return small_table1(noise=Noise(measurement_snr_db=0.0))


@pytest.fixture(scope="session")
def noisy_prepared(noisy_scene):
    return calib.prepare(calib.simulate(noisy_scene, rng=3))


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def database(request):
    """The database the module's registries are on: ``database(data_dir)`` is a :class:`Place` with a new,
    empty one (the default SQLite file; a new database on the session's PostgreSQL server)."""
    if request.param == "sqlite":
        return lambda data_dir: serving.Place(data_dir, None)
    server = request.getfixturevalue("postgresql")
    return lambda data_dir: serving.Place(data_dir, server.new_database(), server)


@pytest.fixture
def place(tmp_path, database) -> "serving.Place":
    return database(tmp_path / "data")


@pytest.fixture
def dask_cluster(tmp_path):
    """A real scheduler and two workers (``dask scheduler``, ``dask worker --nworkers 2``) on 127.0.0.1,
    torn down after."""
    import os
    import signal
    import subprocess
    import sys
    import time

    address_file = tmp_path / "scheduler.json"
    env = dict(os.environ, DASK_DISTRIBUTED__WORKER__DAEMON="False")
    scheduler = subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0",
                                  "--no-dashboard", "--scheduler-file", str(address_file)],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                                 start_new_session=True)
    procs = [scheduler]
    try:
        for _ in range(300):
            if address_file.exists() and address_file.stat().st_size:
                break
            time.sleep(0.1)
        address = json.loads(address_file.read_text())["address"]
        procs.append(subprocess.Popen([sys.executable, "-m", "dask", "worker", address, "--nworkers", "2",
                                       "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                                      start_new_session=True))
        yield address
    finally:
        for proc in reversed(procs):
            try:
                os.killpg(proc.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for proc in procs:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)


def catmull_rom_response(f):
    """The Catmull-Rom kernel's Fourier transform at ``f`` cycles per sample, by quadrature of the kernel."""
    x = np.linspace(-2, 2, 400001)
    a = np.abs(x)
    kernel = np.where(a < 1, 1.5 * a**3 - 2.5 * a**2 + 1, np.where(a < 2, -0.5 * a**3 + 2.5 * a**2 - 4 * a + 2, 0))
    return np.trapezoid(kernel * np.cos(2 * np.pi * f * x), x)
