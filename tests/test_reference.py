"""Stage 1: the measurement on the reference clock is a sum of pure tones for fibre paths."""

import numpy as np
import pytest

import calib
from calib import InputError
from calib.pipeline.peaks import fit_peak
from calib.pipeline.reference import reference_phase, resample_measurement
from calib.core.physics import C_M_PER_S
from calib.sim.scene import Noise, Reflector

from conftest import catmull_rom_response, small_table1


@pytest.mark.parametrize("fs_hz, tolerance", [(1e6, 4e-3), (8e6, 2e-4)])
def test_fibre_path_becomes_a_pure_tone_whatever_the_dispersion(fs_hz, tolerance):
    """Phi_p = (x_p/x_ref) Phi_ref exactly: on the reference clock the end face is cos(2 pi f n + phase).

    What is left is the box sampler's reading of the raw samples as their Catmull-Rom
    interpolant: its response at the raw beat frequency, and images far below the tone.
    """
    scene = small_table1(fs_hz=fs_hz).replace(reflectors=(Reflector("end-face", 10.0, 1.0, phase_rad=0.3),))
    out = resample_measurement(calib.simulate(scene))
    f = 10.0 / (C_M_PER_S * scene.reference.tau_ref_s)   # R = f c tau_ref
    n = np.arange(out.size)
    inner = slice(200, out.size - 200)
    basis = np.stack([np.cos(2 * np.pi * f * n), np.sin(2 * np.pi * f * n)], axis=1)[inner]
    coef, *_ = np.linalg.lstsq(basis, out.samples[inner], rcond=None)
    residual = out.samples[inner] - basis @ coef
    amplitude = np.hypot(*coef)
    assert np.max(np.abs(residual)) < tolerance * amplitude
    raw_cycles = f * out.size / out.positions[-1]                 # cycles per raw sample
    assert amplitude == pytest.approx(np.sinc(f) * catmull_rom_response(raw_cycles), rel=tolerance)
    assert out.size == pytest.approx(scene.resampled_length, abs=3)


def test_table1_spectrum_after_reference_resampling(small_capture, small_scene):
    """End face exact at 10 m with the rectangular FWHM; target broadened and ~0.13 mm short."""
    out = resample_measurement(small_capture)
    per_cycle = C_M_PER_S * small_scene.reference.tau_ref_s
    fib = fit_peak(out.samples, 0.1, range_per_cycle_m=per_cycle)
    tgt = fit_peak(out.samples, 0.165, range_per_cycle_m=per_cycle)
    assert fib.range_m == pytest.approx(10.0, abs=1e-6)
    assert fib.fwhm_m == pytest.approx(small_scene.truth()["rectangular_fwhm_m"], rel=1e-3)
    shift = (tgt.range_m - 16.5) * 1e3
    assert -0.16 < shift < -0.10
    assert tgt.fwhm_m > 1.1 * fib.fwhm_m


def test_down_sweep_resamples_the_same_points():
    """A real beat cannot tell the sweep direction: the clock rises either way (the sign moves to k)."""
    scene = small_table1()
    down = scene.replace(sweep=scene.sweep.__class__(**{**scene.sweep.__dict__, "direction": "down"}))
    capture = calib.simulate(down)
    clock = reference_phase(capture.reference, capture.fs)
    assert clock.phase[-1] > clock.phase[0]        # rising
    assert resample_measurement(capture, clock=clock).size == pytest.approx(down.resampled_length, abs=3)


def test_noisy_reference_keeps_a_monotone_clock():
    scene = small_table1(noise=Noise(reference_snr_db=10.0))
    clock = reference_phase(calib.simulate(scene, rng=3).reference, scene.fs_hz)
    assert np.all(np.diff(clock.phase) > 0)
    lo, hi = clock.band_hz
    assert lo < scene.reference.tau_ref_s * 6.3e11 and hi > scene.reference.tau_ref_s * scene.max_speed_hz_per_s


@pytest.mark.parametrize("reference, message", [
    (np.zeros(1 << 16), "flat"),
    (np.random.default_rng(0).standard_normal(1 << 16), "no beat"),
])
def test_reference_without_a_beat_is_refused(reference, message):
    with pytest.raises(InputError, match=message):
        reference_phase(reference, 1e6)


def test_unwrap_adds_whole_turns_as_numpy_does():
    """The reference phase's unwrap: the turns numpy.unwrap adds, counted in integers (no drift over millions
    of grid points, where numpy's float corrections drift by microradians)."""
    from calib.pipeline.reference import unwrap

    rng = np.random.default_rng(3)
    true = np.cumsum(rng.uniform(0.0, 2.0, 1_000_000)) + np.cumsum(rng.normal(0.0, 0.1, 1_000_000))
    wrapped = np.angle(np.exp(1j * true))
    ours = unwrap(wrapped)
    assert np.abs(ours - true).max() < 1e-9
    assert np.abs(ours - np.unwrap(wrapped)).max() < 1e-5
    assert np.array_equal(unwrap(wrapped[:1]), wrapped[:1]) and unwrap(wrapped[:0]).size == 0
