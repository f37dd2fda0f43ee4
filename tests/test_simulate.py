"""The simulator is exact to the model in physics.md, chunk-independent, and models only what it declares."""

import numpy as np
import pytest

import calib
from calib.core.physics import C_M_PER_S
from calib.sim.scene import Imperfections, Noise, Reflector

from conftest import small_table1


def _model_phases(scene, t):
    """physics.md section 1, written out independently of calib.sim.simulate."""
    s = scene.sweep
    mu0, _, mu2 = s.mu_hz_per_s
    dw = 2 * np.pi * s.sign * (mu0 * t + mu2 * t**3 / 3)
    ref = scene.reference
    x_ref = ref.tau_ref_s * ref.vg_m_per_s
    phi_ref = x_ref * (dw / ref.vg_m_per_s + ref.beta2_s2_per_m * dw**2 / 2)
    phases = []
    for r in scene.reflectors:
        if r.kind == "target":
            x_fib = 2 * ref.vg_m_per_s * scene.end_face.range_m / C_M_PER_S
            phases.append((r.amplitude, x_fib / x_ref * phi_ref + 2 * r.range_m / C_M_PER_S * dw))
        else:
            phases.append((r.amplitude, 2 * ref.vg_m_per_s * r.range_m / C_M_PER_S / x_ref * phi_ref))
    return phi_ref, phases


def test_exact_to_the_model():
    scene = small_table1().replace(sweep=calib.preset("paper-table1").sweep.__class__(
        nu0_hz=193.54e12, mu_hz_per_s=(6.3e11, 0.0, 4.35e10), duration_s=0.05))
    capture = calib.simulate(scene)
    t = np.arange(capture.n_samples) / scene.fs_hz
    phi_ref, phases = _model_phases(scene, t)
    np.testing.assert_allclose(capture.reference, np.cos(phi_ref), atol=1e-9)
    np.testing.assert_allclose(capture.measurement, sum(a * np.cos(p) for a, p in phases), atol=1e-9)


def test_chunk_size_does_not_change_the_capture():
    scene = small_table1(noise=Noise(reference_snr_db=20, measurement_snr_db=0),
                         imperfections=Imperfections(laser_linewidth_hz=1e4))
    scene = scene.replace(sweep=scene.sweep.__class__(nu0_hz=193.54e12, mu_hz_per_s=(6.3e11,), duration_s=0.02))
    a = calib.simulate(scene, rng=5, chunk_samples=1000)
    b = calib.simulate(scene, rng=5, chunk_samples=7777)
    # noise draws are identical; the Wiener phase's running sum is regrouped at chunk edges (~1e-12)
    np.testing.assert_allclose(a.reference, b.reference, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.measurement, b.measurement, rtol=0, atol=1e-9)


def test_noise_level_matches_the_declared_snr():
    quiet = small_table1().replace(sweep=calib.preset("paper-table1").sweep.__class__(
        nu0_hz=193.54e12, mu_hz_per_s=(6.3e11,), duration_s=0.05))
    noisy = quiet.replace(noise=Noise(reference_snr_db=10.0, measurement_snr_db=-10.0))
    a, b = calib.simulate(quiet), calib.simulate(noisy, rng=1)
    sigma_ref = np.std(b.reference - a.reference)
    sigma_meas = np.std(b.measurement - a.measurement)
    assert 1.0**2 / (2 * sigma_ref**2) == pytest.approx(10.0, rel=0.02)
    assert 0.6**2 / (2 * sigma_meas**2) == pytest.approx(0.1, rel=0.02)   # target amplitude 0.6


def test_a_scene_without_noise_is_deterministic():
    scene = small_table1().replace(sweep=calib.preset("paper-table1").sweep.__class__(
        nu0_hz=193.54e12, mu_hz_per_s=(6.3e11,), duration_s=0.01))
    np.testing.assert_array_equal(calib.simulate(scene, rng=1).measurement, calib.simulate(scene, rng=2).measurement)


def test_imperfections_are_applied():
    base = small_table1().replace(sweep=calib.preset("paper-table1").sweep.__class__(
        nu0_hz=193.54e12, mu_hz_per_s=(6.3e11,), duration_s=0.01))
    clean = calib.simulate(base)
    quantised = calib.simulate(base.replace(imperfections=Imperfections(adc_bits=8, adc_full_scale=4.0)))
    lsb = 8.0 / 256
    assert np.allclose(quantised.measurement / lsb, np.round(quantised.measurement / lsb), rtol=0, atol=1e-9)
    assert np.max(np.abs(quantised.measurement - clean.measurement)) <= lsb / 2 + 1e-12
    enveloped = calib.simulate(base.replace(imperfections=Imperfections(envelope=(10.0,))))
    t_end = (clean.n_samples - 1) / base.fs_hz
    assert enveloped.reference[-1] == pytest.approx(clean.reference[-1] * (1 + 10.0 * t_end))
    vib = base.replace(reflectors=base.reflectors[:3] + (Reflector("target", 6.5, 0.6, vibration_m=1e-6, vibration_hz=50),))
    assert not np.allclose(calib.simulate(vib).measurement, clean.measurement, rtol=0, atol=1e-6)
    float32 = calib.simulate(base.replace(dtype="float32"))
    assert float32.measurement.dtype == np.float32


def test_full_size_memory_is_bounded(table1_capture):
    """The full Table-1 capture is two 16-million-sample float64 channels, nothing more."""
    assert table1_capture.n_samples == 16_000_000
    assert table1_capture.nbytes == 2 * 16_000_000 * 8


def test_a_delay_fibre_of_its_own():
    """Delay fibre 2 with the reference's beta2 given explicitly is the default capture, sample for sample;
    another fibre type chirps the end face, so the data choose the end-face clock, and the distance stays
    right (the scene's truth is description: the calibration reads only the two channels)."""
    import dataclasses

    scene = small_table1(noise=Noise(measurement_snr_db=20.0))
    same = scene.replace(imperfections=dataclasses.replace(
        scene.imperfections, delay_fiber_beta2_s2_per_m=scene.reference.beta2_s2_per_m))
    a, b = calib.simulate(scene, rng=3), calib.simulate(same, rng=3)
    assert np.array_equal(a.measurement, b.measurement) and np.array_equal(a.reference, b.reference)
    other = scene.replace(imperfections=dataclasses.replace(scene.imperfections, delay_fiber_beta2_s2_per_m=5e-27))
    capture = calib.simulate(other, rng=3)
    assert not np.allclose(capture.measurement, a.measurement, rtol=0, atol=1e-6)
    result = calib.calibrate(calib.Capture(reference=capture.reference, measurement=capture.measurement,
                                           fs=capture.fs, reference_delay_s=capture.reference_delay_s))
    assert result.clock == "end-face" and result.success
    assert abs(result.distance_m - 6.5) < 3 * result.distance_std_m + 50e-9


def test_the_realistic_preset():
    """`calib demo --scene realistic` runs a preset with what a bench adds (docs/model.md, section 7)."""
    scene = calib.preset("realistic")
    imp = scene.imperfections
    assert scene.reference.beta3_s3_per_m == 1e-40 and imp.laser_linewidth_hz == 1e5 and imp.adc_bits == 14
    assert imp.tau_ref_drift_per_s > 0 and imp.envelope and imp.delay_fiber_beta2_s2_per_m is not None


def _short(scene, duration_s=0.05):
    return scene.replace(sweep=calib.preset("paper-table1").sweep.__class__(
        nu0_hz=193.54e12, mu_hz_per_s=(6.3e11, 0.0, 4.35e10), duration_s=duration_s))


def test_a_moving_target_carries_the_carrier_term_and_a_mode_hop_steps_every_path():
    """docs/model.md, section 7, written out here: a target at ``v`` has the beat phase ``omega(t) tau(t)``, so
    on top of the swept part ``2 (R + v (t - T/2)) / c * dw`` it carries ``2 pi nu0 2 v (t - T/2) / c`` (the
    carrier term, ~340x the swept part's change); a hop of ``dnu`` at ``t_h`` adds ``2 pi dnu`` to ``dw``."""
    v, hop_t, hop_hz = 1e-4, 0.03, 2e7
    base = _short(small_table1())
    target = next(r for r in base.reflectors if r.kind == "target")
    moving = base.replace(reflectors=tuple(Reflector("target", r.range_m, r.amplitude, velocity_m_per_s=v)
                                           if r is target else r for r in base.reflectors),
                          imperfections=Imperfections(mode_hops=((hop_t, hop_hz),)))
    capture = calib.simulate(moving)
    t = np.arange(capture.n_samples) / moving.fs_hz
    s, ref = moving.sweep, moving.reference
    mu0, _, mu2 = s.mu_hz_per_s
    dw = 2 * np.pi * (mu0 * t + mu2 * t**3 / 3) + 2 * np.pi * hop_hz * (t >= hop_t)
    fibre = dw / ref.vg_m_per_s + ref.beta2_s2_per_m * dw**2 / 2
    x_ref = ref.tau_ref_s * ref.vg_m_per_s
    np.testing.assert_allclose(capture.reference, np.cos(x_ref * fibre), atol=1e-9)
    x_fib = 2 * ref.vg_m_per_s * moving.end_face.range_m / C_M_PER_S
    moved = v * (t - s.duration_s / 2)
    expected = 0.0
    for r in moving.reflectors:
        if r.kind == "target":
            phase = x_fib * fibre + 2 * (r.range_m + moved) / C_M_PER_S * dw + 2 * np.pi * s.nu0_hz * 2 * moved / C_M_PER_S
        else:
            phase = 2 * ref.vg_m_per_s * r.range_m / C_M_PER_S * fibre
        expected = expected + r.amplitude * np.cos(phase)
    np.testing.assert_allclose(capture.measurement, expected, atol=1e-8)


def test_fading_hum_flicker_skew_and_a_filter_are_what_they_declare():
    """Each departure alone against what it says: the reference's amplitude at a fade's centre is its depth; hum
    is its lines; the 1/f floor has its rms; a skewed measurement is the unskewed one read that much earlier; the
    anti-alias filter is scipy's causal Butterworth over the whole record (the chunks carry its state)."""
    from scipy.signal import butter, sosfilt

    from calib.dsp.fourier import shift

    base = _short(small_table1())
    clean = calib.simulate(base)
    t = np.arange(clean.n_samples) / base.fs_hz
    faded = calib.simulate(base.replace(imperfections=Imperfections(reference_fading=((0.025, 0.002, 0.05),))))
    window = np.abs(t - 0.025) < 2e-5
    assert np.max(np.abs(faded.reference[window])) == pytest.approx(0.05, rel=0.02)
    hummed = calib.simulate(base.replace(imperfections=Imperfections(hum=(50.0, 0.3, 4))))
    lines = sum(0.3 / h * np.cos(2 * np.pi * 50.0 * h * t + 0.3 * h) for h in range(1, 5))
    np.testing.assert_allclose(hummed.measurement - clean.measurement, lines, atol=1e-12)
    flicker = calib.simulate(base.replace(imperfections=Imperfections(flicker_rms=0.1)), rng=3)
    assert np.std(flicker.measurement - clean.measurement) == pytest.approx(0.1, rel=1e-6)
    np.testing.assert_array_equal(flicker.reference, clean.reference)
    skewed = calib.simulate(base.replace(imperfections=Imperfections(channel_skew_s=3.5e-6)))
    inner = slice(200, -200)
    np.testing.assert_allclose(skewed.measurement[inner], shift(clean.measurement, -3.5)[inner], atol=2e-3)
    np.testing.assert_array_equal(skewed.reference, clean.reference)
    filtered = calib.simulate(base.replace(imperfections=Imperfections(measurement_lowpass=(4, 2e5))),
                              chunk_samples=7777)
    np.testing.assert_allclose(filtered.measurement, sosfilt(butter(4, 2e5, fs=base.fs_hz, output="sos"),
                                                             clean.measurement), atol=1e-9)


def test_a_simulated_mode_hop_is_found_by_the_calibration():
    """The simulator's hop through the pipeline: the reference phase's step is found where it was declared, and
    the calibration is made on the sweep before it, right within its std."""
    scene = small_table1(noise=Noise(measurement_snr_db=20.0, reference_snr_db=40.0),
                         imperfections=Imperfections(mode_hops=((1.5, 1e9),)))
    result = calib.calibrate(calib.simulate(scene, rng=1))
    assert [round(h["time_s"], 3) for h in result.reference_hops] == [1.5]
    target = next(r for r in scene.reflectors if r.kind == "target")
    assert result.success and abs(result.distance_m - target.range_m) < 3 * result.distance_std_m + 50e-9
