"""The service's client against a real ``calib serve`` process on 127.0.0.1: :class:`calib.Client` (upload,
calibrate, wait: the record of ``calib calibrate --json``; measure; drift; the server's refusals as errors with
its status and message; a failed job) and ``calib submit`` (its record, its job id, its exit statuses)."""

import json

import pytest

import calib
from calib.core.errors import JobFailed, ServiceError
from serving import Server, cli, free_port, new_token
from test_jobs import capture_file, cli_json

INSTRUMENT = "client-rig"


@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    directory = tmp_path_factory.mktemp("client-captures")
    return {name: capture_file(directory, name, seed) for seed, name in enumerate(("a", "b", "c", "d"), start=11)}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    data_dir = tmp_path_factory.mktemp("client") / "data"
    tokens = {role: new_token(data_dir, role) for role in ("read", "calibrate")}
    server = Server(data_dir, "--workers", "2").start()
    server.tokens = tokens
    yield server
    server.stop()


@pytest.fixture
def service(server):
    with calib.Client(server.url, server.tokens["calibrate"]) as client:
        yield client


def test_client_calibrates_as_the_command_line(service, captures):
    """Upload, calibrate, wait: the record of calib calibrate --json on the same file (the coefficient to
    1e-12); a measurement with it; the instrument's history and drift hold it."""
    capture = service.upload(captures["a"], INSTRUMENT)
    assert service.upload(captures["a"], INSTRUMENT)["id"] == capture["id"]       # the same bytes again
    with open(captures["b"], "rb") as fh:
        other = service.upload(fh.read(), INSTRUMENT)                               # bytes, not a path
    job = service.wait(service.calibrate(capture["id"], "sweep"), timeout=120)
    assert job["state"] == "succeeded" and job["progress"] == 1.0 and job["error"] is None
    record = service.calibration(job["result"])
    expected = cli_json("calibrate", captures["a"])
    assert set(expected) - {"capture"} <= set(record)
    assert record["coefficient"] == pytest.approx(expected["coefficient"], rel=1e-12, abs=0)
    assert record["distance_m"] == pytest.approx(expected["distance_m"], rel=0, abs=1e-3 * expected["distance_std_m"])
    assert (record["instrument"], record["capture"], record["status"]) == (INSTRUMENT, capture["id"],
                                                                          expected["status"])

    measured = service.wait(service.measure(other["id"], record["id"]), timeout=120)
    measurement = service.measurement(measured["result"])
    assert (measurement["capture"], measurement["calibration"]) == (other["id"], record["id"])
    assert abs(measurement["distance_m"] - 6.5) < 3 * measurement["distance_std_m"] + 50e-9

    second = service.calibration(service.wait(service.calibrate(other["id"]), timeout=120)["result"])
    history = service.calibrations(INSTRUMENT)
    drift = service.drift(INSTRUMENT)
    assert [h["id"] for h in history] == [second["id"], record["id"]]
    assert [p["id"] for p in drift["series"]] == [record["id"], second["id"]] and drift["alerts"] == 0
    assert {"id": INSTRUMENT, "captures": 2}.items() <= next(i for i in service.instruments()
                                                              if i["id"] == INSTRUMENT).items()
    assert {j["id"] for j in service.jobs(limit=3)} >= {job["id"], measured["id"]}


def test_client_errors_carry_the_servers_message(server, service, captures):
    """A bad token: the 401 and its message; an unknown capture: 404; a read token starting a job: 403; a job
    that fails (a sweep the record does not hold): wait raises with its error; waiting too little: a timeout."""
    with calib.Client(server.url, "0123456789abcdef.nope") as stranger, pytest.raises(ServiceError) as refused:
        stranger.instruments()
    assert refused.value.status == 401 and refused.value.detail == "unknown or revoked token"
    assert isinstance(refused.value, calib.InputError)

    with pytest.raises(ServiceError, match="404 no capture") as missing:
        service.calibrate("f" * 64)
    assert missing.value.status == 404
    capture = service.upload(captures["c"], "client-errors")["id"]
    with calib.Client(server.url, server.tokens["read"]) as reader, pytest.raises(ServiceError) as forbidden:
        reader.calibrate(capture)
    assert forbidden.value.status == 403 and "calibrate" in forbidden.value.detail
    with pytest.raises(ServiceError, match="pointz") as bad_option:
        service.calibrate(capture, pointz=5)
    assert bad_option.value.status == 422

    job = service.calibrate(capture, sweep_index=99)
    with pytest.raises(JobFailed, match="sweep-index 99") as failed:
        service.wait(job, timeout=120)
    assert failed.value.job["state"] == "failed" and failed.value.job["id"] == job
    with pytest.raises(TimeoutError, match="still"):
        service.wait(service.calibrate(capture), timeout=0)


def test_no_server_or_no_token_is_said():
    with pytest.raises(calib.InputError, match="no token"):
        calib.Client("http://127.0.0.1:9", "")
    with calib.Client(f"http://127.0.0.1:{free_port()}", "x.y", timeout=5) as nowhere, \
            pytest.raises(ServiceError, match="no calibration service answers") as unreachable:
        nowhere.instruments()
    assert unreachable.value.status is None


def test_submit_waits_for_the_record(server, captures, monkeypatch):
    """calib submit --wait --json, the token from CALIB_TOKEN: exit 0 and one JSON object, the record the
    client gets for the same capture; the text form says the coefficient."""
    monkeypatch.setenv("CALIB_TOKEN", server.tokens["calibrate"])
    status, out, err = cli("submit", captures["d"], "--server", server.url, "--instrument", "submitted", "--wait",
                           "--json")
    assert status == 0, err
    lines = out.splitlines()
    assert len(lines) == 1
    record = json.loads(lines[0])
    assert record["success"] is True and record["instrument"] == "submitted"
    with calib.Client(server.url) as service:                   # the token from the environment too
        stored = service.calibration(record["id"])
    assert stored["coefficient"] == record["coefficient"] and stored["capture"] == record["capture"]

    status, out, err = cli("submit", captures["d"], "--server", server.url, "--instrument", "submitted", "--wait",
                           "--options", '{"points": 5}')
    assert status == 0, err
    assert "coefficient  k = " in out and "submitted" in out


def test_submit_without_wait_prints_the_job(server, captures):
    status, out, err = cli("submit", captures["d"], "--server", server.url, "--token", server.tokens["calibrate"],
                           "--instrument", "submitted")
    assert status == 0, err
    job = out.strip()
    assert len(out.splitlines()) == 1 and len(job) == 16
    with calib.Client(server.url, server.tokens["read"]) as service:
        assert service.job(job)["kind"] == "calibration"
    status, out, err = cli("submit", captures["d"], "--server", server.url, "--token", server.tokens["calibrate"],
                           "--instrument", "submitted", "--json")
    assert status == 0, err
    assert json.loads(out)["state"] in ("queued", "running", "succeeded")


@pytest.mark.parametrize("case", ["bad token", "read token", "bad option", "no server", "no such file"])
def test_submit_refused_exits_2_with_the_message(server, captures, case, monkeypatch):
    monkeypatch.delenv("CALIB_TOKEN", raising=False)
    url, token, extra, words = server.url, server.tokens["calibrate"], [], ""
    if case == "bad token":
        token, words = "0123456789abcdef.nope", "401 unknown or revoked token"
    elif case == "read token":
        token, words = server.tokens["read"], "403"
    elif case == "bad option":
        extra, words = ["--options", '{"pointz": 5}'], "pointz"
    elif case == "no server":
        url, words = f"http://127.0.0.1:{free_port()}", "no calibration service answers"
    path = captures["d"] + (".missing" if case == "no such file" else "")
    words = words or "No such file"
    status, out, err = cli("submit", path, "--server", url, "--token", token, "--instrument", "submitted",
                           "--wait", "--json", *extra)
    assert status == 2 and out == "", (status, out, err)
    assert len(err.strip().splitlines()) == 1 and words in err, err


def test_submit_that_does_not_succeed_exits_1(server, captures):
    """A calibration that ran and ended with a status that is not success (an emcee chain too short): exit 1,
    the record printed; a job that failed: exit 1, its error on stderr and its record on stdout."""
    common = ["--server", server.url, "--token", server.tokens["calibrate"], "--instrument", "submitted", "--wait",
              "--json"]
    status, out, err = cli("submit", captures["d"], *common, "--method", "emcee", "--options",
                           '{"walkers": 16, "steps": 60, "bounds": [[1e-11, 4e-11]]}')
    assert status == 1, err
    record = json.loads(out)
    assert record["status"] == "chain_short" and record["success"] is False
    status, out, err = cli("submit", captures["d"], *common, "--options", '{"sweep_index": 99}')
    assert status == 1 and json.loads(out)["state"] == "failed"
    assert "failed: --sweep-index 99" in err
