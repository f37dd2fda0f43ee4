"""A test that needs an absent system program skips with how to install it, and fails where CI asks
(tests/system.py): CI cannot pass by skipping."""

import pytest
from _pytest.outcomes import Failed, Skipped

from system import REQUIRE_VARIABLE, skipped_by, unavailable


def test_an_absent_program_skips_with_its_reason(monkeypatch):
    monkeypatch.delenv(REQUIRE_VARIABLE, raising=False)
    with pytest.raises(Skipped, match="install it thus"):
        unavailable("no such program: install it thus")


def test_ci_turns_the_skip_into_a_failure(monkeypatch):
    monkeypatch.setenv(REQUIRE_VARIABLE, "1")
    with pytest.raises(Failed, match=f"install it thus.*{REQUIRE_VARIABLE}=1"):
        unavailable("no such program: install it thus")
    monkeypatch.setenv("CALIB_SKIP_SOMETHING", "1")
    with pytest.raises(Failed, match="CALIB_SKIP_SOMETHING=1"):
        skipped_by("CALIB_SKIP_SOMETHING")


def test_a_skip_variable_skips_only_when_set(monkeypatch):
    monkeypatch.delenv(REQUIRE_VARIABLE, raising=False)
    monkeypatch.delenv("CALIB_SKIP_SOMETHING", raising=False)
    skipped_by("CALIB_SKIP_SOMETHING")                     # not set: nothing happens
    monkeypatch.setenv("CALIB_SKIP_SOMETHING", "1")
    with pytest.raises(Skipped):
        skipped_by("CALIB_SKIP_SOMETHING")
