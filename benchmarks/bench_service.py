"""The calibration service under concurrent clients: throughput end to end, each route's latency, and no job
lost or run twice.

    python benchmarks/bench_service.py [--clients 4] [--captures 3] [--workers 2] [--samples 262144]
                                       [--timeout 300] [--replicas 2 [--database URL]]

``--replicas N`` runs the same load on 1, then N servers sharing one PostgreSQL registry (``--database``, or a
temporary server of the tests' own, tests/pg.py) and one data directory, the clients spread over them
round-robin, and prints each configuration's figures.

Starts ``calib serve`` on a free 127.0.0.1 port with a temporary data directory of its own and ``--workers``
worker processes; after a warm-up calibration per worker, at once (a worker's first job pays its imports;
timed apart), ``--clients`` threads, each with its own :class:`calib.Client`, upload and calibrate
``--captures`` distinct small captures each (simulated small Table-1 scenes, a noise seed each), one after
the other, polling each job to its end and fetching its record. Prints captures per second end to end
(first upload to last record), the p50/p95 latency of each route (upload, ``POST /calibrations``, ``GET
/jobs/{id}`` polls, ``GET /calibrations/{id}``) and of a capture end to end, then checks that no job was lost
or duplicated: every job id distinct, each job ``succeeded`` after one run with a result of its own, and the
instrument's history holding exactly one record per job. Exit status 1 if a check fails or ``--timeout``
passes.

Timing is a benchmark, not a test: one run on this (shared) machine, the server, its workers and the clients
on the same cores.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

import calib
from calib.sim.scene import Noise

INSTRUMENT = "bench-rig"
POLL_S = 0.1
ROUTES = ("upload", "POST /calibrations", "GET /jobs/{id}", "GET /calibrations/{id}")


def small_scene(samples: int):
    """The paper's Table-1 scene at 1 MHz, its sweep cut to ``samples`` (tests/test_jobs.py's captures)."""
    scene = calib.preset("paper-table1").replace(fs_hz=1.0e6, noise=Noise(measurement_snr_db=30.0))
    return scene.replace(sweep=dataclasses.replace(scene.sweep, duration_s=samples / 1.0e6))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def serving(data_dir: Path, workers: int, log_path: Path, database: str | None = None):
    """``calib serve`` on a free loopback port: its URL, until the block ends (then SIGTERM, SIGKILL after 20 s)."""
    import httpx

    port = free_port()
    url = f"http://127.0.0.1:{port}"
    with open(log_path, "w") as log:
        proc = subprocess.Popen([sys.executable, "-m", "calib", "serve", "--host", "127.0.0.1", "--port", str(port),
                                 "--data-dir", str(data_dir), "--workers", str(workers), "-q",
                                 *(["--database", database] if database else [])],
                                stdout=log, stderr=subprocess.STDOUT)
        try:
            deadline = time.monotonic() + 60
            while True:
                if proc.poll() is not None:
                    raise RuntimeError(f"calib serve exited {proc.returncode}: {log_path.read_text()[-2000:]}")
                with contextlib.suppress(httpx.TransportError):
                    if httpx.get(url + "/healthz", timeout=2).status_code == 200:
                        break
                if time.monotonic() > deadline:
                    raise RuntimeError("calib serve did not answer /healthz within 60 s")
                time.sleep(0.1)
            yield url
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def new_token(data_dir: Path, database: str | None = None) -> str:
    proc = subprocess.run([sys.executable, "-m", "calib", "token", "create", "--data-dir", str(data_dir), "--name",
                           "bench_service", "--role", "calibrate", *(["--database", database] if database else [])],
                          capture_output=True, text=True, check=True)
    return proc.stdout.splitlines()[-1]


class Timings:
    """Seconds each route took, per call, from every client thread."""

    def __init__(self):
        self.lock = threading.Lock()
        self.by_route: dict[str, list[float]] = {route: [] for route in ROUTES + ("capture end to end",)}

    def add(self, route: str, seconds: float) -> None:
        with self.lock:
            self.by_route[route].append(seconds)

    def call(self, route: str, function, *args, **kwargs):
        start = time.perf_counter()
        out = function(*args, **kwargs)
        self.add(route, time.perf_counter() - start)
        return out


def one_capture(service: calib.Client, path: str, timings: Timings, deadline: float) -> dict:
    """Upload, calibrate, poll to the end, fetch the record: the job's last record and the calibration's id."""
    start = time.perf_counter()
    capture = timings.call("upload", service.upload, path, INSTRUMENT)
    job_id = timings.call("POST /calibrations", service.calibrate, capture["id"])
    while True:
        job = timings.call("GET /jobs/{id}", service.job, job_id)
        if job["state"] in ("succeeded", "failed"):
            break
        if time.monotonic() > deadline:
            raise TimeoutError(f"job {job_id} still {job['state']} at the --timeout")
        time.sleep(POLL_S)
    record = timings.call("GET /calibrations/{id}", service.calibration, job["result"]) if job["result"] else None
    timings.add("capture end to end", time.perf_counter() - start)
    return {"capture": capture["id"], "job": job, "calibration": record}


def run(args: argparse.Namespace, paths: list[str], warming: list[str], tmp: Path, replicas: int,
        database: str | None) -> bool:
    """The load on ``replicas`` servers (one registry): prints the figures; whether every check passed."""
    count = len(paths)
    data_dir = tmp / f"data-{replicas}"
    token = new_token(data_dir, database)
    deadline = time.monotonic() + args.timeout
    with contextlib.ExitStack() as stack:
        urls = [stack.enter_context(serving(data_dir, args.workers, tmp / f"serve-{replicas}-{i}.log", database))
                for i in range(replicas)]
        service = stack.enter_context(calib.Client(urls[0], token))
        start = time.perf_counter()
        warm = [service.calibrate(service.upload(path, INSTRUMENT + "-warmup")["id"]) for path in warming]
        warm = [service.wait(job, timeout=max(1.0, deadline - time.monotonic()))["state"] for job in warm]
        print(f"warm-up: {len(warm)} calibrations at once (a worker's first job pays its imports) in "
              f"{time.perf_counter() - start:.2f} s, {', '.join(warm)}")

        timings, results, errors = Timings(), [], []
        chunks = [paths[i * args.captures:(i + 1) * args.captures] for i in range(args.clients)]

        def client_thread(mine: list[str], url: str) -> None:
            try:
                with calib.Client(url, token) as own:
                    for path in mine:
                        results.append(one_capture(own, path, timings, deadline))
            except Exception as exc:             # reported below, counted as a failed check
                errors.append(f"{type(exc).__name__}: {exc}")

        threads = [threading.Thread(target=client_thread, args=(chunk, urls[i % replicas]), daemon=True)
                   for i, chunk in enumerate(chunks)]
        start = time.perf_counter()
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(max(0.0, deadline - time.monotonic()) + 5)
        wall = time.perf_counter() - start
        hung = sum(thread.is_alive() for thread in threads)
        history = service.calibrations(INSTRUMENT)
        final = {r["job"]["id"]: service.job(r["job"]["id"]) for r in results}

    print(f"throughput, {replicas} replica(s): {len(results)} captures in {wall:.2f} s = {len(results) / wall:.2f} "
          f"captures/s end to end (upload to record)")
    print(f"{'route':26}{'calls':>7}{'p50 (ms)':>11}{'p95 (ms)':>11}")
    for route, seconds in timings.by_route.items():
        if seconds:
            p50, p95 = np.percentile(np.array(seconds) * 1e3, [50, 95])
            print(f"{route:26}{len(seconds):7d}{p50:11.1f}{p95:11.1f}")

    job_ids = [r["job"]["id"] for r in results]
    result_ids = [job["result"] for job in final.values()]
    checks = {
        "every capture done": len(results) == count and not errors and not hung,
        "job ids distinct": len(set(job_ids)) == len(job_ids),
        "every job succeeded, in one run": all(j["state"] == "succeeded" and j["attempts"] == 1 and j["result"]
                                               for j in final.values()),
        "a result of its own each": len(set(result_ids)) == len(result_ids) == len(job_ids),
        "one history record per job": sorted(h["id"] for h in history) == sorted(result_ids),
        "every calibration successful": all(r["calibration"] and r["calibration"]["success"] for r in results),
    }
    for name, passed in checks.items():
        print(f"check: {name}: {'ok' if passed else 'FAILED'}")
    for error in errors:
        print(f"client error: {error}")
    print(f"jobs {len(job_ids)}, distinct {len(set(job_ids))}, history records {len(history)}, lost "
          f"{count - len(results)}")
    return all(checks.values())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clients", type=int, default=4, help="concurrent clients, 1 to 16")
    parser.add_argument("--captures", type=int, default=3, help="captures each client calibrates, 1 to 25")
    parser.add_argument("--workers", type=int, default=2, help="each server's worker processes")
    parser.add_argument("--samples", type=int, default=2**18, help="samples a channel of each capture")
    parser.add_argument("--timeout", type=float, default=300.0, help="each configuration's limit (s), server start on")
    parser.add_argument("--replicas", type=int, default=1, help="also run on this many servers sharing one "
                        "PostgreSQL registry (1 to 4)")
    parser.add_argument("--database", help="the PostgreSQL URL for --replicas (default: a temporary server)")
    args = parser.parse_args(argv)
    if not 1 <= args.clients <= 16 or not 1 <= args.captures <= 25 or not 1 <= args.replicas <= 4:
        parser.error("--clients is 1 to 16, --captures 1 to 25 and --replicas 1 to 4 (a bounded benchmark)")

    scene = small_scene(args.samples)
    count = args.clients * args.captures
    with tempfile.TemporaryDirectory(prefix="bench-service-") as tmp, contextlib.ExitStack() as stack:
        tmp = Path(tmp)
        start = time.perf_counter()
        paths = [str(calib.save_capture(calib.simulate(scene, rng=seed), tmp / f"c{seed}.npz"))
                 for seed in range(count + args.workers)]
        paths, warming = paths[:count], paths[count:]
        print(f"{count} captures to calibrate (+{args.workers} to warm up) of {args.samples:,} samples a channel, "
              f"{os.path.getsize(paths[0]) / 2**20:.1f} MiB each, simulated in {time.perf_counter() - start:.1f} s; "
              f"{args.clients} clients x {args.captures}, each server --workers {args.workers}, loopback")
        database = args.database
        cluster = None
        if args.replicas > 1 and database is None:
            sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
            import pg

            cluster = stack.enter_context(contextlib.closing(_Started(pg)))
        passed = True
        for replicas in sorted({1, args.replicas}):
            url = database if database else (cluster.server.new_database() if cluster and replicas > 1 else None)
            print(f"-- {replicas} replica(s), registry {'PostgreSQL' if url else 'SQLite'}")
            passed &= run(args, paths, warming, tmp, replicas, url)
        return 0 if passed else 1


class _Started:
    """The tests' temporary PostgreSQL server (tests/pg.py), stopped by :meth:`close`."""

    def __init__(self, pg) -> None:
        self._serving = pg.serve()
        self.server = next(self._serving)

    def close(self) -> None:
        with contextlib.suppress(StopIteration):
            next(self._serving)


if __name__ == "__main__":
    sys.exit(main())
