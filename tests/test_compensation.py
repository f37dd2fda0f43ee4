"""Band separation, modulated clock and the objective, against the paper's literal every-pi method."""

import jax
import numpy as np
import pytest

import calib
from calib.pipeline.compensation import air_problem
from calib.pipeline.objective import Objective, evaluate_peak
from calib.core.physics import tied_coefficient2

import reference_impl as ref


def _literal(prepared, k):
    sep = prepared.separated
    half = [int(round(w * prepared.n_fft / sep.size)) for w in sep.half_widths_bins]
    fiber_bin = sep.fiber.carrier_bin
    target_bin = sep.target.carrier_bin
    amplitude, air_over_fiber, _ = ref.literal_compensation(prepared.resampled.samples, prepared.n_fft,
                                                            fiber_bin, target_bin, half, k)
    return amplitude, air_over_fiber * prepared.fiber.range_m


def test_fast_objective_matches_the_literal_method(small_endface_prepared, small_scene):
    """Q equal clock steps on the coarse grid == the paper's every-pi resampling, near the target."""
    k0 = small_scene.coefficient
    objective = small_endface_prepared.objective()
    fast, slow = [], []
    for k in k0 * np.array([0.7, 1.0, 1.3]):
        e = objective.evaluate(k)
        a, d = _literal(small_endface_prepared, k)
        fast.append(e.amplitude)
        slow.append(a)
        assert e.amplitude == pytest.approx(a, rel=2e-3)
        assert e.distance_m == pytest.approx(d, abs=5e-8)
    # the two objectives peak at the same coefficient (parabola through three points)
    def vertex(y):
        return k0 * (1 + 0.3 * 0.5 * (y[0] - y[2]) / (y[0] - 2 * y[1] + y[2]))
    assert vertex(fast) == pytest.approx(vertex(slow), rel=2e-3)


def test_objective_is_symmetric_about_its_optimum(small_prepared, small_scene):
    """Under- and over-compensation lower the peak alike (physics.md, section 4, step 7)."""
    objective = small_prepared.objective()
    k0 = small_scene.coefficient
    ks = np.linspace(0.2 * k0, 1.8 * k0, 41)
    a = np.array([objective.evaluate(k).amplitude for k in ks])
    best = ks[np.argmax(a)]
    left = np.interp(best - 0.5 * k0, ks, a)
    right = np.interp(best + 0.5 * k0, ks, a)
    assert left == pytest.approx(right, rel=5e-3)
    assert a.max() > left * 1.01


def test_synthetic_clock_agrees_with_the_end_face_clock(small_endface_prepared, small_scene):
    small_prepared = small_endface_prepared
    synthetic = air_problem(small_prepared.separated, fiber_frequency=small_prepared.fiber.frequency,
                            range_per_cycle_m=small_prepared.range_per_cycle_m, clock="synthetic")
    dense = air_problem(small_prepared.separated, fiber_frequency=small_prepared.fiber.frequency,
                        range_per_cycle_m=small_prepared.range_per_cycle_m, clock="synthetic",
                        density=3 * small_prepared.fiber.frequency)
    k0 = small_scene.coefficient
    assert small_prepared.problem.clock == "end-face"
    face = Objective(small_prepared.problem).evaluate(k0)
    for problem in (synthetic, dense):
        e = Objective(problem).evaluate(k0)
        assert e.distance_m == pytest.approx(face.distance_m, abs=2e-8)
        assert e.amplitude == pytest.approx(face.amplitude, rel=1e-3)
        assert e.fwhm_m == pytest.approx(face.fwhm_m, rel=1e-3)


def test_jax_objective_and_its_gradient(small_prepared, small_scene):
    objective = small_prepared.objective()
    f = objective.jax_amplitude()
    k0 = small_scene.coefficient
    with calib.float64():
        grad = jax.grad(f)
        for k in (0.8 * k0, 1.25 * k0):
            assert float(f(k)) == pytest.approx(objective.evaluate(k).amplitude, rel=1e-12)
            h = 1e-3 * k0
            fd = (objective.evaluate(k + h).amplitude - objective.evaluate(k - h).amplitude) / (2 * h)
            assert float(grad(k)) == pytest.approx(fd, rel=1e-4)
        assert f(k0).dtype == np.float64


def test_every_evaluation_reports_amplitude_fwhm_distance(small_prepared):
    objective = small_prepared.objective()
    value = objective(2e-11)
    e = objective.history[-1]
    assert value == -e.amplitude and objective.nfev == 1
    assert np.isfinite(e.fwhm_m) and np.isfinite(e.distance_m)
    amplitude, fwhm, distance = evaluate_peak(small_prepared.problem, 2e-11, tied_coefficient2(2e-11))
    assert (amplitude, fwhm, distance) == (e.amplitude, e.fwhm_m, e.distance_m)
