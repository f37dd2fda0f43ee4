"""Stage 1's step: a record resampled at every ``step``-th half cycle of the reference when the measurement's
beats lie far below the resampled Nyquist frequency (calib.pipeline.reference.measurement_step).

The coefficients are the paper's (per half cycle) whatever the step: a stepped record gives the result of
the every-half-cycle record within a fraction of its uncertainty, on captures built with plain numpy
(tests/realistic.py), not by the simulator.
"""

import math

import numpy as np
import pytest

import calib
import calib.pipeline.reference
from calib.pipeline.preparation import aliased
from calib.calibration.single import calibrate_prepared
from calib.pipeline.reference import STEP_FILL, measurement_step, reference_phase

from conftest import small_table1
from realistic import C, Instrument, build

# a 400 m reference and reflectors within 7 m: the beats reach 7/400 = 0.0175 cycles per half cycle
FAR = Instrument(fs_hz=2.5e6, duration_s=1.0, tau_ref_s=400.0 / C, end_face=(5.0, 1.0), targets=((2.0, 0.6),),
                 target_snr_db=20.0)
SLACK_M = 50e-9


def _step(capture):
    return measurement_step(capture.measurement, reference_phase(capture.reference, capture.fs), capture.fs)


def test_the_step_is_the_largest_power_of_two_the_beats_leave_room_for():
    """The farthest beat at 7 m of 400 m per cycle: STEP_FILL / 0.0175 = 7.1, so 4 (the periodogram's bin
    and the slowest reference beat only widen the band); a record whose beats fill the band: 1; a reflector
    at 150 m added: 1; the same capture without noise: 4."""
    assert STEP_FILL / (7.0 / 400.0) == pytest.approx(7.14, rel=1e-2)
    assert _step(build(FAR, rng=1)) == 4
    assert _step(calib.simulate(small_table1(), rng=1)) == 1
    assert _step(build(FAR.with_(targets=((2.0, 0.6), (145.0, 0.2))), rng=1)) == 1
    # noise-free: the periodogram's floor is rounding; what counts is the beats' band within the peaks'
    # dynamic range (100 dB), which the window's leakage widens (4 here, not 1)
    assert _step(build(FAR.with_(target_snr_db=None), rng=1)) == 4


@pytest.mark.parametrize("clock", ["synthetic", "end-face"])
def test_a_stepped_record_gives_the_every_half_cycle_result(clock):
    """Same capture, step 4 and step 1: coefficient and distance within half a sigma of each other (the box
    over four half cycles folds other noise into the band at the same density: the estimates differ by a
    small part of their noise), the same stds, noise and SNR per half cycle, and both right."""
    capture = build(FAR, rng=2)
    stepped = calib.prepare(capture, clock=clock)
    every = calib.prepare(capture, clock=clock, step=1)
    assert (stepped.resampled.step, every.resampled.step) == (4, 1)
    assert stepped.resampled.half_cycles == pytest.approx(every.resampled.half_cycles, abs=4)
    a, b = (calibrate_prepared(p, order=1) for p in (stepped, every))
    assert a.success and b.success
    assert abs(a.coefficient - b.coefficient) < 0.5 * b.coefficient_std
    assert abs(a.distance_m - b.distance_m) < 0.5 * b.distance_std_m
    assert a.coefficient_std == pytest.approx(b.coefficient_std, rel=0.1)
    assert a.distance_std_m == pytest.approx(b.distance_std_m, rel=0.1)
    assert a.noise_sigma == pytest.approx(b.noise_sigma, rel=0.05)
    assert a.snr_target == pytest.approx(b.snr_target, rel=0.1)
    assert a.fwhm_m == pytest.approx(b.fwhm_m, rel=1e-3)
    assert np.allclose(a.bounds, b.bounds, rtol=1e-12, atol=0)
    assert set(a.to_dict()) == set(b.to_dict())
    for r in (a, b):
        assert abs(r.coefficient - FAR.coefficient) < 3 * r.coefficient_std
        assert abs(r.distance_m - FAR.distance_m) < 3 * r.distance_std_m + SLACK_M
    # the data's choice of order sees the same evidence (the likelihood-ratio statistic, chi-squared(1))
    tests = [calibrate_prepared(p).order_test for p in (stepped, every)]
    assert abs(tests[0]["statistic"] - tests[1]["statistic"]) < 1.0, tests
    second = [calibrate_prepared(p, "nlopt", order=2) for p in (stepped, every)]
    assert abs(second[0].coefficient2 - second[1].coefficient2) < 0.5 * second[1].coefficient2_std
    assert second[0].coefficient2_std == pytest.approx(second[1].coefficient2_std, rel=0.1)


@pytest.mark.slow
def test_the_posterior_of_a_stepped_record_is_the_every_half_cycle_one():
    """emcee on the joint model (the synthetic clock's end-face frequency a nuisance parameter, per half
    cycle): the same posterior within its own sampling noise."""
    capture = build(FAR, rng=3)
    runs = [calibrate_prepared(calib.prepare(capture, clock="synthetic", step=s), "emcee", order=1)
            for s in (None, 1)]
    assert all(r.success for r in runs)
    assert abs(runs[0].coefficient - runs[1].coefficient) < 0.5 * runs[1].coefficient_std
    assert runs[0].coefficient_std == pytest.approx(runs[1].coefficient_std, rel=0.25)


def test_a_calibration_measures_a_record_of_another_step():
    """A coefficient found at step 1, stored, measures a capture of the same instrument at step 4: right
    within its std, and equal to measuring it at step 1."""
    first = build(FAR, rng=4)
    calibration = calib.Calibration.from_result(calib.calibrate(first, step=1), first)
    capture = build(FAR, rng=5)
    measured = calibration.apply(capture)
    assert measured.success
    assert abs(measured.distance_m - FAR.distance_m) < 3 * measured.distance_std_m + SLACK_M
    every = calibration.apply(capture, prepared=calib.prepare(capture, clock=calibration.clock, step=1))
    assert abs(measured.distance_m - every.distance_m) < 0.5 * every.distance_std_m


@pytest.mark.slow
def test_stepped_records_are_honest_over_seeds():
    """Ten noise seeds at 10 dB, each at step 4 (one coefficient): every result converged, the pulls of k
    and of the distance of unit size (RMS within 0.6-1.5), and each within 0.3 of the same capture's pull
    at every half cycle."""
    inst = FAR.with_(target_snr_db=10.0)
    assert calib.prepare(build(inst, rng=10)).resampled.step == 4
    pulls = {None: ([], []), 1: ([], [])}
    for seed in range(10, 20):
        capture = build(inst, rng=seed)
        for step, (pulls_k, pulls_d) in pulls.items():
            r = calib.calibrate(capture, order=1, step=step)
            assert r.success, r.message
            pulls_k.append((r.coefficient - inst.coefficient) / r.coefficient_std)
            pulls_d.append((r.distance_m - inst.distance_m) / math.hypot(r.distance_std_m, SLACK_M))
    for stepped, every in zip(pulls[None], pulls[1]):
        assert 0.6 < float(np.sqrt(np.mean(np.square(stepped)))) < 1.5, stepped
        assert np.max(np.abs(np.subtract(stepped, every))) < 0.3, (stepped, every)


def test_a_peak_beyond_the_steps_room_sends_the_record_back_to_every_half_cycle(monkeypatch):
    """Were the raw periodogram to miss a beat (too weak for it, strong in the long record), its alias
    would stand above the band the step was chosen for: prepare resamples at every half cycle. Forced here
    by a step of 16 on a record whose beats reach 0.165 cycles per half cycle."""
    capture = calib.simulate(small_table1(), rng=1)
    every = calib.prepare(capture, step=1)
    monkeypatch.setattr(calib.pipeline.reference, "measurement_step", lambda *args: 16)
    assert calib.pipeline.reference.resample_measurement(capture).step == 16
    guarded = calib.prepare(capture)
    assert guarded.resampled.step == 1
    a, b = calibrate_prepared(guarded), calibrate_prepared(every)
    assert a.coefficient == b.coefficient and a.distance_m == b.distance_m
    forced = calib.prepare(capture, step=16)      # asked for: no second look (and its peaks show why not)
    assert forced.resampled.step == 16 and aliased(forced)


def test_a_step_that_is_not_a_whole_number_is_refused():
    capture = build(FAR, rng=1)
    for bad in (0, 2.5, -1):
        with pytest.raises(calib.InputError, match="whole number of half cycles"):
            calib.prepare(capture, step=bad)
