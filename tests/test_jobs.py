"""The service's jobs against a real ``calib serve`` process on 127.0.0.1: upload, calibrate, poll, and the
record equals ``calib calibrate --json`` on the same file; measurements with a stored calibration equal
``calib measure``; joint calibrations; drift; tokens on every job route; bad requests refused before a job
exists; and jobs that survive SIGTERM and SIGKILL of the server."""

import json
import signal
import time

import httpx
import pytest

import calib
from calib.sim.scene import Noise
from cases import with_reference, with_sweep
from conftest import small_table1
from serving import API, Server, cli, new_token

SAMPLES = 2**18


def capture_file(directory, name: str, seed: int, **reference) -> str:
    scene = with_sweep(small_table1(noise=Noise(measurement_snr_db=30.0)), duration_s=SAMPLES / 1e6)
    if reference:
        scene = with_reference(scene, **reference)
    path = directory / f"{name}.npz"
    calib.save_capture(calib.simulate(scene, rng=seed), path)
    return str(path)


def upload(client: httpx.Client, path: str, instrument: str) -> str:
    with open(path, "rb") as fh:
        answer = client.post(f"{API}/captures", params={"instrument": instrument}, content=fh.read(),
                             headers={"Content-Type": "application/octet-stream"})
    assert answer.status_code in (200, 201), answer.text
    return answer.json()["id"]


def wait(client: httpx.Client, job: str, *, timeout: float = 180.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        record = client.get(f"{API}/jobs/{job}").json()
        assert 0.0 <= record["progress"] <= 1.0
        if record["state"] in ("succeeded", "failed"):
            return record
        time.sleep(0.2)
    raise AssertionError(f"job {job} did not finish in {timeout} s: {record}")


def cli_json(*args) -> dict:
    status, out, err = cli(*args, "--json")
    assert status in (0, 1), err
    return json.loads(out.splitlines()[-1])


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Captures of one instrument, each uploaded for one instrument (a capture belongs to one); "other" has a
    fibre 5 % off under the same name: its coefficient some sigma away at 30 dB (the drift alert)."""
    directory = tmp_path_factory.mktemp("captures")
    names = ("a", "b", "drift-1", "drift-2", "drift-3", "lab-a", "lab-b", "crash-SIGTERM", "crash-SIGKILL", "dask")
    out = {name: capture_file(directory, name, seed) for seed, name in enumerate(names, start=1)}
    out["other"] = capture_file(directory, "other", 99, beta2_s2_per_m=23e-27 * 1.05)
    return out


@pytest.fixture(scope="module")
def service(tmp_path_factory, database):
    """A server with two workers on each database (the registry's SQLite file, the suite's PostgreSQL)."""
    place = database(tmp_path_factory.mktemp("jobs") / "data")
    tokens = {role: new_token(place, role) for role in ("read", "calibrate", "admin")}
    server = Server(place, "--workers", "2").start()
    server.tokens = tokens
    yield server
    server.stop()


def test_a_calibration_job_gives_the_command_lines_record(service, files, tmp_path):
    """Upload, calibrate, poll: the record holds every key of calib calibrate --json with the same numbers
    (the same function made it), plus id, instrument, capture and created_at; a measurement with it equals
    calib measure with the calibration file it holds."""
    with service.client(service.tokens["calibrate"]) as client:
        capture = upload(client, files["a"], "rail-1")
        accepted = client.post(f"{API}/calibrations", json={"capture": capture, "method": "sweep"})
        assert accepted.status_code == 202, accepted.text
        job = wait(client, accepted.json()["job"])
        assert job["state"] == "succeeded" and job["result"] and job["error"] is None and job["progress"] == 1.0
        record = client.get(f"{API}/calibrations/{job['result']}").json()
    expected = cli_json("calibrate", files["a"])
    assert set(expected) - {"capture"} <= set(record)
    assert record["coefficient"] == pytest.approx(expected["coefficient"], rel=1e-12, abs=0)
    # the same function: the same coefficient to the last digits; the distance once came back 2.3e-11 relative
    # apart in a CI run (1.5e-10 m, not reproduced outside it): equal far within anything the std can see
    assert record["distance_m"] == pytest.approx(expected["distance_m"], rel=0, abs=1e-3 * expected["distance_std_m"])
    assert (record["status"], record["order"], record["clock"]) == (expected["status"], expected["order"],
                                                                    expected["clock"])
    assert (record["id"], record["instrument"], record["capture"]) == (job["result"], "rail-1", capture)
    assert record["created_at"].endswith("Z")

    stored = tmp_path / "cal.json"
    stored.write_text(json.dumps(record["calibration_record"]))
    with service.client(service.tokens["calibrate"]) as client:
        other = upload(client, files["b"], "rail-1")
        accepted = client.post(f"{API}/measurements", json={"capture": other, "calibration": record["id"]})
        assert accepted.status_code == 202, accepted.text
        job = wait(client, accepted.json()["job"])
        assert job["state"] == "succeeded", job
        measured = client.get(f"{API}/measurements/{job['result']}").json()
    expected = cli_json("measure", "--calibration", str(stored), files["b"])
    assert measured["distance_m"] == pytest.approx(expected["distance_m"], rel=0, abs=1e-3 * expected["distance_std_m"])
    assert (measured["capture"], measured["calibration"]) == (other, record["id"])
    assert abs(measured["distance_m"] - 6.5) < 3 * measured["distance_std_m"] + 50e-9


def test_a_new_calibration_matches_the_instruments_peak_map_first(service, tmp_path):
    """The service keeps each instrument's peak map with its calibrations: the next calibration of the
    instrument looks for its end face there first, and says so in its peaks (the match's row); the first
    calibration of an instrument has no map to match."""
    first_file, second_file = capture_file(tmp_path, "map-a", 51), capture_file(tmp_path, "map-b", 52)
    records = []
    with service.client(service.tokens["calibrate"]) as client:
        for path in (first_file, second_file):
            capture = upload(client, path, "map-1")
            accepted = client.post(f"{API}/calibrations", json={"capture": capture})
            assert accepted.status_code == 202, accepted.text
            job = wait(client, accepted.json()["job"])
            assert job["state"] == "succeeded", job
            records.append(client.get(f"{API}/calibrations/{job['result']}").json())
    assert not any(p.get("role") == "peak-map" for p in records[0]["peaks"])
    assert [p["range_m"] for p in records[0]["calibration_record"]["peak_map"] if p["role"] == "end-face"] == \
        [pytest.approx(10.0, abs=1e-3)]
    matched = [p for p in records[1]["peaks"] if p.get("role") == "peak-map"]
    assert matched and matched[0]["matched"] and matched[0]["end_face_m"] == pytest.approx(10.0, abs=1e-3)
    assert records[1]["success"] and abs(records[1]["distance_m"] - 6.5) < 3 * records[1]["distance_std_m"] + 50e-9


def test_joint_history_and_drift(service, files):
    """A joint calibration of two captures; the instrument's history newest first; the drift series with
    an alert where the coefficient jumps (a fibre 5 % off under the same instrument name)."""
    with service.client(service.tokens["calibrate"]) as client:
        ids = {name: upload(client, files[name], "drifting") for name in ("drift-1", "drift-2", "drift-3", "other")}
        joint = client.post(f"{API}/calibrations", json={"captures": [ids["drift-1"], ids["drift-2"]],
                                                        "joint": True})
        assert joint.status_code == 202, joint.text
        done = wait(client, joint.json()["job"])
        assert done["state"] == "succeeded", done
        record = client.get(f"{API}/calibrations/{done['result']}").json()
        assert record["capture"] is None and len(record["captures"]) == 2 and record["coefficient_std"] > 0
        for name in ("drift-1", "drift-3", "other"):
            job = client.post(f"{API}/calibrations", json={"capture": ids[name]}).json()["job"]
            assert wait(client, job)["state"] == "succeeded"
        history = client.get(f"{API}/instruments/drifting/calibrations").json()
        drift = client.get(f"{API}/instruments/drifting/drift").json()
        listed = client.get(f"{API}/jobs", params={"limit": 3}).json()
    assert len(history) == 4 and [h["created_at"] for h in history] == sorted((h["created_at"] for h in history),
                                                                           reverse=True)
    assert history[0]["capture"] == ids["other"] and history[-1]["id"] == record["id"]
    series = drift["series"]
    assert [p["id"] for p in series] == [h["id"] for h in reversed(history)]
    assert [p["alert"] for p in series] == [False, False, False, True] and drift["alerts"] == 1
    assert series[-1]["change_sigma"] > 3 and series[2]["change_sigma"] < 3
    assert len(listed) == 3 and listed[0]["created_at"] >= listed[-1]["created_at"]


@pytest.mark.parametrize("method, route, body", [
    ("post", "/calibrations", {"capture": "0" * 64}), ("post", "/measurements", {"capture": "0" * 64,
                                                                                "calibration": "x"}),
    ("get", "/jobs/x", None), ("get", "/jobs", None), ("get", "/calibrations/x", None),
    ("get", "/measurements/x", None), ("get", "/instruments/x/calibrations", None),
    ("get", "/instruments/x/drift", None)])
def test_job_routes_need_a_token_and_a_role(service, method, route, body):
    """No token or a bad one: 401 on every route; a read token: 403 where a job would start."""
    for headers in ({}, {"Authorization": "Bearer nope.nope"}):
        assert httpx.request(method, service.url + API + route, json=body, headers=headers).status_code == 401
    with service.client(service.tokens["read"]) as client:
        status = client.request(method, API + route, json=body).status_code
    assert status == 403 if method == "post" else status in (200, 404, 422)


def test_bad_job_requests_are_refused_before_a_job_exists(service, files):
    """Each refused with its reason (4xx, {"detail": "..."}) and no job queued."""
    with service.client(service.tokens["calibrate"]) as client:
        a = upload(client, files["lab-a"], "lab-a")
        b = upload(client, files["lab-b"], "lab-b")
        before = len(client.get(f"{API}/jobs", params={"limit": 1000}).json())
        calibration = client.post(f"{API}/calibrations", json={"capture": a}).json()["job"]
        calibration = wait(client, calibration)["result"]
        before += 1
        cases = [
            ({"capture": "f" * 64}, 404, "no capture"),
            ({"capture": "../../etc/passwd"}, 422, "not a sha256"),
            ({"capture": a, "method": "simplex"}, 422, "simplex"),
            ({"capture": a, "options": {"pointz": 5}}, 422, "pointz"),
            ({"capture": a, "options": {"points": "many"}}, 422, "points"),
            ({"captures": [a, b], "joint": True}, 422, "one instrument"),
            ({"captures": [a], "joint": True}, 422, "two or more"),
            ({"captures": [a, a], "joint": True}, 422, "twice"),
            ({}, 422, "capture"),
        ]
        for body, status, words in cases:
            answer = client.post(f"{API}/calibrations", json=body)
            assert answer.status_code == status, (body, answer.text)
            assert words in answer.json()["detail"], (body, answer.text)
        answer = client.post(f"{API}/measurements", json={"capture": b, "calibration": calibration})
        assert answer.status_code == 422 and "lab-a" in answer.json()["detail"], answer.text
        for route in ("jobs", "calibrations", "measurements"):       # no id at all: not looked up (a NUL included)
            for bad in ("%00", "x" * 300, "0123456789ABCDEF"):
                answer = client.get(f"{API}/{route}/{bad}")
                assert answer.status_code == 404 and "no " in answer.json()["detail"], (route, bad, answer.text)
        answer = client.post(f"{API}/measurements", json={"capture": b, "calibration": "\u0000"})
        assert answer.status_code == 404, answer.text
        answer = client.get(f"{API}/jobs", params={"state": "sideways"})
        assert answer.status_code == 422 and "state" in answer.json()["detail"]
        assert len(client.get(f"{API}/jobs", params={"limit": 1000}).json()) == before


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_jobs_survive_the_server(tmp_path, files, how, database):
    """Six calibrations queued on one worker; the server stopped (SIGTERM: it drains, or SIGKILL of it and
    its workers) while they run; restarted: every job succeeds, once, with one record each."""
    place = database(tmp_path / "data")
    token = new_token(place, "calibrate")
    server = Server(place, "--workers", "1", "--drain-s", "0.5", session=True).start()
    with server.client(token) as client:
        capture = upload(client, files[f"crash-{how.name}"], "crash-test")
        jobs = [client.post(f"{API}/calibrations", json={"capture": capture}).json()["job"] for _ in range(6)]
        deadline = time.monotonic() + 60
        while client.get(f"{API}/jobs/{jobs[0]}").json()["state"] == "queued":
            assert time.monotonic() < deadline
            time.sleep(0.05)
    server.signal(how)
    assert server.proc.returncode != 0 or how == signal.SIGTERM
    server = Server(place, "--workers", "1", session=True).start()
    try:
        with server.client(token) as client:
            finished = [wait(client, job) for job in jobs]
            history = client.get(f"{API}/instruments/crash-test/calibrations").json()
    finally:
        server.stop()
    assert [j["state"] for j in finished] == ["succeeded"] * 6, finished
    assert all(1 <= j["attempts"] <= 3 for j in finished)
    assert sorted(h["id"] for h in history) == sorted(j["result"] for j in finished)
    assert len({h["coefficient"] for h in history}) == 1


def test_jobs_on_a_dask_scheduler(tmp_path, files, dask_cluster):
    """calib serve --scheduler: the jobs run on an existing Dask cluster's workers (a scheduler and two
    workers on 127.0.0.1), and the record is the command line's."""
    token = new_token(tmp_path / "data", "calibrate")
    server = Server(tmp_path / "data", "--scheduler", dask_cluster).start()
    try:
        with server.client(token) as client:
            capture = upload(client, files["dask"], "on-dask")
            job = wait(client, client.post(f"{API}/calibrations", json={"capture": capture}).json()["job"])
            assert job["state"] == "succeeded", job
            record = client.get(f"{API}/calibrations/{job['result']}").json()
    finally:
        server.stop()
    # a Dask worker runs BLAS on one thread (Dask sets OPENBLAS_NUM_THREADS=1): the roundoff of the objective
    # moves where the two-coefficient polish stops within its tolerance (here 8e-7 of k, 2e-5 of its std)
    alone = cli_json("calibrate", files["dask"])
    assert abs(record["coefficient"] - alone["coefficient"]) < 0.01 * alone["coefficient_std_stat"]
