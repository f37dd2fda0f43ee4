"""Records of several sweeps: found from the reference, calibrated each, one coefficient over all.

Captures from the simulator's triangle and sawtooth, and a triangle built here with plain numpy (a cosine
turn the simulator does not make, real fibre's beta3, a target that moves between sweeps).
"""

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest

import calib
from calib.calibration.joint import FrameMap
from calib.core.physics import C_M_PER_S, coefficient, coefficient2
from calib.sim.simulate import _propagation
from calib.calibration.records import calibrate_sweeps
from calib.pipeline.sweeps import find_sweeps, sweep_capture
from tests.conftest import small_table1


def multi_sweep_scene(shape, count=3, **noise):
    scene = small_table1()
    scene = scene.replace(sweep=dataclasses.replace(scene.sweep, shape=shape, count=count))
    return scene.with_overrides(measurement_snr_db=noise.get("measurement", 20.0),
                                reference_snr_db=noise.get("reference", 40.0))


@pytest.fixture(scope="module", params=["triangle", "sawtooth"])
def simulated(request):
    scene = multi_sweep_scene(request.param)
    return scene, calib.simulate(scene, rng=7)


# -- plain numpy: a triangle with a cosine turn ----------------------------------------------------

TAU_REF = 3.3356409519815204e-07
VG = 2.0437e8
BETA2 = 23e-27
BETA3_SMF = 1.2e-40       # SMF-28 at 1550 nm: S = 0.09 ps/nm^2/km


def numpy_triangle(count=2, *, fs=1e6, duration=2.0, turn=0.03, mu=7e11, beta3=BETA3_SMF, fiber_m=10.0,
                   air_m=(6.5,), snr_db=20.0, seed=0, start=0.0, delay_beta2=BETA2, velocity=0.0,
                   reference_noise=0.01):
    """Both channels of a triangle record from the formulas of the model: ``Phi = x D(dw)`` on each path, the
    speed through each turn ``mu cos(pi u / turn)``; ``air_m`` per sweep (a target that moves);
    ``delay_beta2``: delay fibre 2's (another batch than the reference's); ``velocity`` (m/s): the target
    moving all along, the carrier term ``omega0 2 v t / c`` included (1550 nm)."""
    rng = np.random.default_rng(seed)
    period = duration + turn
    n = int(round((count * duration + (count - 1) * turn) * fs))
    t = start + np.arange(n) / fs
    index = np.minimum(t // period, count - 1)
    u = t - index * period
    top = mu * duration
    odd = index % 2 == 1
    sweeping = np.where(odd, top - mu * np.minimum(u, duration), mu * np.minimum(u, duration))
    v = u - duration
    turning = np.where(odd, -1.0, 1.0) * mu * turn / np.pi * np.sin(np.pi * v / turn) + np.where(odd, 0.0, top)
    dw = 2 * np.pi * np.where(u > duration, turning, sweeping)
    prop = dw / VG + BETA2 * dw**2 / 2 + beta3 * dw**3 / 6
    delay = dw / VG + delay_beta2 * dw**2 / 2 + beta3 * dw**3 / 6         # delay fibre 2 (measurement paths)
    x_ref, x_fib = TAU_REF * VG, 2 * VG * fiber_m / C_M_PER_S
    air = np.asarray(air_m, dtype=float)[np.minimum(index.astype(int), len(air_m) - 1)]
    moved = velocity * (t - t.mean())
    air = air + moved
    carrier = 2 * np.pi * C_M_PER_S / 1550e-9 * 2 * moved / C_M_PER_S
    sigma = 0.0 if snr_db is None else 0.6 / math.sqrt(2 * 10 ** (snr_db / 10))
    reference = np.cos(x_ref * prop) + reference_noise * rng.standard_normal(n)
    measurement = (0.3 * np.cos(2 * VG * 0.4 / C_M_PER_S * delay) + np.cos(x_fib * delay)
                   + 0.6 * np.cos(x_fib * delay + 2 * air / C_M_PER_S * dw + carrier) + sigma * rng.standard_normal(n))
    return calib.Capture(reference=reference, measurement=measurement, fs=fs, reference_delay_s=TAU_REF)


def numpy_sawtooth(count=3, *, fs=1e6, duration=2.0, gap=0.05, mu=7e11, fiber_m=10.0, air_m=6.5, snr_db=20.0,
                   seed=0, velocity=0.0):
    """A sawtooth from the formulas of the model, as :func:`numpy_triangle` builds a triangle: ``count`` sweeps
    up at ``mu``, the light off for ``gap`` seconds between them (both channels dark but for their noise), no
    beta3; the target moving at ``velocity`` all along (the carrier term included, 1550 nm), at ``air_m`` at
    the record's middle."""
    rng = np.random.default_rng(seed)
    period = duration + gap
    n = int(round((count * period - gap) * fs))
    t = np.arange(n) / fs
    u = t - (t // period) * period
    lit = u <= duration
    dw = 2 * np.pi * mu * np.minimum(u, duration)
    prop = dw / VG + BETA2 * dw**2 / 2
    x_ref, x_fib = TAU_REF * VG, 2 * VG * fiber_m / C_M_PER_S
    moved = velocity * (t - t.mean())
    carrier = 2 * np.pi * C_M_PER_S / 1550e-9 * 2 * moved / C_M_PER_S
    sigma = 0.6 / math.sqrt(2 * 10 ** (snr_db / 10))
    reference = np.where(lit, np.cos(x_ref * prop), 0.0) + 0.01 * rng.standard_normal(n)
    measurement = np.where(lit, 0.3 * np.cos(2 * VG * 0.4 / C_M_PER_S * prop) + np.cos(x_fib * prop)
                           + 0.6 * np.cos(x_fib * prop + 2 * (air_m + moved) / C_M_PER_S * dw + carrier), 0.0)
    measurement = measurement + sigma * rng.standard_normal(n)
    return calib.Capture(reference=reference, measurement=measurement, fs=fs, reference_delay_s=TAU_REF)


# -- the simulator's shapes -------------------------------------------------------------------------


def test_triangle_frequency_is_continuous_and_mirrored():
    sweep = multi_sweep_scene("triangle").sweep
    t = np.linspace(0, sweep.record_s, 400_001)
    offset = sweep.offset_hz(t)
    step = np.abs(np.diff(offset)).max()
    assert step < 1.01 * np.abs(sweep.speed(t)).max() * (t[1] - t[0])         # no jump anywhere
    numeric = np.gradient(offset, t)
    assert np.abs(numeric - sweep.speed(t))[1:-1].max() < 1e-3 * np.abs(sweep.speed(t)).max()
    one = sweep.duration_s + sweep.pause_s
    mirror = np.linspace(0, sweep.duration_s, 101)
    assert np.allclose(sweep.offset_hz(one + mirror), sweep.offset_hz(sweep.duration_s - mirror), rtol=1e-12, atol=1.0)


def test_sweep_truths_follow_the_group_delay_at_their_start():
    scene = multi_sweep_scene("triangle", count=2)
    ref = scene.reference
    down = scene.sweep_truths()[1]
    dw = 2 * np.pi * scene.sweep.bandwidth_hz
    assert down["tau_start_s"] == pytest.approx(ref.tau_ref_s + ref.opd_m * ref.beta2_s2_per_m * dw, rel=1e-15)
    # without beta3, k ~ beta2 x_ref / tau**2: the down-sweep's is -k (tau_ref / tau_start)**2
    assert down["coefficient"] == pytest.approx(-scene.coefficient * (ref.tau_ref_s / down["tau_start_s"]) ** 2,
                                                rel=1e-12)


def test_the_frame_map_is_the_cubic_phase_expanded_about_the_sweep_start():
    k, k2 = 2.2e-11, -3.6e-19
    big_n = 9.2e5

    def phase(n):
        return n * (1 - k * n + k2 * n * n)          # / (pi r)

    m = np.linspace(0, 9e5, 7)
    for direction in (1, -1):
        fm = FrameMap(direction, big_n)
        own_k, own_k2 = fm.own(k, k2)
        q = fm.q(k, k2)
        carried = direction * (phase(big_n + direction * m) - phase(big_n))
        assert np.allclose(carried, q * m * (1 - own_k * m + own_k2 * m * m), rtol=1e-12, atol=1e-6)
        assert np.allclose(fm.shared(own_k, own_k2, 2), (k, k2), rtol=1e-12, atol=0)
    tied = FrameMap(-1, big_n)
    assert tied.shared(*tied.own(k, 2 * k * k), 1)[0] == pytest.approx(k, rel=1e-13)


def test_sweeps_are_found_where_the_simulator_put_them(simulated):
    scene, capture = simulated
    layout = find_sweeps(capture)
    truths = scene.sweep_truths()
    assert len(layout) == 3 and layout.shape == scene.sweep.shape
    expected = [1, -1, 1] if scene.sweep.shape == "triangle" else [1, 1, 1]
    assert [s.direction for s in layout.spans] == expected
    for span, truth in zip(layout.spans, truths):
        assert abs(span.start / capture.fs - truth["start_s"]) < 0.01 * scene.sweep.duration_s
        dw = 2 * np.pi * scene.sweep.offset_hz(np.array([span.start / capture.fs]))
        half_cycles = scene.reference.opd_m * _propagation(scene.reference, dw)[0][0] / np.pi
        assert span.frame_start == pytest.approx(half_cycles, abs=2.0)      # 2 half cycles: ~1.5 nm at 16.5 m


def test_joint_calibration_of_the_sweeps(simulated):
    scene, capture = simulated
    result = calibrate_sweeps(capture)
    truth = scene.truth()
    air = truth["target_air_ranges_m"][0]
    assert result.status is calib.Status.CONVERGED, result.message
    assert len(result.sweeps) == 3
    assert abs(result.coefficient / truth["coefficient"] - 1) < 0.01
    assert abs(result.coefficient - truth["coefficient"]) < 3 * result.coefficient_std
    assert abs(result.distance_m - air) < 3 * result.distance_std_m
    for record, sweep in zip(result.sweeps, scene.sweep_truths()):
        assert abs(record["distance_m"] - air) < 3 * record["distance_std_m"]
        assert abs(record["coefficient"] - sweep["coefficient"]) < 3 * result.coefficient_std
    # each sweep alone (its own frame, tau_ref taken at its own start) would put a reversed sweep's
    # distance 4e-5 of it off: the frame map is what makes them agree
    if scene.sweep.shape == "triangle":
        reversed_alone = result.sweeps[1]
        assert abs(reversed_alone["single_distance_m"] - air) > 100 * reversed_alone["single_distance_std_m"]
    json.dumps(result.to_dict(), allow_nan=False)


def test_one_sweep_record_is_a_single_calibration(small_capture):
    direct = calib.calibrate(small_capture)
    found = calib.calibrate_record(small_capture)
    assert isinstance(found, calib.CalibrationResult)
    assert found.coefficient == direct.coefficient and found.distance_m == direct.distance_m


# -- captures the simulator did not write ---------------------------------------------------------


@pytest.fixture(scope="module")
def numpy_record():
    return numpy_triangle(count=2)


def test_numpy_triangle_with_real_beta3(numpy_record):
    """A cosine turn and SMF-28's beta3: up and down sweeps differ by ~4 % in k; the joint fit (two
    coefficients on a triangle) recovers the first sweep's k, k2 and the distance."""
    result = calibrate_sweeps(numpy_record)
    k = coefficient(BETA2, VG, TAU_REF)
    k2 = coefficient2(BETA2, BETA3_SMF, VG, TAU_REF)
    assert result.status is calib.Status.CONVERGED, result.message
    assert [s["direction"] for s in result.sweeps] == ["same", "reversed"]
    assert result.joint.order == 2
    assert abs(result.coefficient - k) < 3 * result.coefficient_std and abs(result.coefficient / k - 1) < 0.01
    assert abs(result.joint.coefficient2 - k2) < 3 * result.joint.coefficient2_std
    assert abs(result.distance_m - 6.5) < 3 * result.distance_std_m
    for record in result.sweeps:
        assert abs(record["distance_m"] - 6.5) < 3 * record["distance_std_m"]


def test_a_target_that_jumps_between_sweeps_is_flagged():
    """Three sweeps of a triangle, the target 2 um further in the third: no steady velocity explains it (the
    motion model leaves one degree of freedom), so the sweeps disagree. (With two sweeps a jump is a velocity.)"""
    record = numpy_triangle(count=3, air_m=(6.5, 6.5, 6.5 + 2e-6), seed=1)
    result = calibrate_sweeps(record)
    assert result.status is calib.Status.SWEEPS
    assert "disagree" in result.message and "6.50000" in result.message


@pytest.mark.parametrize("velocity", [0.0, 1e-6, 1e-5], ids=["at rest", "1 um/s", "10 um/s"])
def test_a_triangle_measures_the_targets_velocity(velocity):
    """Up and down sweeps of a target moving at ``v`` (plain numpy, the carrier term included): each sweep's
    distance is its range at its start plus the Doppler shift's ``+/- v nu / mu`` (~276 s here: 1 um/s is
    0.28 mm of apparent range), and the chirp the range's change puts on each sweep moves its own ``k`` by
    ``-v / (2 mu tau_ref R)``. With the wavelength (the first sweep's start) the joint fit gives the distance
    at the sweeps' mean instant and ``v``: within 3 sigma + 50 nm and 3 sigma; the chirp's own velocity
    agrees within 3 sigma; without it, the Doppler shift in Hz (``2 v nu / c`` within the 0.7 % the sweeps'
    span moves ``nu``)."""
    record = numpy_triangle(count=2, velocity=velocity, seed=1)
    result = calibrate_sweeps(record, wavelength_m=1550e-9)
    assert result.success, result.message
    motion = result.motion
    middle = (record.n_samples - 1) / record.fs / 2              # numpy_triangle's range is 6.5 m there
    truth = 6.5 + velocity * (motion["distance_time_s"] - middle)
    assert abs(result.distance_m - truth) < 3 * result.distance_std_m + 50e-9, (result.distance_m - truth)
    assert abs(motion["velocity_m_per_s"] - velocity) < 3 * motion["velocity_std_m_per_s"], motion
    assert abs(motion["chirp_doppler_z"]) < 3, motion
    assert result.to_dict()["velocity_m_per_s"] == motion["velocity_m_per_s"]
    plain = calibrate_sweeps(record)
    doppler = 2 * velocity / 1550e-9        # at the first sweep's start; the sweeps span 0.7 % of nu more
    assert abs(plain.motion["doppler_hz"] - doppler) < 3 * plain.motion["doppler_std_hz"] + 0.01 * abs(doppler)
    assert "velocity_m_per_s" not in plain.motion and "--wavelength" in plain.motion["note"]


MOVING_SEED = 3


@pytest.fixture(scope="module")
def at_rest():
    """One up-sweep of the target at rest (plain numpy, no beta3), calibrated with one coefficient: the
    coefficient the moving target's sweeps of the same noise must come back to."""
    return calib.calibrate(numpy_triangle(1, beta3=0.0, seed=MOVING_SEED), order=1)


@pytest.mark.parametrize("velocity", [1e-6, 1e-5], ids=["1 um/s", "10 um/s"])
def test_a_single_sweep_of_a_moving_target_with_its_velocity_given(at_rest, velocity):
    """One sweep cannot tell a velocity from the distance: the Doppler term moves the distance by ``nu0 / mu``
    times ``v`` (276 s here) and the range's change during the sweep chirps it as ``k`` does, by
    ``-v / (2 mu tau_ref R)``: at 1 um/s 1.5 % of ``k``, hundreds of its sigmas, which no test of the capture
    can see (the physics hides it: the result says how far each moves per m/s). Given the velocity
    (``--target-velocity``, its std), the distance is the range at the sweep's start within 3 sigma + 50 nm, the
    coefficient the one at rest within 3 sigma, and the std a budget row of ``c = -nu0 / mu``."""
    capture = numpy_triangle(1, beta3=0.0, seed=MOVING_SEED, velocity=velocity)
    plain = calib.calibrate(capture, order=1, wavelength_m=1550e-9)
    assert plain.success
    shift = plain.coefficient - at_rest.coefficient
    assert abs(shift) > 50 * at_rest.coefficient_std                      # the hidden error, as large as said
    assert plain.motion["chirp_per_velocity"] * velocity == pytest.approx(shift, rel=0.05)
    nu_over_mu = C_M_PER_S / 1550e-9 / 7e11
    assert plain.motion["sensitivity_s"] == pytest.approx(nu_over_mu, rel=0.01)
    std = 1e-10
    given = calib.calibrate(capture, order=1, wavelength_m=1550e-9, target_velocity_m_per_s=velocity,
                            target_velocity_std_m_per_s=std)
    assert given.success, given.message
    middle = (capture.n_samples - 1) / capture.fs / 2
    truth = 6.5 + velocity * (given.motion["distance_time_s"] - middle)
    assert abs(given.distance_m - truth) < 3 * given.distance_std_m + 50e-9, (given.distance_m - truth)
    assert abs(given.coefficient - at_rest.coefficient) < 3 * given.coefficient_std
    assert given.coefficient_std ** 2 == pytest.approx(given.coefficient_std_stat ** 2
                                                       + given.coefficient_std_sys ** 2, rel=1e-12)
    rows = {r["name"]: r for r in given.uncertainty_budget["contributions"]}
    row = rows["target velocity (--target-velocity-std)"]
    assert row["standard_uncertainty"] == std and row["sensitivity"] == pytest.approx(-nu_over_mu, rel=0.01)
    assert given.uncertainty_budget["combined_m"] == pytest.approx(given.distance_std_m, rel=1e-12)
    assert "target velocity" in given.summary()
    # a velocity's std is part of what a stored calibration's coefficient carries into every measurement
    loose = calib.calibrate(capture, order=1, wavelength_m=1550e-9, target_velocity_m_per_s=velocity,
                            target_velocity_std_m_per_s=1e-7)
    carried = abs(loose.motion["chirp_per_velocity"]) * 1e-7
    assert carried <= loose.coefficient_std_stat <= math.hypot(carried, 1.01 * at_rest.coefficient_std)
    assert carried > 3 * at_rest.coefficient_std
    stored = calib.Calibration.from_result(loose, capture)
    assert math.sqrt(stored.coefficient_covariance_matrix()[0, 0]) >= carried


def test_a_target_velocity_needs_the_wavelength_from_an_option_or_the_capture():
    """``--target-velocity`` without a wavelength is refused before any work; the capture's own
    ``wavelength_m`` serves as ``--wavelength`` does; the two disagreeing are refused."""
    capture = numpy_triangle(1, beta3=0.0, seed=MOVING_SEED, velocity=1e-6)
    with pytest.raises(calib.InputError, match="need the laser's wavelength"):
        calib.calibrate(capture, order=1, target_velocity_std_m_per_s=1e-9)
    with pytest.raises(calib.InputError, match="--target-velocity-std must be a finite number >= 0"):
        calib.calibrate(capture, order=1, target_velocity_std_m_per_s=-1.0)
    with pytest.raises(calib.InputError, match="--target-velocity takes a number in m/s, not True"):
        calib.calibrate(capture, order=1, wavelength_m=1550e-9, target_velocity_m_per_s=True)
    own = dataclasses.replace(capture, wavelength_m=1550e-9)
    options = dict(order=1, target_velocity_m_per_s=1e-6, target_velocity_std_m_per_s=1e-10)
    assert calib.calibrate(own, **options).distance_m == calib.calibrate(capture, wavelength_m=1550e-9,
                                                                         **options).distance_m
    with pytest.raises(calib.InputError, match="the capture gives wavelength_m"):
        calib.calibrate(own, wavelength_m=1310e-9, **options)


def test_a_triangle_takes_a_velocity_given_as_a_prior():
    """A triangle measures ``v`` itself (1e-11 m/s here); a velocity given joins it as a Gaussian measurement
    (the Kalman update of the fit's distance and ``v``), and one that the sweeps refute (at rest, given for
    10 um/s) is the status ``sweeps``, with both values in the message, not a distance pulled off."""
    record = numpy_triangle(2, velocity=1e-5, seed=1)
    middle = (record.n_samples - 1) / record.fs / 2
    given = calibrate_sweeps(record, wavelength_m=1550e-9, target_velocity_m_per_s=1e-5,
                             target_velocity_std_m_per_s=1e-12)
    assert given.success, given.message
    motion = given.motion
    assert motion["velocity_std_m_per_s"] < 1e-12 < motion["velocity_fit_std_m_per_s"]
    truth = 6.5 + 1e-5 * (motion["distance_time_s"] - middle)
    assert abs(given.distance_m - truth) < 3 * given.distance_std_m + 50e-9
    wrong = calibrate_sweeps(record, wavelength_m=1550e-9, target_velocity_std_m_per_s=1e-9)
    assert wrong.status is calib.Status.SWEEPS and "does not move as given" in wrong.message


def test_a_sawtooth_of_a_moving_target_is_refused_unless_its_velocity_is_given():
    """Sweeps that all run one way at 1 um/s: their distances move 2 um a sweep, which a target at rest cannot
    explain (status ``sweeps``, never a silent mean). With the velocity given, the between-sweep change and the
    prior give the distance at the sweeps' mean instant within 3 sigma + 50 nm, and the shared coefficient the
    one at rest within 3 sigma (the chirp taken out)."""
    moving = numpy_sawtooth(3, velocity=1e-6, seed=1)
    plain = calibrate_sweeps(moving, wavelength_m=1550e-9)
    assert plain.status is calib.Status.SWEEPS and "disagree" in plain.message
    given = calibrate_sweeps(moving, wavelength_m=1550e-9, target_velocity_m_per_s=1e-6,
                             target_velocity_std_m_per_s=1e-9)
    assert given.success, given.message
    middle = (moving.n_samples - 1) / moving.fs / 2
    truth = 6.5 + 1e-6 * (given.motion["distance_time_s"] - middle)
    assert abs(given.distance_m - truth) < 3 * given.distance_std_m + 50e-9
    one = calibrate_sweeps(moving, wavelength_m=1550e-9, sweep_index=1, target_velocity_m_per_s=1e-6,
                           target_velocity_std_m_per_s=1e-9)       # one sweep of the record: the velocity given
    assert one.success, one.message
    truth_one = 6.5 + 1e-6 * (one.motion["distance_time_s"] - middle)
    assert abs(one.distance_m - truth_one) < 3 * one.distance_std_m + 50e-9, (one.distance_m - truth_one)
    assert one.uncertainty_budget["combined_m"] == pytest.approx(one.distance_std_m, rel=1e-9)
    rest = calibrate_sweeps(numpy_sawtooth(3, seed=1), wavelength_m=1550e-9)
    assert rest.success and rest.motion["separable"] is False
    assert abs(given.coefficient - rest.coefficient) < 3 * given.coefficient_std


def test_a_triangle_at_a_mm_per_s_is_flagged_not_silent():
    """At 1 mm/s the chirp is 13 times the fibre's k: each sweep's own compensated peak lies ~42 bins from its
    band's centre, beyond the default search band (24 bins), which a triangle's sweeps widen (their own fits
    converge there now, where they ended on their bounds before). The joint fit's first-order chirp model
    leaves the sweeps' k2 apart at that speed (not modelled): the status says so, no distance is a success."""
    record = numpy_triangle(2, velocity=1e-3, beta3=0.0, seed=2)
    result = calibrate_sweeps(record, wavelength_m=1550e-9)
    assert not result.success and result.status is calib.Status.SWEEPS, result.message
    assert all(s["single_status"] == "converged" for s in result.sweeps), result.sweeps


@pytest.mark.parametrize("case", ["triangle", "triangle, velocity given", "sawtooth", "sawtooth, velocity given"])
def test_a_records_budget_is_its_stated_std(case):
    """A record's GUM budget: each cause of the sweeps' covariance through the combined distance's weights,
    the velocity given through the prior's gain, ``tau_ref`` through ``d / tau_ref``; its combined std is the
    record's ``distance_std_m`` (the same number, rel 1e-9), in the JSON and the summary."""
    velocity = 1e-6
    record = numpy_triangle(2, velocity=velocity, seed=1) if case.startswith("triangle") \
        else numpy_sawtooth(3, velocity=velocity, seed=1)
    options = dict(target_velocity_m_per_s=velocity, target_velocity_std_m_per_s=1e-9) if "given" in case else {}
    result = calibrate_sweeps(record, wavelength_m=1550e-9, reference_delay_std_s=3e-13, **options)
    budget = result.uncertainty_budget
    assert budget["combined_m"] == pytest.approx(result.distance_std_m, rel=1e-9)
    names = {row["name"]: row for row in budget["contributions"]}
    assert names["reference delay tau_ref (--reference-delay-std)"]["u_m"] == pytest.approx(
        3e-13 / 3.3356409519815204e-07 * abs(result.distance_m), rel=1e-9)
    assert ("target velocity (--target-velocity-std)" in names) == ("given" in case)
    assert result.to_dict()["uncertainty_budget"]["combined_m"] == budget["combined_m"]
    assert "uncertainty budget (GUM)" in result.summary()


def test_a_measurement_of_a_moving_target_with_a_stored_calibration(at_rest):
    """``Calibration.apply`` (``calib measure``): the distance's GUM budget (its combined std the distance's),
    and a velocity given taken out of the distance as a calibration's is (the coefficient the stored one)."""
    capture = numpy_triangle(1, beta3=0.0, seed=MOVING_SEED + 1, velocity=1e-6)
    stored = calib.Calibration.from_result(at_rest, numpy_triangle(1, beta3=0.0, seed=MOVING_SEED))
    plain = stored.apply(capture)
    assert plain.uncertainty_budget["combined_m"] == pytest.approx(plain.distance_std_m, rel=1e-12)
    assert plain.distance_std_m ** 2 == pytest.approx(plain.distance_std_stat_m ** 2 + plain.distance_std_sys_m ** 2,
                                                      rel=1e-9)
    measured = stored.apply(capture, wavelength_m=1550e-9, target_velocity_m_per_s=1e-6,
                            target_velocity_std_m_per_s=1e-10)
    middle = (capture.n_samples - 1) / capture.fs / 2
    truth = 6.5 + 1e-6 * (measured.motion["distance_time_s"] - middle)
    assert abs(measured.distance_m - truth) < 3 * measured.distance_std_m + 50e-9, measured.distance_m - truth
    assert abs(plain.distance_m - truth) > 1e3 * plain.distance_std_m        # 276 um of Doppler term
    assert measured.coefficient == stored.coefficient
    assert measured.uncertainty_budget["combined_m"] == pytest.approx(measured.distance_std_m, rel=1e-12)


def test_a_sawtooth_says_a_velocity_is_not_separable(simulated):
    """Sweeps that all run one way: the record says a target's velocity cannot be told from its distance, and
    how far it would move it (``nu / mu`` seconds with the wavelength; per Hz of Doppler shift without)."""
    scene, capture = simulated
    if scene.sweep.shape != "sawtooth":
        pytest.skip("a triangle separates it")
    result = calibrate_sweeps(capture, wavelength_m=1550e-9)
    assert result.motion["separable"] is False and result.motion["sensitivity_s"] > 100
    assert "cannot be told" in result.summary()


def test_a_delay_fibre_of_another_batch():
    """Delay fibre 2 with beta2 1 % off the reference's: the end-face clock's coefficient is then the delay
    fibre's, and a reversed sweep's start delay from it alone is off (+2.6 um at 6.5 m, 55 sigma, before the
    end face's own frequencies corrected it): every sweep's distance within 3 sigma."""
    result = calibrate_sweeps(numpy_triangle(count=2, delay_beta2=1.01 * BETA2, seed=3))
    assert result.status is calib.Status.CONVERGED and result.clock == "end-face", result.message
    assert abs(result.coefficient / coefficient(1.01 * BETA2, VG, TAU_REF) - 1) < 0.01     # the delay fibre's k
    for record in result.sweeps:
        assert abs(record["distance_m"] - 6.5) < 3 * record["distance_std_m"]


def test_partial_sweeps_at_the_ends(numpy_record):
    fs = numpy_record.fs
    late = dataclasses.replace(numpy_record, reference=numpy_record.reference[int(0.5 * fs):],
                               measurement=numpy_record.measurement[int(0.5 * fs):])
    with pytest.raises(calib.InputError, match="starts inside a sweep"):
        find_sweeps(late)
    three = numpy_triangle(count=3, seed=2)
    cut = int((2 * 2.03 + 0.8) * fs)
    short = dataclasses.replace(three, reference=three.reference[:cut], measurement=three.measurement[:cut])
    layout = find_sweeps(short)
    assert len(layout) == 2 and "partial" in layout.dropped


def test_a_dropout_inside_one_sweep_is_not_taken_for_two(small_capture):
    """The reference dark for 3 % of the record while the measurement stays lit: a fade of the reference, one
    sweep, bridged (it was refused as a dropout); both channels dark there (the light off): not sweeps of one
    laser, refused."""
    n = small_capture.reference.size
    dark = slice(int(0.3 * n), int(0.33 * n))
    reference = small_capture.reference.copy()
    reference[dark] = 0.0
    faded = dataclasses.replace(small_capture, reference=reference)
    layout = find_sweeps(faded)
    assert layout.shape == "single" and len(layout.spans[0].clock.bridges) == 1
    result = calib.calibrate(faded)
    truth = small_capture.metadata["truth"]["target_air_ranges_m"][0]
    assert result.success and abs(result.distance_m - truth) < 3 * result.distance_std_m + 50e-9
    measurement = small_capture.measurement.copy()
    measurement[dark] = 0.0
    off = dataclasses.replace(faded, measurement=measurement)
    with pytest.raises(calib.InputError, match="drops out"):
        find_sweeps(off)


def test_selecting_sweeps(numpy_record):
    layout = find_sweeps(numpy_record)
    with pytest.raises(calib.InputError, match="--sweep-index 5"):
        calib.pipeline.sweeps.select(layout, sweep_index=5)
    one = calibrate_sweeps(numpy_record, sweep_index=1, layout=layout)
    assert len(one.sweeps) == 1 and one.sweeps[0]["direction"] == "reversed"
    assert abs(one.distance_m - 6.5) < 3 * one.distance_std_m
    piece = sweep_capture(numpy_record, layout.spans[1])
    assert piece.n_samples == layout.spans[1].stop - layout.spans[1].start


def test_cli_on_a_triangle_record(tmp_path, numpy_record):
    """Calibrate a triangle record, save its calibration (the first sweep's frame), measure a capture of one
    up-sweep of the same instrument with it."""
    path, saved, single = tmp_path / "triangle.npz", tmp_path / "cal.json", tmp_path / "one.npz"
    calib.save_capture(numpy_record, path)
    calib.save_capture(numpy_triangle(count=1, seed=5), single)
    proc = subprocess.run([sys.executable, "-m", "calib", "calibrate", str(path), "--json", "--save", str(saved)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    record = json.loads(proc.stdout)
    assert record["sweep_count"] == 2 and record["shape"] == "triangle" and record["status"] == "converged"
    stored = calib.Calibration.load(saved)
    assert stored.coefficient == record["coefficient"] and stored.order == 2
    proc = subprocess.run([sys.executable, "-m", "calib", "measure", str(single), "--calibration", str(saved),
                           "--json"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    measured = json.loads(proc.stdout.splitlines()[0])
    assert abs(measured["distance_m"] - 6.5) < 3 * measured["distance_std_m"]
    proc = subprocess.run([sys.executable, "-m", "calib", "calibrate", str(path), "--sweeps", "1"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2 and "drops out" in proc.stderr and "--sweeps auto" in proc.stderr
    assert "a turn of the sweep, not a fade" in proc.stderr         # not bridged as a fade would be


@pytest.mark.parametrize("before, after", [(900, 200), (200, 900), (500, 500)])
def test_the_turning_point_is_where_the_reference_is_even(before, after):
    """A turn ``cos(phi0 - a (t - t0)**2)`` in noise, its weak stretch placed unevenly about ``t0``."""
    from calib.pipeline.sweeps import _turning_point

    rng = np.random.default_rng(before)
    t0 = 20_000.3
    t = np.arange(40_000.0)
    x = np.cos(1.234 - 1.7e-4 * (t - t0) ** 2) + 0.01 * rng.standard_normal(t.size)
    found = _turning_point(x, int(t0) - before, int(t0) + after)
    assert abs(found - t0) <= 0.5


def test_bad_sweep_options_are_refused_before_reading():
    with pytest.raises(calib.InputError, match="sweep.shape"):
        dataclasses.replace(small_table1().sweep, shape="zigzag")
    with pytest.raises(calib.InputError, match="count = 1"):
        dataclasses.replace(small_table1().sweep, count=3)
    proc = subprocess.run([sys.executable, "-m", "calib", "calibrate", "no-such-file.npz", "--sweeps", "foo"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2 and "number of sweeps" in proc.stderr and "no-such-file" not in proc.stderr


def test_one_sweep_of_a_record_with_another_batch_of_delay_fibre():
    """--sweep-index of a later sweep on the end-face clock: its start delay is corrected against the record's
    first sweep, which it is not (a 44-sigma error before)."""
    record = numpy_triangle(count=2, delay_beta2=1.01 * BETA2, seed=3)
    one = calibrate_sweeps(record, sweep_index=1)
    assert one.status is calib.Status.CONVERGED and one.clock == "end-face", one.message
    assert abs(one.distance_m - 6.5) < 3 * one.distance_std_m


def _dark_lead_in(capture, seconds):
    """``seconds`` of detector noise before the record: a DAQ that starts before the light does."""
    rng = np.random.default_rng(11)
    n = int(seconds * capture.fs)
    dark = lambda x: np.concatenate([0.01 * rng.standard_normal(n), x])        # noqa: E731
    return dataclasses.replace(capture, reference=dark(capture.reference), measurement=dark(capture.measurement))


def test_a_record_that_starts_dark(small_capture):
    """The half cycles before the first present beat are counted from where the light comes on, not over the
    noise before it (which made up 56 000 of them: +16 um)."""
    record = calibrate_sweeps(_dark_lead_in(numpy_triangle(count=2), 0.12))
    assert record.status is calib.Status.CONVERGED, record.message
    for sweep in record.sweeps:
        assert abs(sweep["distance_m"] - 6.5) < 3 * sweep["distance_std_m"]
    single = calib.calibrate(_dark_lead_in(small_capture, 0.06))
    truth = small_capture.metadata["truth"]["target_air_ranges_m"][0]
    assert single.success and abs(single.distance_m - truth) < 3 * single.distance_std_m


def test_the_light_onset_lies_within_its_stated_bound():
    """1500 onsets of a beat built here (a cosine switched on at a random fractional sample, detector noise
    before it) at random beat frequencies up to Nyquist, phases and averaging windows: every one found within
    the bound :func:`onset_std_samples` states (its std times sqrt 3; the largest 0.57 of it), and the bound no
    more than 50 times the median error (20 times: wide, on a fraction of a nanometre). Half a window was the bound first: near Nyquist, and on slow
    beats, the sampled beat ripples longer than a window, and onsets lay 5 bounds off."""
    from calib.pipeline.reference import light_onset, onset_std_samples

    rng = np.random.default_rng(5)
    t = np.arange(10_000)
    ratios = []
    for spacing in (4.0, 6.0, 8.0, 16.0, 64.0):
        for _ in range(300):
            f, on, phase = rng.uniform(0.002, 0.498), rng.uniform(3000, 5000), rng.uniform(0, 2 * np.pi)
            x = np.where(t >= on, np.cos(2 * np.pi * f * (t - on) + phase), 0.0) + 0.01 * rng.standard_normal(t.size)
            found = light_onset(x, int(on) + int(rng.uniform(-3, 3) * spacing), spacing)
            ratios.append(abs(found - on) / (math.sqrt(3) * onset_std_samples(spacing, 2 * f)))
    assert max(ratios) < 1.0, max(ratios)
    assert np.median(ratios) > 0.02, np.median(ratios)


def test_where_a_dark_record_starts_is_in_the_budget(small_capture):
    """A record that starts dark counts its sweep from the light's onset: that count's std is the clock's, it
    moves the distance by 2 k per half cycle, and the systematic part carries it; a record lit from its first
    sample has none."""
    from calib.pipeline.preparation import prepare

    dark = prepare(_dark_lead_in(small_capture, 0.06))
    lit = prepare(small_capture)
    clock = dark.resampled.clock
    assert clock.start_half_cycles > 0 and clock.start_half_cycles_std > 0
    assert lit.resampled.clock.start_half_cycles_std == 0 and lit.start_relative(1e-9) == 0
    k = 2e-9
    expected = 2 * k * clock.start_half_cycles_std / (1 - 2 * k * clock.start_half_cycles)
    assert math.isclose(dark.start_relative(k), expected, rel_tol=1e-12)
    assert dark.systematic_relative(k) > dark.systematic_relative(0.0)
    result = calib.calibrate(_dark_lead_in(small_capture, 0.06))
    assert result.distance_std_sys_m >= dark.start_relative(result.coefficient) * result.distance_m


def test_a_fly_back_is_no_fade(simulated):
    """A sawtooth calibrated as one capture: between its sweeps the light is off, and both channels are dark:
    no fade of the reference to bridge (the sweep starts again there), refused saying so."""
    scene, capture = simulated
    if scene.sweep.shape != "sawtooth":
        pytest.skip("a triangle's turn: tests/test_sweeps.py::test_cli_on_a_triangle_record")
    with pytest.raises(calib.InputError, match="measurement channel is dark there too"):
        calib.calibrate(capture)


def test_the_sweeps_are_weighed_with_each_ones_leakage_its_own():
    """Two sweeps with 10 and 60 nm of leakage and 1 nm of noise, biased by +10 and -60 nm (the leakage's sign
    moves with where each record begins): the combination's weights are positive and its std covers the
    error. With the leakage as one shared error in the weights too, they were (1.20, -0.20), the std 1.2 nm
    and the combination 24 nm off (20 sigma)."""
    from calib.calibration.records import combined_distance

    leak = np.array([10e-9, 60e-9])
    base = np.eye(2) * 1e-18
    d = 6.5 + np.array([10e-9, -60e-9])
    combined, var, chi2 = combined_distance(d, base + np.diag(leak**2), variance_cov=base + np.outer(leak, leak))
    assert abs(combined - 6.5) < 2 * math.sqrt(var), (combined - 6.5, math.sqrt(var))
    assert chi2 < 3


def test_a_sawtooth_of_short_sweeps_starts_where_the_light_returns():
    """Eight sweeps of 0.26 s with the simulator's fly-back (1 % of a sweep, 2.6 ms: shorter than the stretch
    the onset is looked for in): each sweep's frame starts where the light comes back, the change point of
    the reference's envelope, not at the lit end of the sweep before; one coefficient, every distance right,
    and their combination. (Taking the first lit sample of that stretch put the starts 2 ms early: status
    sweeps, 14 sigma off.)"""
    from calib.pipeline.reference import light_onset

    scene = multi_sweep_scene("sawtooth", count=8, measurement=40.0, reference=40.0)
    scene = scene.replace(sweep=dataclasses.replace(scene.sweep, duration_s=0.26))
    capture = calib.simulate(scene, rng=1)
    truths = scene.sweep_truths()
    fs = capture.fs
    ref = np.asarray(capture.reference, dtype=float)
    for truth in truths[1:3]:
        onset = light_onset(ref, int(truth["start_s"] * fs) - 50, 64.0)
        assert abs(onset - truth["start_s"] * fs) < 3, (onset, truth["start_s"] * fs)
    result = calibrate_sweeps(capture)
    assert result.success, result.message
    for sweep in result.sweeps:
        assert abs(sweep["distance_m"] - 6.5) < 3 * sweep["distance_std_m"] + 50e-9, sweep
    # every sweep's target band has the end face's leakage in it (57 nm each), moving with where its record
    # starts: fully correlated in the combination (as independent terms it was -44.9 nm at 14.5 nm: 3.1 sigma)
    assert abs(result.distance_m - 6.5) < 2 * result.distance_std_m, (result.distance_m, result.distance_std_m)
    layout = find_sweeps(capture)                     # each sweep after a fly-back: its frame start's std
    assert all(s.clock.start_half_cycles_std > 0 for s in layout.spans[1:])


def test_a_triangle_of_a_target_at_a_tenth_of_a_mm_per_s():
    """A target at 0.1 mm/s all along a triangle: the range's change chirps each sweep by 1.5 times the fibre's
    own k, so their own coefficients, in the first sweep's frame, have opposite signs (once refused as "no
    coefficient shared"). The joint fit takes the chirp out (its share in each sweep the first's apparent range
    over its own: the Doppler shift moves them 28 mm apart): converged, the distance within 3 sigma + 50 nm at
    its instant, v within 3 sigma, the chirp's velocity and the Doppler's agreeing. A wrong wavelength (1310 nm
    given for 1550 nm) makes the Doppler's velocity 15 % off the chirp's: a ``sweeps`` status that says so."""
    record = numpy_triangle(2, velocity=1e-4, beta3=0.0, seed=2)
    result = calibrate_sweeps(record, wavelength_m=1550e-9)
    assert result.success, result.message
    motion = result.motion
    signs = [math.copysign(1.0, s["single_coefficient"]) for s in result.sweeps]
    assert signs[0] == signs[1]         # own frames: one sign; the shared frame flips the reversed sweep's
    truth = 6.5 + 1e-4 * (motion["distance_time_s"] - (record.n_samples - 1) / record.fs / 2)
    assert abs(result.distance_m - truth) < 3 * result.distance_std_m + 50e-9
    assert abs(motion["velocity_m_per_s"] - 1e-4) < 3 * motion["velocity_std_m_per_s"]
    assert abs(motion["chirp_doppler_z"]) < 3 and "opposite signs" not in result.message
    wrong = calibrate_sweeps(record, wavelength_m=1310e-9)
    assert wrong.status is calib.Status.SWEEPS and "wavelength" in wrong.message
    json.dumps(result.to_dict(), allow_nan=False)


@pytest.mark.parametrize("shape", ["sawtooth", "triangle"])
def test_a_mode_hop_in_a_later_sweep_leaves_the_sweeps_before_it(shape, monkeypatch):
    """Three sweeps, a 1 GHz hop of the laser halfway through the second (its band signal's two sides cancel for
    a few points, which had split the sweep in two: refused as "drops out inside a sweep"). The hop is found in
    the second sweep's phase; it and the third (whose optical frequency the hop moved) are left out, and the
    first is calibrated, right within its std, the hop said in ``reference_hops``. Without the search in each
    sweep's phase the hop's sweep joins the joint fit: not a right success."""
    from calib.calibration.records import calibrate_record
    from calib.pipeline import sweeps

    scene = multi_sweep_scene(shape, count=3)
    hop_at = 1.5 * scene.sweep.duration_s * (1.01 if shape == "sawtooth" else 1.0)
    scene = scene.replace(imperfections=dataclasses.replace(scene.imperfections, mode_hops=((hop_at, 1e9),)))
    capture = calib.simulate(scene, rng=3)
    truth = scene.truth()["target_air_ranges_m"][0]
    layout = find_sweeps(capture)
    assert len(layout) == 1 and "sweep 2 and the 1 after it left out" in layout.spans[0].clock.hops[0]["note"]
    result = calibrate_record(capture)
    assert result.success and abs(result.distance_m - truth) < 3 * result.distance_std_m + 50e-9
    assert result.reference_hops[0]["time_s"] == pytest.approx(hop_at, abs=1e-3)
    assert result.reference_extent["stop_s"] == pytest.approx(scene.sweep.duration_s, abs=0.01)
    monkeypatch.setattr(sweeps, "_before_hops", lambda spans, spacing, fs, size, turns: (spans, ""))
    blind = calibrate_record(capture)
    assert not (blind.success and abs(blind.distance_m - truth) < 3 * blind.distance_std_m + 50e-9)


def test_a_triangles_turns_are_no_mode_hops():
    """The simulator turns a triangle with a jump in the sweep's acceleration: through the band filter that
    steps the phase by ~0.06 rad (7 sigma at 40 dB), which the hop search leaves alone within a turn's length
    of it; every sweep is kept, on three seeds."""
    scene = multi_sweep_scene("triangle", count=3)
    for seed in (3, 4, 5):
        layout = find_sweeps(calib.simulate(scene, rng=seed))
        assert len(layout) == 3 and not layout.dropped, (seed, layout.describe())


def test_a_fade_of_the_reference_inside_a_later_sweep_is_bridged():
    """A sawtooth of three sweeps whose reference fades out completely for 20 ms in the second (the measurement
    channel lit): the fade is bridged in that sweep's clock as a single capture's is, every sweep is kept, and
    the joint result is right within its std (it was refused: "calibrate its sweeps one at a time")."""
    from calib.calibration.records import calibrate_record

    scene = multi_sweep_scene("sawtooth", count=3)
    at = 1.5 * scene.sweep.duration_s * 1.01
    scene = scene.replace(imperfections=dataclasses.replace(scene.imperfections, reference_fading=((at, 0.02, 0.0),)))
    capture = calib.simulate(scene, rng=4)
    layout = find_sweeps(capture)
    assert len(layout) == 3 and [len(s.clock.bridges) for s in layout.spans] == [0, 1, 0]
    result = calibrate_record(capture)
    truth = scene.truth()["target_air_ranges_m"][0]
    assert result.success and abs(result.distance_m - truth) < 3 * result.distance_std_m + 50e-9
