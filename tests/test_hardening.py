"""The service held against what a careless client or an attacker sends, each case against a real ``calib serve``
(issue 25's findings): decompression bombs refused from their headers with the server's memory flat, a huge
unauthenticated body answered at once, bad job options refused with nothing queued, a zip of no arrays a 4xx,
no server path in any answer, a stored file rewritten on disk failing its job and repaired by a re-upload, the
registry file private, a token's queue bounded."""

import errno
import json
import os
import socket
import stat
import time
import warnings
import zipfile
import zlib

import h5py
import numpy as np
import pytest

from serving import API, Place, new_token, serving
from test_service import capture_bytes, upload


def peak_rss_mb(pid: int) -> float:
    """The peak resident memory of process ``pid`` (VmHWM), MiB."""
    with open(f"/proc/{pid}/status") as fh:
        kb = next(int(line.split()[1]) for line in fh if line.startswith("VmHWM:"))
    return kb / 1024


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as fh:
        kb = next(int(line.split()[1]) for line in fh if line.startswith("VmRSS:"))
    return kb / 1024


@pytest.fixture(scope="module")
def hardened(tmp_path_factory):
    """One server on SQLite, with a calibrate and a read token."""
    place = Place(tmp_path_factory.mktemp("hardened") / "data", None)
    tokens = {role: new_token(place, role) for role in ("read", "calibrate")}
    with serving(place, "--workers", "1") as server:
        server.tokens = tokens
        yield server


def npz_bomb(path, samples: int) -> None:
    """An npz whose two members inflate to ``samples`` float32 zeros each (written in chunks: the test never
    holds them)."""
    header = {"descr": "<f4", "fortran_order": False, "shape": (samples,)}
    chunk = bytes(1 << 22)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name in ("reference", "measurement"):
            with archive.open(f"{name}.npy", "w", force_zip64=True) as member:
                np.lib.format.write_array_header_1_0(member, header)
                left = samples * 4
                while left > 0:
                    member.write(chunk[:min(left, len(chunk))])
                    left -= len(chunk)
        for name, value in (("fs", 1e6), ("reference_delay_s", 1e-7)):
            with archive.open(f"{name}.npy", "w") as member:
                np.lib.format.write_array(member, np.float64(value))


def hdf5_bomb(path, samples: int) -> None:
    """An HDF5 file of two datasets never written: only their fill value, ``samples`` of it each."""
    with h5py.File(path, "w") as f:
        for name in ("reference", "measurement"):
            f.create_dataset(name, shape=(samples,), dtype="f8", chunks=(1 << 16,), compression="gzip")
        f.attrs["fs"], f.attrs["reference_delay_s"] = 1e6, 1e-7


def mat_bomb(path, samples: int) -> None:
    """A MATLAB v5 file whose one compressed variable, ``reference``, inflates to ``samples`` float64 zeros
    (the layout of the MAT-file format's documentation: a miCOMPRESSED element holding a miMATRIX), deflated
    in a stream."""
    def element(kind: int, payload: bytes) -> bytes:
        return np.array([kind, len(payload)], "<u4").tobytes() + payload + bytes(-len(payload) % 8)

    name = b"reference"
    head = (element(6, np.array([6, 0], "<u4").tobytes())              # mxDOUBLE_CLASS
            + element(5, np.array([samples, 1], "<i4").tobytes())
            + element(1, name))
    data_bytes = samples * 8
    matrix_bytes = len(head) + 8 + data_bytes
    deflate = zlib.compressobj()
    out = [deflate.compress(np.array([14, matrix_bytes], "<u4").tobytes() + head
                            + np.array([9, data_bytes], "<u4").tobytes())]
    chunk, left = bytes(1 << 22), data_bytes
    while left > 0:
        out.append(deflate.compress(chunk[:min(left, len(chunk))]))
        left -= len(chunk)
    out.append(deflate.flush())
    stream = b"".join(out)
    header = (b"MATLAB 5.0 MAT-file, written by a test".ljust(116) + bytes(8) + np.array([0x0100], "<u2").tobytes()
              + b"IM")
    path.write_bytes(header + np.array([15, len(stream)], "<u4").tobytes() + stream)


def test_decompression_bombs_are_refused_from_their_headers(hardened, tmp_path):
    """Each bomb is refused (413, the reader's reason, no path) before a sample is decoded: the server's
    peak memory stays under 600 MB (each once grew it to ~2.3 GB, and 2**40 samples gave a 500)."""
    bombs = {}
    npz_bomb(tmp_path / "zeros.npz", 2**27)
    bombs["npz"] = tmp_path / "zeros.npz"
    hdf5_bomb(tmp_path / "fill.h5", 2**27)
    bombs["hdf5"] = tmp_path / "fill.h5"
    hdf5_bomb(tmp_path / "huge.h5", 2**40)
    bombs["hdf5 2**40"] = tmp_path / "huge.h5"
    mat_bomb(tmp_path / "zeros.mat", 2**28)
    bombs["mat"] = tmp_path / "zeros.mat"
    with hardened.client(hardened.tokens["calibrate"]) as c:
        for name, path in bombs.items():
            assert path.stat().st_size < 4 << 20, (name, path.stat().st_size)
            r = upload(c, path.read_bytes())
            assert r.status_code == 413, (name, r.status_code, r.text)
            detail = r.json()["detail"]
            assert "before decoding" in detail and str(hardened.data_dir) not in detail, (name, detail)
        assert c.get(f"{API}/captures").json() == []
    peak = peak_rss_mb(hardened.proc.pid)
    print(f"server peak RSS after the bombs: {peak:.0f} MB")
    assert peak < 600


def test_a_zip_of_no_arrays_is_a_4xx(hardened, tmp_path):
    path = tmp_path / "notes.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("readme.txt", "not an array")
    with hardened.client(hardened.tokens["calibrate"]) as c:
        r = upload(c, path.read_bytes())
    assert r.status_code == 422, r.text
    assert "no .npy array" in r.json()["detail"] and "readme.txt" in r.json()["detail"]


def raw_request(url: str, head: str, body: bytes = b"", *, chunked: bytes | None = None) -> tuple[int, dict, float]:
    """Send a request by hand (headers, then ``body`` or ``chunked`` as one chunk after another) and read its
    answer, without waiting to send more: the status, the JSON body and the seconds until the answer."""
    host, port = url.removeprefix("http://").split(":")
    start = time.monotonic()
    with socket.create_connection((host, int(port)), timeout=20) as s:
        s.sendall(head.encode() + body)
        for i in range(0, len(chunked or b""), 1 << 16):
            piece = chunked[i:i + (1 << 16)]
            try:
                s.sendall(f"{len(piece):x}\r\n".encode() + piece + b"\r\n")
            except OSError:           # the server answered and closed: read what it said
                break
        answer = b""
        while b"\r\n\r\n" not in answer or len(answer) < answer.find(b"\r\n\r\n") + 4 + _length(answer):
            block = s.recv(65536)
            if not block:
                break
            answer += block
    elapsed = time.monotonic() - start
    status = int(answer.split(b" ", 2)[1])
    body_text = answer.split(b"\r\n\r\n", 1)[1]
    return status, json.loads(body_text or b"{}"), elapsed


def _length(answer: bytes) -> int:
    for line in answer.split(b"\r\n\r\n", 1)[0].split(b"\r\n"):
        if line.lower().startswith(b"content-length:"):
            return int(line.split(b":")[1])
    return 0


def test_a_huge_body_is_refused_before_it_is_read_or_its_token_checked(hardened):
    """A 300 MB unauthenticated POST is answered 413 at once (it took 11.5 s and ~900 MB to get its 401);
    one sent chunked without a length is cut off at the JSON limit; the server's memory barely moves."""
    before = rss_mb(hardened.proc.pid)
    status, body, elapsed = raw_request(
        hardened.url, f"POST {API}/calibrations HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                      f"Content-Length: {300 << 20}\r\n\r\n")
    assert status == 413 and "over the limit" in body["detail"] and elapsed < 2, (status, body, elapsed)
    status, body, elapsed = raw_request(
        hardened.url, f"POST {API}/calibrations HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                      "Transfer-Encoding: chunked\r\n\r\n", chunked=b"[" * (8 << 20))
    assert status == 413 and elapsed < 5, (status, body, elapsed)
    grown = rss_mb(hardened.proc.pid) - before
    print(f"server memory after the huge bodies: {grown:+.0f} MB")
    assert grown < 100


def test_a_foreign_host_header_is_refused(hardened):
    """A server on a loopback address answers loopback names only (DNS rebinding); the reason is JSON."""
    with hardened.client() as c:
        r = c.get("/healthz", headers={"Host": "attacker.example"})
        assert r.status_code == 400 and "attacker.example" in r.json()["detail"]
        assert c.get("/healthz", headers={"Host": "localhost:8000"}).status_code == 200


def test_a_stalled_body_times_out(tmp_path):
    """A client that sends half its body and stops is answered 408 once the idle time has passed; it holds no
    temporary file."""
    place = Place(tmp_path / "data", None)
    token = new_token(place, "calibrate")
    with serving(place, "--body-idle-s", "1") as server:
        host, port = server.url.removeprefix("http://").split(":")
        with socket.create_connection((host, int(port)), timeout=20) as s:
            s.sendall(f"POST {API}/captures?instrument=lab-1 HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                      f"Authorization: Bearer {token}\r\nContent-Type: application/octet-stream\r\n"
                      "Content-Length: 100000\r\n\r\n".encode() + bytes(5000))
            start = time.monotonic()
            answer = s.recv(65536)
            waited = time.monotonic() - start
        assert answer.startswith(b"HTTP/1.1 408"), answer[:200]
        assert waited < 10
        assert not list((server.data_dir).glob(".upload-*"))


BAD_OPTIONS = [{"points": 1_000_000_000}, {"points": 10**30}, {"window": "bogus"}, {"bounds": "garbage"},
               {"order": 99}, {"sweeps": {}}, {"step": -1}, {"step": 2.5}, {"walkers": 1024, "steps": 100_000},
               {"fiber_range_m": -1}, {"window": "x" * 100_000}]


def test_bad_job_options_are_refused_with_nothing_queued(hardened, small):
    with hardened.client(hardened.tokens["calibrate"]) as c:
        capture = upload(c, small).json()["id"]
        for options in BAD_OPTIONS:
            method = "emcee" if "walkers" in options else "sweep"
            r = c.post(f"{API}/calibrations", json={"capture": capture, "method": method, "options": options})
            assert r.status_code == 422, (options, r.status_code, r.text[:300])
            assert len(r.json()["detail"]) < 2200, (options, len(r.json()["detail"]))
        huge = c.post(f"{API}/calibrations", json={"capture": capture, "options": {"window": "x" * (2 << 20)}})
        assert huge.status_code == 413
        assert c.get(f"{API}/jobs").json() == []


@pytest.fixture
def small(tmp_path_factory) -> bytes:
    return capture_bytes(tmp_path_factory.mktemp("captures"), 14, seed=1)


def wait_for(client, job_id: str, timeout: float = 180) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"{API}/jobs/{job_id}").json()
        if job["state"] in ("succeeded", "failed"):
            return job
        time.sleep(0.3)
    raise AssertionError(f"job {job_id} did not end in {timeout} s: {job}")


def test_a_rewritten_file_fails_its_job_and_a_re_upload_repairs_it(tmp_path, small):
    """A stored capture rewritten on disk fails its job saying so, with the capture's id and no server path;
    uploading the genuine bytes again puts them back, and the next job succeeds. The registry file is 0600."""
    place = Place(tmp_path / "data", None)
    token = new_token(place, "calibrate")
    with serving(place, "--workers", "1") as server, server.client(token) as c:
        record = upload(c, small).json()
        stored, = (server.data_dir / "captures").rglob(f"{record['id']}.npz")
        stored.write_bytes(small[:-10] + bytes(10))          # damaged on disk, same size
        job = wait_for(c, c.post(f"{API}/calibrations", json={"capture": record["id"]}).json()["job"])
        assert job["state"] == "failed" and "sha256" in job["error"] and record["id"] in job["error"]
        assert str(server.data_dir) not in job["error"] and str(tmp_path) not in json.dumps(job)
        assert upload(c, small).status_code == 200
        assert stored.read_bytes() == small
        job = wait_for(c, c.post(f"{API}/calibrations", json={"capture": record["id"]}).json()["job"])
        assert job["state"] == "succeeded", job
    mode = stat.S_IMODE(os.stat(place.data_dir / "registry.sqlite").st_mode)
    assert mode == 0o600, oct(mode)


def test_a_token_s_queue_is_bounded(tmp_path, small):
    """Past ``--queue-per-token`` unfinished jobs a token's next is a 429 with Retry-After (no runner takes
    the jobs here: the registry's runner is not started)."""
    from calib.core.errors import Overloaded
    from calib.service.jobs import JobRunner
    from calib.service.registry import Registry
    from calib.service.store import CaptureStore

    with Registry(tmp_path / "data") as registry:
        runner = JobRunner(registry, CaptureStore(registry), workers=1, queue_per_token=3)
        for _ in range(3):
            runner.submit("calibration", {"capture": "0" * 64, "options": {}}, instrument="lab-1", owner="a" * 16)
        with pytest.raises(Overloaded) as refused:
            runner.submit("calibration", {"capture": "0" * 64, "options": {}}, instrument="lab-1", owner="a" * 16)
        assert refused.value.retry_after_s >= 5
        runner.submit("calibration", {"capture": "0" * 64, "options": {}}, instrument="lab-1", owner="b" * 16)
        assert len(runner.recent(10)) == 4


def test_a_full_disk_is_a_507_and_stores_nothing(tmp_path, monkeypatch):
    """An upload whose bytes meet a full disk takes the rest of its body (no connection reset) and is
    refused 507; its temporary file is gone."""
    from calib.core.errors import NoSpace
    from calib.service.store import Upload

    upload_ = Upload(tmp_path, max_bytes=1 << 20)

    class Full:
        def write(self, _chunk):
            raise OSError(errno.ENOSPC, "No space left on device")

        def close(self):
            pass

    upload_.file.close()
    upload_.file = Full()
    with upload_:
        upload_.write(b"x" * 1000)
        upload_.write(b"y" * 1000)          # taken, dropped
        with pytest.raises(NoSpace):
            upload_.finish()
    assert not list(tmp_path.glob(".upload-*"))


def test_an_unexpected_error_is_json_with_a_reference(tmp_path, monkeypatch):
    with warnings.catch_warnings():     # starlette's client asks for httpx2, which this environment has not
        warnings.filterwarnings("ignore", message=".*httpx2")
        from fastapi.testclient import TestClient

    from calib.service.app import create_app
    from calib.service.store import CaptureStore

    place = Place(tmp_path / "data", None)
    token = new_token(place, "read")

    def broken(self, instrument=None):
        raise RuntimeError(f"a bug near {self.root}")

    monkeypatch.setattr(CaptureStore, "listed", broken)
    app = create_app(place.data_dir, workers=1)
    with TestClient(app, raise_server_exceptions=False) as c:
        r = c.get(f"{API}/captures", headers={"Authorization": f"Bearer {token}"})
    assert r.status_code == 500 and r.headers["content-type"].startswith("application/json")
    assert "internal error" in r.json()["detail"] and str(tmp_path) not in r.text


def test_the_server_is_operable(tmp_path, small):
    """/readyz, /metrics, /docs (offline: its script from the server itself), Location headers, a new token never
    cached, one JSON log line per request naming the token's id and never its secret, --root-path."""
    place = Place(tmp_path / "data", None)
    admin = new_token(place, "admin")
    with serving(place, "--workers", "1", "--root-path", "/calib") as server, server.client(admin) as c:
        assert c.get("/readyz").json()["status"] == "ready"
        page = c.get("/docs")
        assert page.status_code == 200 and "/calib/docs/static/swagger-ui-bundle.js" in page.text
        assert "cdn" not in page.text.lower()
        assert c.get("/docs/static/swagger-ui-bundle.js").status_code == 200
        assert '<meta name="calib-root" content="/calib">' in c.get("/").text
        made = c.post(f"{API}/tokens", json={"name": "bench", "role": "calibrate"})
        assert made.status_code == 201 and made.headers["cache-control"] == "no-store"
        assert made.headers["location"] == f"/calib{API}/tokens/{made.json()['id']}"
        r = upload(c, small)
        assert r.headers["location"] == f"/calib{API}/captures/{r.json()['id']}"
        job = c.post(f"{API}/calibrations", json={"capture": r.json()["id"]})
        assert job.status_code == 202 and job.headers["location"] == f"/calib{API}/jobs/{job.json()['job']}"
        wait_for(c, job.json()["job"])
        metrics = c.get("/metrics").text
        assert 'calib_request_seconds_count{method="POST",route="/api/v1/captures",status="201"} 1.0' in metrics
        assert 'calib_jobs{state="succeeded"} 1.0' in metrics and "calib_queue_depth 0.0" in metrics
        assert 'calib_job_seconds_count{kind="calibration",state="succeeded"} 1.0' in metrics
        assert c.get("/healthz", headers={"X-Request-ID": "bench-42"}).headers["x-request-id"] == "bench-42"
    server.log.close()
    lines = [json.loads(line) for line in (tmp_path / f"serve-{server.url.rsplit(':', 1)[1]}.log").read_text()
             .splitlines() if line.startswith("{")]
    requests = [line for line in lines if line.get("logger") == "calib.service.requests"]
    upload_line = next(line for line in requests if line["route"] == "/api/v1/captures")
    assert upload_line["status"] == 201 and upload_line["token"] == admin.partition(".")[0]
    assert upload_line["latency_s"] > 0 and upload_line["request_id"]
    assert any(line.get("event") == "succeeded" and line.get("job") for line in lines)
    assert any(line.get("request_id") == "bench-42" for line in requests)
    secret = admin.partition(".")[2]
    assert all(secret not in json.dumps(line) for line in lines)
    assert "leaked" not in (tmp_path / f"serve-{server.url.rsplit(':', 1)[1]}.log").read_text()   # SIGTERM, clean


def test_a_running_job_is_cancelled_and_its_worker_freed(tmp_path, small):
    """DELETE cancels a running job at its next stage (a long emcee run: its progress moves first), writes no
    result, and frees its worker for the next job; a queued job cancelled never runs; an ended one is 409."""
    place = Place(tmp_path / "data", None)
    token = new_token(place, "calibrate")
    other = new_token(place, "calibrate")
    with serving(place, "--workers", "1") as server, server.client(token) as c:
        capture = upload(c, small).json()["id"]
        long = c.post(f"{API}/calibrations", json={"capture": capture, "method": "emcee",
                                                    "options": {"walkers": 16, "steps": 100_000}}).json()["job"]
        queued = c.post(f"{API}/calibrations", json={"capture": capture}).json()["job"]
        deadline = time.monotonic() + 120
        while c.get(f"{API}/jobs/{long}").json()["progress"] <= 0.55 and time.monotonic() < deadline:
            time.sleep(0.3)
        assert 0.55 < c.get(f"{API}/jobs/{long}").json()["progress"] < 0.95
        with server.client(other) as stranger:
            assert stranger.delete(f"{API}/jobs/{long}").status_code == 403
        assert c.delete(f"{API}/jobs/{queued}").json()["state"] == "cancelled"
        assert c.delete(f"{API}/jobs/{long}").json()["state"] == "cancelled"
        follow = c.post(f"{API}/calibrations", json={"capture": capture}).json()["job"]
        assert wait_for(c, follow, timeout=120)["state"] == "succeeded"      # the worker is free again
        for job_id in (long, queued):
            job = c.get(f"{API}/jobs/{job_id}").json()
            assert job["state"] == "cancelled" and job["result"] is None, job
        assert c.delete(f"{API}/jobs/{follow}").status_code == 409


def test_the_registry_url_comes_from_the_environment(tmp_path, monkeypatch):
    """CALIB_DATABASE_URL, or the first line of the file CALIB_DATABASE_URL_FILE names, is the registry when
    --database is not given (a password then never shows in the process list)."""
    from serving import cli

    url = f"sqlite:///{tmp_path / 'elsewhere.sqlite'}"
    monkeypatch.setenv("CALIB_DATABASE_URL", url)
    status, out, err = cli("token", "create", "--data-dir", str(tmp_path / "data"), "--name", "env", "--role", "read")
    assert status == 0, err
    assert (tmp_path / "elsewhere.sqlite").exists() and not (tmp_path / "data" / "registry.sqlite").exists()
    monkeypatch.delenv("CALIB_DATABASE_URL")
    (tmp_path / "url").write_text(url + "\n")
    monkeypatch.setenv("CALIB_DATABASE_URL_FILE", str(tmp_path / "url"))
    status, out, err = cli("token", "list", "--data-dir", str(tmp_path / "data"))
    assert status == 0 and "env" in out, err
    monkeypatch.setenv("CALIB_DATABASE_URL_FILE", str(tmp_path / "missing"))
    status, out, err = cli("token", "list", "--data-dir", str(tmp_path / "data"))
    assert status == 2 and "CALIB_DATABASE_URL_FILE" in err


def test_every_list_pages_by_cursor(tmp_path):
    """Lists answer `limit` rows and a Link to the next page; following the cursors gives every row once, in
    order, also when rows are added meanwhile; a cursor this server did not write is a 422."""
    from calib.service.client import Client

    place = Place(tmp_path / "data", None)
    admin = new_token(place, "admin")
    for i in range(6):
        new_token(place, "read")
    with serving(place, "--workers", "1") as server, server.client(admin) as c:
        ids = []
        for seed in range(5):
            ids.append(upload(c, capture_bytes(tmp_path, 10 + seed, 0), instrument=f"lab-{seed % 3}").json()["id"])
        for route, total in (("/captures", 5), ("/tokens", 7), ("/instruments", 3)):
            seen, params = [], {"limit": 2}
            while True:
                r = c.get(f"{API}{route}", params=params)
                assert r.status_code == 200 and len(r.json()) <= 2
                seen += [row["id"] for row in r.json()]
                if "x-next-cursor" not in r.headers:
                    assert "link" not in r.headers
                    break
                assert r.headers["link"].endswith('; rel="next"') and "limit=2" in r.headers["link"]
                params = {"limit": 2, "cursor": r.headers["x-next-cursor"]}
                if route == "/captures" and len(seen) == 2:      # a newer row added meanwhile changes nothing
                    upload(c, capture_bytes(tmp_path, 15, 0))
            assert len(seen) == len(set(seen)) == total, (route, seen)
        assert seen == sorted(seen)
        newest_first = [row["id"] for row in c.get(f"{API}/captures", params={"limit": 1000}).json()]
        assert newest_first[1:] == ids[::-1]
        assert c.get(f"{API}/jobs", params={"cursor": "bm90LWEtY3Vyc29y"}).status_code == 422
        with Client(server.url, token=admin) as client:
            assert len(client.captures()) == 6 and len(client.instruments()) == 3


def test_headers_that_declare_no_numbers_or_huge_text_are_refused_before_reading(tmp_path):
    """A channel of text, and an npz `metadata` member declaring a 2 GB string (its bytes never written: a
    header alone), are refused from their headers: the reader never reaches the missing bytes."""
    import calib

    refs = np.arange(64.0)
    np.savez(tmp_path / "text.npz", reference=refs.astype(str), measurement=refs, fs=1e6, reference_delay_s=1e-7)
    with pytest.raises(calib.InputError, match="real numeric"):
        calib.load_capture(tmp_path / "text.npz")
    path = tmp_path / "meta.npz"
    with zipfile.ZipFile(path, "w") as archive:
        for name, value in (("reference", refs), ("measurement", refs), ("fs", np.float64(1e6)),
                            ("reference_delay_s", np.float64(1e-7))):
            with archive.open(f"{name}.npy", "w") as member:
                np.lib.format.write_array(member, value)
        with archive.open("metadata.npy", "w") as member:
            np.lib.format.write_array_header_1_0(member, {"descr": "<U500000000", "fortran_order": False,
                                                          "shape": ()})
    with pytest.raises(calib.InputError, match="not one JSON text of at most"):
        calib.load_capture(path)


def test_progress_listeners_are_per_thread():
    """A Dask worker runs jobs in threads of one process: each job's reporter hears its own thread's steps."""
    import threading

    from calib.core.progress import listening, progress

    heard = {"a": [], "b": []}
    ready = threading.Barrier(2)

    def job(name):
        with listening(lambda label, fraction: heard[name].append(label)):
            ready.wait()
            with progress(2, f"step of {name}") as bar:
                bar.update()

    threads = [threading.Thread(target=job, args=(n,)) for n in heard]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert set(heard["a"]) == {"step of a"} and set(heard["b"]) == {"step of b"}


def test_a_cursor_without_a_time_zone_is_a_422_and_loopback_names_always_answer(tmp_path):
    import base64

    place = Place(tmp_path / "data", None)
    token = new_token(place, "read")
    with serving(place, "--workers", "1", "--allowed-host", "calib.lab") as server, server.client(token) as c:
        for text in ("2026-01-01T00:00:00|abc", "0001-01-01T00:00:00+01:00|abc"):
            cursor = base64.urlsafe_b64encode(text.encode()).decode().rstrip("=")
            r = c.get(f"{API}/jobs", params={"cursor": cursor})
            assert r.status_code == 422 and "cursor" in r.json()["detail"], (text, r.status_code, r.text)
        assert c.get("/readyz").status_code == 200                         # Host: 127.0.0.1, a health check's
        assert c.get("/readyz", headers={"Host": "calib.lab"}).status_code == 200
        assert c.get("/readyz", headers={"Host": "evil.example"}).status_code == 400
