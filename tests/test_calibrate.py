"""End to end: the paper's numbers, the sweep direction, and a capture the simulator did not write."""

import math

import numpy as np
import pytest

import calib
from calib import InputError
from calib.core.physics import C_M_PER_S

from conftest import small_table1


@pytest.fixture(scope="module")
def table1_result(table1_capture):
    return calib.calibrate(table1_capture)


@pytest.mark.slow
def test_paper_table1_dense_sweep(table1_result, table1_scene):
    r = table1_result
    k_theory = math.pi * 23e-27 * 2.0437e8 / (2 * table1_scene.reference.tau_ref_s)
    assert k_theory == pytest.approx(2.2135e-11, rel=1e-4)
    assert r.success and r.status is calib.Status.CONVERGED
    assert r.coefficient == pytest.approx(k_theory, rel=0.01, abs=0)
    assert abs(r.distance_m - 6.5) < 1e-6
    assert r.fwhm_m == pytest.approx(r.reference_fwhm_m, rel=0.02)
    assert r.reference_fwhm_m == pytest.approx(table1_scene.truth()["rectangular_fwhm_m"], rel=0.01)
    assert r.fiber_range_m == pytest.approx(10.0, abs=1e-6)
    # before compensation: visibly wider and about 0.13 mm short
    assert r.uncompensated_fwhm_m > 1.1 * r.reference_fwhm_m
    assert -0.16e-3 < r.uncompensated_distance_m - 6.5 < -0.10e-3
    assert r.grid is not None and r.scores.size == r.grid.size > 21


@pytest.mark.slow
def test_paper_table1_five_point_sweep_polished(table1_capture, table1_scene):
    r = calib.calibrate(table1_capture, points=5)
    assert r.grid.size == 5
    assert r.coefficient == pytest.approx(table1_scene.coefficient, rel=0.01, abs=0)
    assert abs(r.distance_m - 6.5) < 1e-6
    assert r.fwhm_m == pytest.approx(r.reference_fwhm_m, rel=0.02)


@pytest.mark.slow
def test_paper_experiment():
    scene = calib.preset("paper-experiment")
    r = calib.calibrate(calib.simulate(scene))
    B = scene.sweep.bandwidth_hz
    assert r.fwhm_m == pytest.approx(1.207 * C_M_PER_S / (2 * B), rel=0.02)
    assert r.fwhm_m == pytest.approx(73e-6, rel=0.02)
    assert abs(r.distance_m - 2.4) < 1e-6
    assert r.coefficient == pytest.approx(3.04e-12, rel=0.01, abs=0)


def test_down_sweep_recovers_the_negative_coefficient():
    scene = small_table1()
    down = scene.replace(sweep=scene.sweep.__class__(**{**scene.sweep.__dict__, "direction": "down"}))
    assert down.coefficient == pytest.approx(-scene.coefficient, rel=1e-6, abs=0)
    r = calib.calibrate(calib.simulate(down))
    assert r.coefficient == pytest.approx(down.coefficient, rel=0.01, abs=0)
    assert abs(r.distance_m - 6.5) < 1e-6


def test_brent_alone(small_capture, small_scene):
    r = calib.calibrate(small_capture, method="brent", bounds=[(0.5e-11, 4e-11)])
    assert r.coefficient == pytest.approx(small_scene.coefficient, rel=0.01, abs=0)
    assert abs(r.distance_m - 6.5) < 1e-6


def test_capture_written_with_plain_numpy(tmp_path):
    """No calib code writes this file: the pipeline depends on the file, not on the simulator."""
    c = 299_792_458.0
    fs, duration = 1.5e6, 1.5
    tau_ref, vg, beta2 = 80.0 / c, 2.04e8, 20e-27
    t = np.arange(int(fs * duration)) / fs
    dw = 2 * np.pi * (5e11 * t + 0.5e11 * t**2)                 # mu(t) = 5e11 + 1e11 t
    phi_ref = tau_ref * vg * (dw / vg + beta2 * dw**2 / 2)
    fibre = lambda r: 2 * vg * r / c / (tau_ref * vg) * phi_ref  # one-way fibre range r
    reference = np.round(12000 * np.cos(phi_ref + 0.4) + 300).astype(np.int16)
    measurement = (0.2 * np.cos(fibre(0.8)) + 1.0 * np.cos(fibre(7.0) + 1.0)
                   + 0.4 * np.cos(fibre(7.0) + 2 * 4.0 / c * dw + 2.0) + 0.05).astype(np.float32)
    path = tmp_path / "daq.npz"
    np.savez(path, reference=reference, measurement=measurement, fs=fs, reference_delay_s=tau_ref)
    r = calib.calibrate(calib.load_capture(path))
    assert r.coefficient == pytest.approx(math.pi * beta2 * vg / (2 * tau_ref), rel=0.01, abs=0)
    assert abs(r.distance_m - 4.0) < 1e-6
    assert r.fiber_range_m == pytest.approx(7.0, abs=1e-5)


def test_range_hints_choose_the_peaks(small_capture):
    r = calib.calibrate(small_capture, points=5, fiber_range_m=10.0, target_range_m=16.5)
    assert abs(r.distance_m - 6.5) < 1e-6
    # the port (1.5 m) as "end face" and the end face as "target": a different, wrong pairing, on request
    r2 = calib.calibrate(small_capture, points=5, fiber_range_m=1.5, target_range_m=10.0)
    assert r2.distance_m == pytest.approx(8.5, abs=1e-3)
    with pytest.raises(InputError, match="no peak near"):
        calib.calibrate(small_capture, target_range_m=30.0)
    with pytest.raises(InputError, match="outside the spectrum"):
        calib.calibrate(small_capture, target_range_m=80.0)


@pytest.mark.parametrize("bounds, message", [
    ([(1e-11, 1e-11)], "do not bracket"),
    ([(2e-11, 1e-11)], "do not bracket"),
    ([(0.0, float("nan"))], "do not bracket"),
    ([(0.0, 1e-11), (0.0, 1.0)], "coefficient"),
])
def test_bad_bounds(small_capture, bounds, message):
    with pytest.raises(InputError, match=message):
        calib.calibrate(small_capture, bounds=bounds)


def test_edge_and_flat_are_statuses_not_crashes(small_capture):
    edge = calib.calibrate(small_capture, bounds=[(3e-11, 6e-11)], points=7)
    assert edge.status is calib.Status.EDGE and not edge.success
    assert edge.coefficient == pytest.approx(3e-11, rel=0.05, abs=0)
    # 20 ms of sweep at 20 dB leave no measurable chirp: every strategy says the objective is flat, and still
    # reports the distance it reads (the chirp cannot move it either)
    scene = small_table1(noise=calib.sim.scene.Noise(measurement_snr_db=20.0))
    short = calib.simulate(scene.replace(sweep=scene.sweep.__class__(nu0_hz=193.54e12, mu_hz_per_s=(6.3e11,),
                                                                      duration_s=0.02)), rng=1)
    for method in ("sweep", "brent", "nlopt"):
        flat = calib.calibrate(short, method=method)
        assert flat.status is calib.Status.FLAT and not flat.success, method
        assert flat.coefficient_std > 0.5 * (flat.bounds[0][1] - flat.bounds[0][0]), method
        assert abs(flat.distance_m - 6.5) < 1e-4, method     # 10 mm resolution; 20 dB: microns


def test_unknown_method_and_option(small_capture):
    with pytest.raises(InputError, match="unknown method"):
        calib.calibrate(small_capture, method="simplex")
    with pytest.raises(InputError, match="no option"):
        calib.calibrate(small_capture, colour="red")
