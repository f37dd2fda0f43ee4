"""Schemathesis against a live ``calib serve``: every operation of the OpenAPI schema, with an admin token,
answers without a 500 and as its schema says (status codes, content types, bodies, headers). In the slow
selection; each operation gets :data:`EXAMPLES` generated requests.

Schemathesis' ``positive_data_acceptance`` is left out: it takes any 4xx to a request the schema allows for a
fault, and most such requests here are refused rightly by what a schema cannot say (random bytes are no
capture, a random id names no job: 422 and 404, each documented)."""

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import positive_data_acceptance

from serving import Place, new_token, serving

EXAMPLES = 50


@pytest.mark.slow
def test_every_operation_answers_as_its_schema_says(tmp_path):
    place = Place(tmp_path / "data", None)
    token = new_token(place, "admin")
    with serving(place, "--workers", "1") as server:
        schema = schemathesis.openapi.from_url(f"{server.url}/openapi.json")
        checked = []
        for result in schema.get_all_operations():
            operation = result.ok()

            @given(case=operation.as_strategy())
            @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), database=None)
            def check(case):
                case.call_and_validate(headers={"Authorization": f"Bearer {token}"},
                                       excluded_checks=[positive_data_acceptance])

            check()
            checked.append(operation.label)
    print(f"{len(checked)} operations, up to {EXAMPLES} requests each: {checked}")
    assert len(checked) >= 16
