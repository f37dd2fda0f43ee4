"""Property tests (hypothesis, deterministic profile): symmetry of the objective, invariance to units."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import calib
from calib.pipeline.compensation import AirProblem
from calib.pipeline.objective import evaluate_peak


def chirp_problem(r: float, k0: float, size: int = 1 << 16, spacing: int = 16, density: float = 0.2) -> AirProblem:
    """An air signal that is exactly the chirp exp(i pi r n (1 - k0 n)), on a synthetic clock."""
    n = np.arange(size // spacing + 3) * float(spacing)
    carrier = r / 2
    air = np.exp(1j * math.pi * r * n * (1 - k0 * n) - 2j * math.pi * carrier * n)   # at baseband
    count = 2048
    weights = np.ones(count)
    weights[[0, -1]] = 0.5
    return AirProblem(air=air, carrier=carrier, spacing=float(spacing), clock_base=math.pi * density * n,
                      clock_end=math.pi * density * (size - 1), last=float(size - 1), kappa0=2 * carrier / density,
                      range_per_radian_m=density / 2, weights=weights, count=count, clock="synthetic")


@given(r=st.floats(0.05, 0.3), phase=st.floats(2.0, 20.0), offset=st.floats(0.05, 0.5))
@settings(max_examples=25)
def test_objective_is_symmetric_about_the_optimum_of_a_pure_chirp(r, phase, offset):
    size = 1 << 16
    k0 = phase / (math.pi * r * size**2)        # `phase` rad of quadratic phase over the record
    problem = chirp_problem(r, k0, size)
    top = evaluate_peak(problem, k0)[0]
    below = evaluate_peak(problem, k0 * (1 - offset))[0]
    above = evaluate_peak(problem, k0 * (1 + offset))[0]
    assert top >= max(below, above) * (1 - 1e-9)
    assert below == pytest.approx(above, rel=2e-3, abs=1e-6)
    assert top == pytest.approx(1.0, rel=1e-3)                  # a unit chirp, fully compensated


@pytest.fixture(scope="module")
def reference_result(small_capture):
    return calib.calibrate(small_capture, method="brent", bounds=[(0.5e-11, 5e-11)])


@given(ref_scale=st.floats(1e-3, 1e3), ref_offset=st.floats(-5.0, 5.0),
       meas_scale=st.floats(1e-3, 1e3), meas_offset=st.floats(-5.0, 5.0))
@settings(max_examples=6)
def test_results_do_not_depend_on_units_or_offsets(small_capture, reference_result, ref_scale, ref_offset,
                                                   meas_scale, meas_offset):
    changed = calib.Capture(reference=small_capture.reference * ref_scale + ref_offset,
                            measurement=small_capture.measurement * meas_scale + meas_offset * meas_scale,
                            fs=small_capture.fs, reference_delay_s=small_capture.reference_delay_s)
    r = calib.calibrate(changed, method="brent", bounds=[(0.5e-11, 5e-11)])
    assert r.coefficient == pytest.approx(reference_result.coefficient, rel=1e-4, abs=0)
    assert r.distance_m == pytest.approx(reference_result.distance_m, abs=2e-9)
    assert r.peak_amplitude == pytest.approx(reference_result.peak_amplitude * meas_scale, rel=1e-4)
    assert r.distance_std_m == pytest.approx(reference_result.distance_std_m, rel=0.05)
