"""Captures of a real instrument that calib did not write (tests/realistic.py): right within the stated
uncertainty, or a status that says why not. The table is tests/cases.py's IMPERFECTIONS."""

import pytest

import calib

from cases import IMPERFECTIONS
from realistic import build

SLACK_M = 50e-9
"""The rule's allowance beyond 3 sigma: the method's floor on noise-free captures (tens of nanometres)."""


def _judge(case, result):
    truth = case.instrument.distance_m
    error = result.distance_m - truth
    if case.inside:
        assert result.success, (case.name, result.status, result.message)
        assert abs(error) < case.within_m, (case.name, error)
    if result.success:
        assert abs(error) < 3 * result.distance_std_m + SLACK_M, (case.name, error, result.distance_std_m,
                                                                 result.clock, result.order)


KNOWN = {("reference drift 1e-6 per s", "hann"):
         "drift 1e-6/s with a Hann window: the data choose two coefficients (weight 0.99) and move the distance "
         "by 325 nm to +432 nm at a stated 127 nm (seed 2; 3.4 sigma): not understood yet"}
PARAMS = [pytest.param(case, window, id=f"{case.name}-{window}",
                       marks=[pytest.mark.xfail(strict=True, reason=KNOWN[case.name, window])]
                       if (case.name, window) in KNOWN else [])
          for case in IMPERFECTIONS for window in ("rectangular", "hann")]


@pytest.mark.parametrize("case, window", PARAMS)
def test_right_or_flagged(case, window):
    seeds = (1,) if case.inside else (1, 2)
    for seed in seeds:
        _judge(case, calib.calibrate(build(case.instrument, rng=seed), window=window))


def test_the_clock_follows_the_end_face():
    """A tone of an end face: the synthetic clock; a chirped one (a delay fibre unlike the reference): the
    end-face clock, whose scale is the end face's frequency at the sweep start."""
    tone = calib.calibrate(build(IMPERFECTIONS[4].instrument, rng=1))
    assert tone.clock == "synthetic" and tone.clock_test["chosen"] == "synthetic"
    other = next(c for c in IMPERFECTIONS if "another type" in c.name)
    chirped = calib.calibrate(build(other.instrument, rng=1))
    assert chirped.clock == "end-face" and chirped.clock_test["statistic"] > chirped.clock_test["threshold"]
    forced = calib.calibrate(build(other.instrument, rng=1), clock="synthetic")
    assert abs(forced.distance_m - other.instrument.distance_m) > 100 * forced.distance_std_m   # why it matters


def test_an_unsure_end_face_is_a_status_not_a_guess():
    """A port reflection stronger than the end face: the farthest fibre-like peak is taken, and the result
    says the choice is ambiguous and how to settle it; the hint settles it."""
    inst = IMPERFECTIONS[4].instrument.with_(fibre_peaks=((0.5, 0.3), (1.5, 2.0)))
    result = calib.calibrate(build(inst, rng=1))
    assert result.status is calib.Status.AMBIGUOUS and not result.success
    assert "--fiber-range" in result.message and "1.5 m" in result.message and "10 m" in result.message
    settled = calib.calibrate(build(inst, rng=1), fiber_range_m=10.0)
    assert settled.success and abs(settled.distance_m - inst.distance_m) < 3 * settled.distance_std_m + SLACK_M
