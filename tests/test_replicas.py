"""Replicas: several ``calib serve`` processes on one PostgreSQL registry and one capture directory, jobs held by
leases; idempotent job requests; the client's retries (issue 25)."""

import signal
import threading
import time

import pytest

from serving import API, Place, Server, new_token, serving
from test_hardening import wait_for
from test_service import capture_bytes, upload


@pytest.fixture
def shared(tmp_path, postgresql):
    """A data directory and a new PostgreSQL database for it."""
    return Place(tmp_path / "data", postgresql.new_database(), postgresql)


def leases(url: str) -> dict[str, tuple[str, str | None]]:
    """Every job's state and the instance whose lease holds it, read from the registry."""
    import sqlalchemy as sa

    engine = sa.create_engine(url)
    try:
        with engine.connect() as connection:
            return {row.id: (row.state, row.lease_owner)
                    for row in connection.execute(sa.text("SELECT id, state, lease_owner FROM jobs"))}
    finally:
        engine.dispose()


@pytest.mark.slow
def test_two_replicas_lose_no_job_when_each_is_killed_in_turn(tmp_path, shared, dask_cluster):
    """Two replicas on one PostgreSQL registry, their jobs on one Dask scheduler with two workers; 40 jobs; one
    replica SIGKILLed mid-run and restarted, then the other. Every job succeeds exactly once with one record, and
    none is failed by a server's death (its interruptions are counted apart). Prints the takeover time: from the
    kill until no job is held by the dead replica's lease any more (measured: 10.4 and 4.0 s alone on the
    machine, 22.5 and 8.4 s under CI's load, lease 3 s)."""
    token = new_token(shared, "calibrate")
    lease = 3.0

    def replica() -> Server:
        return Server(shared, "--scheduler", dask_cluster, "--lease-s", str(lease), session=True).start()

    servers = {"a": replica(), "b": replica()}
    takeovers = []
    try:
        with servers["a"].client(token) as c:
            capture = upload(c, capture_bytes(tmp_path, 13, 0)).json()["id"]
        jobs = []
        for i in range(40):
            with servers["ab"[i % 2]].client(token) as s:
                jobs.append(s.post(f"{API}/calibrations", json={"capture": capture, "method": "emcee", "options": {
                    "walkers": 16, "steps": 300}}).json()["job"])       # ~5 s each
        for victim, survivor in (("a", "b"), ("b", "a")):
            with servers[victim].client(token) as v:
                instance = v.get("/readyz").json()["instance"]
            deadline = time.monotonic() + 120
            while not any(state == "running" and owner == instance for state, owner in leases(shared.url).values()):
                assert time.monotonic() < deadline, "the victim runs no job"
                time.sleep(0.1)
            killed = time.monotonic()
            servers[victim].signal(signal.SIGKILL)
            while any(state == "running" and owner == instance for state, owner in leases(shared.url).values()):
                assert time.monotonic() < killed + 120, "the dead replica's jobs were not taken over"
                time.sleep(0.1)
            takeovers.append(round(time.monotonic() - killed, 1))
            servers[victim] = replica()
        with servers["a"].client(token) as c:
            finished = [wait_for(c, j, timeout=600) for j in jobs]
            history = c.get(f"{API}/instruments/lab-1/calibrations", params={"limit": 1000}).json()
    finally:
        for server in servers.values():
            server.stop()
    print(f"takeover after a SIGKILL (lease {lease:g} s): {takeovers} s; interruptions "
          f"{sum(j['interruptions'] for j in finished)}, failures {sum(j['failures'] for j in finished)}")
    assert [j["state"] for j in finished] == ["succeeded"] * 40, [j for j in finished if j["state"] != "succeeded"]
    assert all(j["failures"] == 0 for j in finished)
    assert sum(j["interruptions"] for j in finished) >= 2
    assert sorted(h["id"] for h in history) == sorted(j["result"] for j in finished)
    # the takeover times are printed, not asserted (a timed assertion is no test on a shared machine): the lease,
    # then the wait for a free slot on the surviving replica (its own jobs run first); each was taken over
    # within the loops' 120 s above


def test_an_idempotency_key_makes_one_job(tmp_path, small):
    """A POST retried with its Idempotency-Key answers the job the first made (also two at once); the key with
    another request is a 409; another token's same key is its own."""
    place = Place(tmp_path / "data", None)
    token, other = new_token(place, "calibrate"), new_token(place, "calibrate")
    with serving(place, "--workers", "1") as server, server.client(token) as c:
        capture = upload(c, small).json()["id"]
        body = {"capture": capture}
        headers = {"Idempotency-Key": "3f1c9a2e-bench-7"}
        answers = []

        def post():
            with server.client(token) as s:
                answers.append(s.post(f"{API}/calibrations", json=body, headers=headers))

        threads = [threading.Thread(target=post) for _ in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert {a.status_code for a in answers} == {202}
        assert len({a.json()["job"] for a in answers}) == 1
        again = c.post(f"{API}/calibrations", json=dict(body, method="brent"), headers=headers)
        assert again.status_code == 409 and "Idempotency-Key" in again.json()["detail"]
        assert c.post(f"{API}/calibrations", json=body, headers={"Idempotency-Key": "bad key!"}).status_code == 422
        with server.client(other) as o:
            mine = o.post(f"{API}/calibrations", json=body, headers=headers).json()["job"]
        assert mine != answers[0].json()["job"]
        assert len(c.get(f"{API}/jobs").json()) == 2
        wait_for(c, mine)


def test_the_client_retries_through_a_restart(tmp_path, small):
    """calib.Client tries again, with backoff, while no server answers: a request made while the server
    restarts succeeds once it is back, and a job request retried makes one job."""
    from calib.service.client import Client

    place = Place(tmp_path / "data", None)
    token = new_token(place, "calibrate")
    server = Server(place, "--workers", "1").start()
    port = server.url.rsplit(":", 1)[1]
    with Client(server.url, token=token, retries=6) as client:
        capture = client.upload(small, instrument="lab-1")["id"]
        server.stop()

        def restart():
            time.sleep(1.5)
            restarted.append(Server(place, "--workers", "1", port=int(port)).start())

        restarted = []
        thread = threading.Thread(target=restart)
        thread.start()
        try:
            job = client.calibrate(capture)
            assert client.wait(job, timeout=120)["state"] == "succeeded"
            assert len(client.jobs()) == 1
        finally:
            thread.join()
            for s in restarted:
                s.stop()


@pytest.fixture
def small(tmp_path_factory) -> bytes:
    return capture_bytes(tmp_path_factory.mktemp("captures"), 14, seed=1)
