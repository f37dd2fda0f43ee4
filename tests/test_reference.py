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


def _faded_phase(rng, *, step_rad=0.0, size=20_000, gap=(9_000, 11_000), noise=0.1):
    """A sweep's band phase on its grid (a cubic in time, ~0.3 rad per point) with band-limited noise, and a
    fade over ``gap`` where the phase is garbage (noise's own phase, whole turns lost); ``step_rad`` more after
    it (a mode hop during the fade)."""
    t = np.arange(size) / size
    true = 2 * np.pi * (1500 * t + 300 * t**2 + 40 * t**3) + 0.7
    white = rng.standard_normal(size + 8)
    correlated = np.convolve(white, np.ones(4) / 2, mode="valid")[:size] * noise   # over ~4 points, as a band's
    measured = true + correlated
    lo, hi = gap
    measured[lo:hi] = true[lo] + np.cumsum(rng.uniform(-3, 3, hi - lo))           # slips, turns lost
    measured[hi:] += 2 * np.pi * rng.integers(-40, 40) + step_rad
    amplitude = np.ones(size)
    amplitude[lo:hi] = 0.01
    return true, measured, amplitude, np.full(size, noise / np.sqrt(2))


def test_a_fade_is_bridged_within_its_stated_error():
    """200 fades of a sweep's phase with whole turns lost inside: :func:`bridge_phase` recounts the turns
    after the fade every time and interpolates inside within its stated std (the largest over the fade): 99 %
    within 3 sigma, and the std not more than ~3x the error's spread (the band's noise is correlated from
    point to point: without that in the std, the interpolation was 5 sigma off)."""
    from calib.pipeline.reference import bridge_phase

    rng = np.random.default_rng(3)
    ratios = []
    for _ in range(200):
        true, measured, amplitude, sigma = _faded_phase(rng)
        bridged, info = bridge_phase(measured, 9_000, 11_000, amplitude, sigma)
        after = bridged[11_000:] - true[11_000:]
        assert abs(np.median(after)) < 0.05                                 # the turns recounted
        error = bridged[9_000:11_000] - true[9_000:11_000]
        offset = np.mean(np.r_[bridged[7_000:9_000] - true[7_000:9_000], after[:2_000]])
        ratios.append(np.max(np.abs(error - offset)) / info["std_rad"])
        assert info["slip_probability"] < 1e-6
    ratios = np.array(ratios)
    assert np.mean(ratios < 3) >= 0.99, np.sort(ratios)[-5:]
    assert np.median(ratios) > 0.3, np.median(ratios)


def test_a_hop_during_a_fade_is_refused():
    """A phase step of 2 rad beyond whole turns across the fade (a mode hop there): no whole number of turns
    explains it, and the bridge refuses, saying so."""
    from calib.pipeline.reference import bridge_phase

    true, measured, amplitude, sigma = _faded_phase(np.random.default_rng(4), step_rad=2.0)
    with pytest.raises(InputError, match="stepped it during the fade"):
        bridge_phase(measured, 9_000, 11_000, amplitude, sigma)


def test_a_fade_leaves_no_hole_in_the_beat_band():
    """A reference at 20 dB per sample fading to 5 % at 1.4 s of an accelerating sweep: the beat's frequencies
    swept during the fade are a hole in the averaged periodogram, wider than a fixed step over it (8 bins):
    the band stopped there, and the clock at 1.375 s of 2 s (31 % of the sweep lost, silently). The band now
    covers the sweep, and the clock the whole record."""
    from realistic import Instrument, build

    inst = Instrument(target_snr_db=20.0, reference_snr_db=20.0, fading=((1.4, 0.03, 0.05),))
    capture = build(inst, rng=1)
    clock = reference_phase(capture.reference, capture.fs)
    end_s = (clock.offset + clock.phase.size) * clock.spacing / capture.fs
    assert end_s > 1.99, end_s
    fastest = 3.3356409519815204e-07 * (6.3e11 + 4.35e10 * 4) / capture.fs      # the beat at the sweep's end
    assert clock.band_hz[1] / capture.fs > fastest


def test_two_fades_close_together_are_bridged_from_the_sweep_between_and_beside_them():
    """Two fades 1000 points apart, turns lost in both: each is bridged from the sweep beside it, not from the
    other's garbage (the context reaches as far as a fade is long, here past the other one; clock_from_band
    passes each bridge the limits of its neighbours)."""
    rng = np.random.default_rng(6)
    true, measured, amplitude, sigma = _faded_phase(rng, size=30_000, gap=(9_000, 11_000))
    measured[12_000:14_000] = measured[12_000] + np.cumsum(rng.uniform(-3, 3, 2_000))
    measured[14_000:] += 2 * np.pi * 17
    amplitude[12_000:14_000] = 0.01
    from calib.pipeline.reference import bridge_phase

    out, _ = bridge_phase(measured, 9_000, 11_000, amplitude, sigma, limits=(0, 12_000))
    out, _ = bridge_phase(out, 12_000, 14_000, amplitude, sigma, limits=(11_000, out.size))
    error = out - true
    assert np.max(np.abs(error - np.median(error))) < 0.5       # no turn lost anywhere


def test_a_hop_beside_a_bridge_is_still_found():
    """A 1 rad step 550-1400 grid points after a bridged stretch (within the noise blocks beside it): found,
    and the bridge's own junctions are not taken for hops. (Leaving out a noise block and more around every
    bridge had hidden hops there.)"""
    from calib.pipeline.reference import phase_steps

    rng = np.random.default_rng(0)
    t = np.arange(40_000) / 40_000
    for at in (12_150, 12_500, 13_000, 20_000):
        phase = 2 * np.pi * (3000 * t + 300 * t**2) + 0.01 * rng.standard_normal(t.size)
        phase[11_000:11_600] = np.linspace(phase[11_000], phase[11_600], 600)        # interpolated: smooth
        phase[at:] += 1.0
        found = phase_steps(phase, bridged=[(11_000, 11_600)])
        assert [abs(i - at) < 8 for i, _, _ in found] == [True], (at, found)
