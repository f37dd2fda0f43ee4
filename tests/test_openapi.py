"""The service's OpenAPI document, built in this process (no server): readable operation ids and tags, every
refusal in the one error shape, the upload's reading options as query parameters, a schema for each record;
and no route under ``/api/v1`` answers without a token."""

import dataclasses
import keyword
import warnings
from collections.abc import Iterator

import pytest
from fastapi import FastAPI
from fastapi.routing import APIRoute

from calib.core.result import CalibrationResult
from calib.io.reading import OPTIONS
from calib.service.app import API, API_ROUTERS, create_app
from calib.service.schemas import ResultRecord

with warnings.catch_warnings():     # starlette's client asks for httpx2, which this environment has not
    warnings.filterwarnings("ignore", message=".*httpx2")
    from fastapi.testclient import TestClient

ERROR = "#/components/schemas/ErrorDetail"
KINDS = {float: "number", int: "integer", str: "string"}


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FastAPI]:
    """The application, its lifespan never run (no job runner started): its registry closed at the end."""
    app = create_app(tmp_path_factory.mktemp("openapi") / "data")
    yield app
    app.state.registry.close()


@pytest.fixture(scope="module")
def schema(app: FastAPI) -> dict:
    return app.openapi()


def operations(schema: dict) -> dict[tuple[str, str], dict]:
    """(METHOD, path) -> operation, for the paths under /api/v1."""
    return {(method.upper(), path): op for path, ops in schema["paths"].items() if path.startswith(API + "/")
            for method, op in ops.items()}


def route_functions() -> dict[tuple[str, str], str]:
    """(METHOD, path) -> the name of the function that answers it, from the routers themselves."""
    return {(method, API + route.path): route.endpoint.__name__ for module in API_ROUTERS
            for route in module.router.routes if isinstance(route, APIRoute) for method in route.methods}


def schema_of(response: dict) -> dict | None:
    return response.get("content", {}).get("application/json", {}).get("schema")


def test_every_operation_has_its_functions_name_as_id_and_a_tag(schema: dict) -> None:
    ops = operations(schema)
    assert set(ops) == set(route_functions()) and len(ops) == 16
    for key, op in ops.items():
        assert op["operationId"] == route_functions()[key], key
        assert op["operationId"].isidentifier() and not keyword.iskeyword(op["operationId"]), key
        assert "_api_v1_" not in op["operationId"], key
        assert op.get("tags"), key
    assert len({op["operationId"] for op in ops.values()}) == len(ops)
    assert schema["paths"]["/healthz"]["get"]["operationId"] == "healthz" and "/" not in schema["paths"]


def test_every_operation_documents_401_and_403_as_the_error_shape(schema: dict) -> None:
    assert schema["components"]["schemas"]["ErrorDetail"]["properties"]["detail"]["type"] == "string"
    assert schema["components"]["schemas"]["ErrorDetail"]["required"] == ["detail"]
    for key, op in operations(schema).items():
        for code in ("401", "403"):
            assert schema_of(op["responses"][code]) == {"$ref": ERROR}, (key, code)
        assert "WWW-Authenticate" in op["responses"]["401"]["headers"], key
        assert {"HTTPBearer": []} in op["security"], key


def test_the_library_s_refusals_are_documented_where_they_can_happen(schema: dict) -> None:
    ops = operations(schema)
    for key, op in ops.items():
        if "{" in key[1] or key == ("POST", f"{API}/calibrations"):     # a name the registry may not hold
            assert schema_of(op["responses"]["404"]) == {"$ref": ERROR}, key
        if "requestBody" in op and key != ("POST", f"{API}/captures"):  # a JSON body FastAPI validates
            assert schema_of(op["responses"]["422"]) == {"$ref": ERROR}, key
    assert "HTTPValidationError" not in schema["components"]["schemas"]        # one error shape
    assert schema_of(ops["DELETE", f"{API}/tokens/{{token_id}}"]["responses"]["409"]) == {"$ref": ERROR}


def test_the_upload_documents_its_refusals_and_every_reading_option(schema: dict) -> None:
    upload = operations(schema)["POST", f"{API}/captures"]
    assert upload["operationId"] == "upload_capture"
    for code in ("409", "413", "415"):
        assert schema_of(upload["responses"][code]) == {"$ref": ERROR}, code
    assert schema_of(upload["responses"]["422"]) == {"$ref": ERROR}
    for code in ("200", "201"):
        assert schema_of(upload["responses"][code]) == {"$ref": "#/components/schemas/CaptureRecord"}
    parameters = {p["name"]: p for p in upload["parameters"]}
    assert parameters["instrument"]["required"] is True and parameters["instrument"]["in"] == "query"
    assert len(upload["parameters"]) == len(OPTIONS) + 1
    for option in OPTIONS:
        parameter = parameters[option.flag]
        assert parameter["in"] == "query" and parameter["required"] is False, option.flag
        assert parameter["schema"]["type"] == KINDS[option.kind], option.flag
        assert parameter["schema"].get("enum") == (list(option.choices) if option.choices else None), option.flag
    assert "application/octet-stream" in upload["requestBody"]["content"]


@pytest.mark.parametrize("method, path, model", [
    ("GET", "/calibrations/{calibration_id}", "CalibrationRecord"),
    ("GET", "/measurements/{measurement_id}", "MeasurementRecord"),
    ("GET", "/instruments/{instrument}/calibrations", "CalibrationRecord"),
    ("GET", "/instruments/{instrument}/drift", "Drift"),
    ("GET", "/captures/{capture_id}", "CaptureRecord"),
    ("GET", "/jobs/{job_id}", "JobRecord"),
])
def test_routes_answering_records_document_them(schema: dict, method: str, path: str, model: str) -> None:
    answer = schema_of(operations(schema)[method, API + path]["responses"]["200"])
    assert f"#/components/schemas/{model}" in (answer.get("$ref"), answer.get("items", {}).get("$ref"))
    record = schema["components"]["schemas"][model]
    assert record["properties"] and record.get("additionalProperties") in (None, True)


def test_every_successful_answer_has_a_schema(schema: dict) -> None:
    for key, op in operations(schema).items():
        successes = [code for code in op["responses"] if code.startswith("2")]
        assert successes and all(schema_of(op["responses"][code]) for code in successes), key


def test_the_record_models_name_keys_the_records_have() -> None:
    """The calibration record's typed keys are a result's (``calib calibrate --json``) or the registry's."""
    keys = {f.name for f in dataclasses.fields(CalibrationResult)} | {"success", "status", "message"}
    assert set(ResultRecord.model_fields) - keys == {"id", "instrument", "capture", "created_at"}
    assert ResultRecord.model_config["extra"] == "allow"


def test_no_route_under_the_api_answers_without_a_token(app: FastAPI, schema: dict) -> None:
    """No token, or one that is no token at all: 401, ``{"detail": str}`` and ``WWW-Authenticate: Bearer``.
    Not entered as a context manager: the lifespan (the job runner) is not started."""
    client = TestClient(app)
    for (method, path) in operations(schema):
        url = path.replace("{", "").replace("}", "")        # any value of a path parameter
        for headers in ({}, {"Authorization": "Bearer no-dot-here"}, {"Authorization": "Basic abc"}):
            answer = client.request(method, url, headers=headers, json={} if method == "POST" else None)
            assert answer.status_code == 401, (method, path, headers, answer.text)
            assert isinstance(answer.json()["detail"], str) and answer.headers["www-authenticate"] == "Bearer"
    assert client.get("/healthz").json()["status"] == "ok"


def test_a_request_that_does_not_fit_its_route_is_refused_in_the_one_shape(app: FastAPI) -> None:
    """FastAPI's own validation (a missing parameter, one of the wrong type, a body that is not JSON) answers 422
    with ``{"detail": str}`` too, saying where and what, as the library's refusals do."""
    from calib.service import tokens

    token, _ = tokens.create(app.state.registry, "openapi test", "calibrate")
    client = TestClient(app, headers={"Authorization": f"Bearer {token}"})
    for method, url, kwargs, words in [
        ("GET", f"{API}/jobs?limit=0", {}, "query limit"),
        ("GET", f"{API}/jobs?limit=many", {}, "query limit"),
        ("POST", f"{API}/captures", {"content": b"x"}, "query instrument"),
        ("POST", f"{API}/measurements", {"json": {"capture": "a"}}, "body calibration"),
        ("POST", f"{API}/calibrations", {"content": b"{not json", "headers": {"Content-Type": "application/json"}},
         "body"),
    ]:
        answer = client.request(method, url, **kwargs)
        assert answer.status_code == 422, (url, answer.text)
        detail = answer.json()["detail"]
        assert isinstance(detail, str) and words in detail and "\n" not in detail, (url, detail)
