"""The calibration service, against a real ``calib serve`` process on 127.0.0.1: tokens and roles, uploads
stored once or refused with the command line's message and nothing left behind, restarts; the registry's
migrations. Each test of a registry runs on both databases: SQLite (the default, ``DIR/registry.sqlite``) and
PostgreSQL (``--database postgresql://...``, a new database on the test session's own server, tests/pg.py)."""

import hashlib
import io
import json
import subprocess
import sys

import pytest
import sqlalchemy as sa

import calib
from cases import with_sweep
from conftest import small_table1
from serving import API, Place, Server, as_place, cli, free_port, new_token, serving

__all__ = ["API", "Place", "Server", "as_place", "cli", "free_port", "new_token", "serving"]   # as before the move
ROLES = ("read", "calibrate", "admin")
BAD_INSTRUMENTS = ["../x", "a/b", "..", "a..b", ".hidden", "", "x" * 65, "lab 1", "x'; DROP TABLE captures;--",
                   "1 OR 1=1", "%2e%2e"]


def capture_bytes(tmp_path, samples_log2: int, seed: int) -> bytes:
    path = tmp_path / f"capture-{samples_log2}-{seed}.npz"
    calib.save_capture(calib.simulate(with_sweep(small_table1(), duration_s=2**samples_log2 / 1e6), rng=seed), path)
    return path.read_bytes()


@pytest.fixture(scope="module")
def service(tmp_path_factory, database):
    """A server with a token of each role, and one revoked."""
    place = database(tmp_path_factory.mktemp("service") / "data")
    tokens = {role: new_token(place, role) for role in ROLES}
    tokens["revoked"] = new_token(place, "admin")
    status, _, err = cli("token", "revoke", *place.options, tokens["revoked"].partition(".")[0])
    assert status == 0, err
    with serving(place) as server:
        server.tokens = tokens
        yield server


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> bytes:
    """A valid npz capture of 2**14 samples (270 kB)."""
    return capture_bytes(tmp_path_factory.mktemp("captures"), 14, seed=1)


def stored_state(server) -> tuple:
    """What the service holds: its capture list, and every file in its data directory but the database."""
    with server.client(server.tokens["read"]) as c:
        listed = c.get(f"{API}/captures").json()
    files = sorted(str(p.relative_to(server.data_dir)) for p in server.data_dir.rglob("*")
                   if not p.name.startswith("registry.sqlite"))
    return listed, files


def table_names(url: str) -> set[str]:
    engine = sa.create_engine(url)
    try:
        return set(sa.inspect(engine).get_table_names())
    finally:
        engine.dispose()


def upload(client, body, instrument="lab-1", **params):
    return client.post(f"{API}/captures", params={"instrument": instrument, **params}, content=body)


def test_token_create_prints_the_token_last_and_keeps_only_a_hash(tmp_path, place):
    options = place.options
    proc = subprocess.run([sys.executable, "-m", "calib", "token", "create", *options,
                           "--name", "lab script", "--role", "calibrate"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    token = proc.stdout.splitlines()[-1]
    token_id, _, secret = token.partition(".")
    assert len(secret) >= 40 and "shown once" in proc.stderr
    database = place.contents()
    assert token_id.encode() in database and secret.encode() not in database
    status, out, _ = cli("token", "list", *options, "--json")
    [record] = [json.loads(line) for line in out.splitlines()]
    assert record == {**record, "id": token_id, "name": "lab script", "role": "calibrate", "revoked_at": None}
    assert secret not in out
    status, out, _ = cli("token", "list", *options)
    assert status == 0 and token_id in out and secret not in out
    assert cli("token", "revoke", *options, token_id)[0] == 0
    status, _, err = cli("token", "revoke", *options, token_id)
    assert status == 2 and "revoked already" in err and len(err.strip().splitlines()) == 1
    status, _, err = cli("token", "revoke", *options, "nope")
    assert (status, err.strip()) == (2, "calib: error: no token 'nope' (see 'calib token list')")
    status, _, err = cli("token", "create", "--data-dir", str(tmp_path / "other"), "--name", "x", "--role", "root")
    assert status == 2 and "unknown token role 'root'" in err and not (tmp_path / "other").exists()


def test_health_and_openapi_need_no_token(service):
    with service.client() as c:
        assert c.get("/healthz").json() == {"status": "ok", "version": calib.__version__}
        schema = c.get("/openapi.json").json()
    assert {f"{API}/captures", f"{API}/captures/{{capture_id}}", f"{API}/instruments", f"{API}/tokens",
            f"{API}/tokens/{{token_id}}"} <= set(schema["paths"])
    assert "HTTPBearer" in schema["components"]["securitySchemes"]


ROUTES = [  # method, path, the role it needs, a body, the status a token allowed gets
    ("GET", f"{API}/captures", "read", None, 200),
    ("GET", f"{API}/captures/{'0' * 64}", "read", None, 404),
    ("GET", f"{API}/instruments", "read", None, 200),
    ("POST", f"{API}/captures?instrument=auth-test&format=npz", "calibrate", b"junk", 422),
    ("GET", f"{API}/tokens", "admin", None, 200),
    ("POST", f"{API}/tokens", "admin", {"name": "made by the auth test", "role": "read"}, 201),
    ("DELETE", f"{API}/tokens/0123456789abcdef", "admin", None, 404),
]


@pytest.mark.parametrize("method, path, needed, body, allowed", ROUTES, ids=[f"{r[0]} {r[1][:30]}" for r in ROUTES])
def test_every_route_needs_a_token_of_its_role(service, method, path, needed, body, allowed):
    real = service.tokens["read"]
    credentials = {"none": None, "unknown": "0123456789abcdef.not-a-secret", "malformed": "no-dot-here",
                   "wrong secret": real.partition(".")[0] + ".wrong", "revoked": service.tokens["revoked"],
                   **{role: service.tokens[role] for role in ROLES}}
    for who, token in credentials.items():
        with service.client(token) as c:
            kwargs = {"json": body} if isinstance(body, dict) else {"content": body}
            r = c.request(method, path, **kwargs)
        if who in ROLES:
            expected = allowed if ROLES.index(who) >= ROLES.index(needed) else 403
        else:
            expected = 401
        assert r.status_code == expected, (who, r.status_code, r.text)
        if expected in (401, 403):
            assert isinstance(r.json()["detail"], str)
        if expected == 401:
            assert r.headers["www-authenticate"] == "Bearer"
    with service.client() as c:   # a scheme other than Bearer is no token
        assert c.request(method, path, headers={"Authorization": f"Basic {real}"}).status_code == 401


def test_a_token_revoked_while_the_server_runs_stops_at_once(service):
    token = new_token(service.place, "read")
    with service.client(token) as c:
        assert c.get(f"{API}/instruments").status_code == 200
        assert cli("token", "revoke", *service.place.options, token.partition(".")[0])[0] == 0
        assert c.get(f"{API}/instruments").status_code == 401


def test_upload_stores_a_capture_once_under_its_sha256(service, small, tmp_path):
    sha = hashlib.sha256(small).hexdigest()
    (tmp_path / "small.npz").write_bytes(small)
    expected = calib.load_capture(tmp_path / "small.npz")
    with service.client(service.tokens["calibrate"]) as c:
        first = upload(c, small, instrument="lab-1")
        assert first.status_code == 201, first.text
        record = first.json()
        assert record["id"] == record["sha256"] == sha
        assert (record["instrument"], record["samples"], record["fs"], record["reference_delay_s"], record["format"],
                record["size_bytes"]) == ("lab-1", 2**14, 1.0e6, expected.reference_delay_s, "npz", len(small))
        again = upload(c, small, instrument="lab-1")
        assert again.status_code == 200 and again.json() == record
        assert c.get(f"{API}/captures/{sha}").json() == record
        assert c.get(f"{API}/captures", params={"instrument": "lab-1"}).json() == [record]
        assert c.get(f"{API}/captures", params={"instrument": "lab-2"}).json() == []
        assert {"id": "lab-1", "captures": 1} in [{k: i[k] for k in ("id", "captures")}
                                                  for i in c.get(f"{API}/instruments").json()]
        conflict = upload(c, small, instrument="lab-2")
        assert conflict.status_code == 409 and "stored already" in conflict.json()["detail"]
    files = list((service.data_dir / "captures").rglob("*.npz"))
    assert files == [service.data_dir / "captures" / sha[:2] / f"{sha}.npz"]
    assert files[0].read_bytes() == small


def test_instruments_are_listed_in_the_order_of_their_ids_on_every_database(service, tmp_path):
    """Code-point order, as SQLite sorts, whatever the database's collation (en-US would put lab- before Lab-)."""
    with service.client(service.tokens["calibrate"]) as c:
        for samples_log2, instrument in ((11, "lab-order-a"), (12, "Lab-order-b")):    # bytes not seen before
            assert upload(c, capture_bytes(tmp_path, samples_log2, seed=4), instrument=instrument).status_code == 201
        ids = [i["id"] for i in c.get(f"{API}/instruments").json()]
    assert ids == sorted(ids) and ids.index("Lab-order-b") < ids.index("lab-order-a")


def cli_message(tmp_path, monkeypatch, body: bytes, *options) -> str:
    """What ``calib convert`` says of ``body`` as a file named ``upload``, without its 'calib: error: '."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "upload").write_bytes(body)
    status, _, err = cli("convert", "upload", "out.npz", *options)
    assert status == 2
    return err.strip().removeprefix("calib: error: ")


def test_bad_uploads_are_refused_with_the_cli_message_and_nothing_stored(service, small, tmp_path, monkeypatch):
    other = capture_bytes(tmp_path, 13, seed=2)      # bytes the service has not seen
    cases = [  # body, query, status, the message (the command line's where it has one)
        (b"junk" * 100, {"format": "npz"}, 422, cli_message(tmp_path, monkeypatch, b"junk" * 100, "--format", "npz")),
        (small[:len(small) // 2], {}, 422, cli_message(tmp_path, monkeypatch, small[:len(small) // 2],
                                                       "--format", "npz")),
        (other, {"format": "csv"}, 422, cli_message(tmp_path, monkeypatch, other, "--format", "csv")),
        (other, {"format": "hdf5"}, 422, cli_message(tmp_path, monkeypatch, other, "--format", "hdf5")),
        (b"junk" * 100, {}, 422, "upload: its format does not show in its first bytes"),
        (b"", {}, 422, "the upload is empty"),
        (other, {"fs": "fast"}, 422, "query parameter fs: invalid float value: 'fast'"),
        (other, {"colour": "red"}, 422, "unknown query parameter(s) colour"),
        (other, {"format": "tiff"}, 422, "query parameter format: invalid choice: 'tiff'"),
    ]
    before = stored_state(service)
    with service.client(service.tokens["calibrate"]) as c:
        for body, params, status, message in cases:
            r = upload(c, body, instrument="lab-bad", **params)
            assert r.status_code == status, (params, r.text)
            assert r.json()["detail"].startswith(message), (params, r.json()["detail"], message)
        r = c.post(f"{API}/captures", params={"instrument": "lab-bad"}, content=other,
                   headers={"Content-Type": "multipart/form-data; boundary=x"})
        assert r.status_code == 415 and "application/octet-stream" in r.json()["detail"]
        assert "lab-bad" not in [i["id"] for i in c.get(f"{API}/instruments").json()]
    assert stored_state(service) == before
    assert not list(service.data_dir.glob(".upload-*"))


def test_path_like_and_injection_instrument_ids_are_refused(service, small):
    before = stored_state(service)
    with service.client(service.tokens["calibrate"]) as c:
        for instrument in BAD_INSTRUMENTS:
            for r in (upload(c, small, instrument=instrument),
                      c.get(f"{API}/captures", params={"instrument": instrument})):
                assert r.status_code == 422, (instrument, r.text)
                assert r.json()["detail"].startswith("instrument id"), r.text
        assert c.get(f"{API}/captures/..%2F..%2Fregistry.sqlite").status_code in (404, 422)
        assert c.get(f"{API}/captures/{'0' * 63}'").json()["detail"].endswith("64 hex digits (0-9, a-f)")
    with service.client(service.tokens["admin"]) as c:   # ids the registry cannot hold are no token, on any database
        for token_id in ("%00", "0123456789abcde%00", "x' OR '1'='1"):
            r = c.delete(f"{API}/tokens/{token_id}")
            assert r.status_code == 404 and r.json()["detail"].startswith("no token"), (token_id, r.text)
    assert stored_state(service) == before
    assert {"captures", "instruments", "tokens"} <= table_names(service.place.url)


def test_uploads_over_the_limit_are_refused_before_and_while_reading(tmp_path, place):
    token = new_token(place, "calibrate")
    big = capture_bytes(tmp_path, 17, seed=3)         # 2.1 MB
    assert len(big) > 2**20
    with serving(place, "--max-upload-mb", "1") as server:
        with server.client(token) as c:
            declared = upload(c, big)
            chunked = upload(c, (big[i:i + 65536] for i in range(0, len(big), 65536)))
            listed = c.get(f"{API}/captures").json()
    assert declared.status_code == 413 and f"({len(big):,} bytes)" in declared.json()["detail"]
    assert chunked.request.headers.get("transfer-encoding") == "chunked"
    assert chunked.status_code == 413 and "over the limit of 1,048,576 bytes" in chunked.json()["detail"]
    assert listed == []
    assert sorted(p.name for p in place.data_dir.iterdir()) == ([] if place.database else ["registry.sqlite"])


def test_the_registry_survives_a_restart(place, small):
    token = new_token(place, "calibrate")
    with serving(place) as server, server.client(token) as c:
        record = upload(c, small, instrument="bench-7").json()
    with serving(place) as server, server.client(token) as c:
        assert c.get(f"{API}/captures", params={"instrument": "bench-7"}).json() == [record]
        assert upload(c, small, instrument="bench-7").status_code == 200


def test_migrations_make_the_schema_once_and_match_the_models(tmp_path, place):
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    from calib.service.registry import Base, Registry

    url = place.database
    if url is None:   # an empty SQLite file of its own, not the data directory's default
        (tmp_path / "empty.sqlite").write_bytes(b"")
        url = f"sqlite:///{tmp_path / 'empty.sqlite'}"
    assert table_names(url) == set()
    for _ in range(2):     # the second opening finds the schema there and changes nothing
        with Registry(tmp_path, url) as registry, registry.engine.connect() as connection:
            context = MigrationContext.configure(connection)
            assert context.get_current_revision() == "0002"
            assert set(sa.inspect(connection).get_table_names()) == {
                "alembic_version", "tokens", "instruments", "captures", "jobs", "calibrations", "measurements"}
            assert compare_metadata(context, Base.metadata) == []
    assert not (tmp_path / "registry.sqlite").exists()


def test_migrations_render_for_postgresql():
    """The schema is portable: Alembic writes it as PostgreSQL DDL (offline, no server needed)."""
    from alembic import command
    from alembic.config import Config

    from calib.service.registry import MIGRATIONS

    out = io.StringIO()
    config = Config(output_buffer=out)
    config.set_main_option("script_location", str(MIGRATIONS))
    config.set_main_option("sqlalchemy.url", "postgresql://calib@localhost/calib")
    command.upgrade(config, "head", sql=True)
    ddl = out.getvalue()
    assert "CREATE TABLE captures" in ddl and "DOUBLE PRECISION" in ddl and "CONSTRAINT uq_captures_sha256" in ddl
