"""Captures of a real instrument that calib did not write (tests/realistic.py): right within the stated
uncertainty, or a status that says why not. The table is tests/cases.py's IMPERFECTIONS."""

import numpy as np
import pytest

import calib

from cases import IMPERFECTIONS
from realistic import Instrument, build

CLEAN_20_DB = next(c.instrument for c in IMPERFECTIONS if c.name == "clean, 20 dB")
SLACK_M = 50e-9
"""The rule's allowance beyond 3 sigma: the method's floor on noise-free captures (tens of nanometres)."""


def _judge(case, result, clean=None):
    truth = case.instrument.distance_m
    error = result.distance_m - truth
    if case.inside:
        assert result.success, (case.name, result.status, result.message)
        assert abs(error) < case.within_m, (case.name, error)
    if case.harmless:
        assert result.success, (case.name, result.status, result.message)
        assert result.distance_std_m < 2 * clean.distance_std_m, (case.name, result.distance_std_m,
                                                                  clean.distance_std_m)
    if result.success:
        assert abs(error) < 3 * result.distance_std_m + SLACK_M, (case.name, error, result.distance_std_m,
                                                                 result.clock, result.order)


PARAMS = [pytest.param(case, window, id=f"{case.name}-{window}")
          for case in IMPERFECTIONS for window in ("rectangular", "hann")]


@pytest.mark.slow
@pytest.mark.parametrize("case, window", PARAMS)
def test_right_or_flagged(case, window):
    """Every imperfection row: right within 3 sigma + 50 nm or flagged; inside the model, right; harmless, a
    success with the clean capture's precision (twice at most) on the clock the data chose: a sub-sample skew
    or a low-pass's group delay chirps the end face on this accelerating sweep, so the end-face clock is
    called for (the synthetic one would be biased, docs/model.md, section 7) and its precision is the normal
    one there, 2.2 times the synthetic clock's at 20 dB."""
    seeds = (1,) if case.inside else (1, 2)
    for seed in seeds:
        result = calib.calibrate(build(case.instrument, rng=seed), window=window)
        clean = calib.calibrate(build(CLEAN_20_DB, rng=seed), window=window, clock=result.clock) \
            if case.harmless else None
        _judge(case, result, clean)


def test_the_clock_follows_the_end_face():
    """A tone of an end face: the synthetic clock; a chirped one (a delay fibre unlike the reference): the
    end-face clock, whose scale is the end face's frequency at the sweep start."""
    tone = calib.calibrate(build(CLEAN_20_DB, rng=1))
    assert tone.clock == "synthetic" and tone.clock_test["chosen"] == "synthetic"
    other = next(c for c in IMPERFECTIONS if "another type" in c.name)
    chirped = calib.calibrate(build(other.instrument, rng=1))
    assert chirped.clock == "end-face" and chirped.clock_test["statistic"] > chirped.clock_test["threshold"]
    forced = calib.calibrate(build(other.instrument, rng=1), clock="synthetic")
    assert abs(forced.distance_m - other.instrument.distance_m) > 100 * forced.distance_std_m   # why it matters
    assert forced.status is calib.Status.CLOCK and not forced.success and "--clock auto" in forced.message


def test_a_connector_brighter_than_the_end_face_is_told_by_its_chirp():
    """A port reflection stronger than the end face: the chirps say which peak is the end face (the port and
    the end face share the fibre's chirp per metre, the target carries the air's on top); the roles are in the
    result, and the hint agrees."""
    inst = CLEAN_20_DB.with_(fibre_peaks=((0.5, 0.3), (1.5, 2.0)))
    result = calib.calibrate(build(inst, rng=1))
    assert result.success and abs(result.distance_m - inst.distance_m) < 3 * result.distance_std_m + SLACK_M
    roles = [(round(p["range_m"], 1), p["role"]) for p in result.peaks if "range_m" in p]
    assert roles == [(0.5, "fibre"), (1.5, "fibre"), (10.0, "end-face"), (16.5, "target")]
    assert result.peaks[-1]["role"] == "assignment" and result.peaks[-1]["probability"] > 0.99
    settled = calib.calibrate(build(inst, rng=1), fiber_range_m=10.0)
    assert settled.success and settled.distance_m == result.distance_m


def test_a_rectangular_windows_leakage_of_the_end_face_is_in_the_budget(monkeypatch):
    """A target 60 dB below the end face, 3 m beyond it, at 40 dB per sample, on the default rectangular window:
    the end face's sidelobes (falling as 1 / (pi d) only) put a coherent interference of a few tenths of a per
    cent into the target's band, a bias of ~0.5 um that the target's noise does not show. The budget carries
    it (``Prepared.leakage_m``): the result is right within its std, and the leakage is most of it. Without that
    term the same capture is "converged" more than 2 sigma off (or a misfit, where the fit test sees the
    interference and weighs it against the noise alone). A Hann window's sidelobes leave nothing there, and
    its weights ignore the rectangular leakage the bands carry at the record's ends: it succeeds at its noise's
    precision, where the fit test, holding that leakage against the model, made it a misfit."""
    from calib.pipeline.preparation import Prepared

    inst = CLEAN_20_DB.with_(targets=((3.0, 10 ** (-60 / 20)),), target_snr_db=40.0)
    capture = build(inst, rng=1)
    prepared = calib.prepare(capture)
    result = calib.calibrate(capture)
    assert result.success, (result.status, result.message)
    error = result.distance_m - inst.distance_m
    assert abs(error) < 3 * result.distance_std_m + SLACK_M
    assert abs(error) > 3 * result.distance_std_stat_m          # the bias is real, and the noise alone misses it
    assert prepared.leakage_m() > 0.8 * result.distance_std_sys_m
    assert calib.prepare(capture, window="hann").leakage_m() < 1e-3 * prepared.leakage_m()
    # on a Hann window the leakage sits at the record's ends, which the window's weights ignore: the fit test
    # counts the rectangular interference as the method's, and the distance keeps its noise's precision
    hann = calib.calibrate(capture, window="hann")
    assert hann.success, (hann.status, hann.message)
    assert abs(hann.distance_m - inst.distance_m) < 3 * hann.distance_std_m + SLACK_M
    assert hann.distance_std_m < 0.1 * result.distance_std_m
    monkeypatch.setattr(Prepared, "leakage_m", lambda self, fit=None: 0.0)
    bare = calib.calibrate(capture)
    assert not bare.success or abs(bare.distance_m - inst.distance_m) > 2 * bare.distance_std_m
    monkeypatch.setattr(Prepared, "interference", lambda self, fit=None, window=None: 0.0)
    assert calib.calibrate(capture, window="hann").status is calib.Status.MISFIT     # a measurable capture refused


def test_a_faint_peak_beyond_the_target_is_another_target_not_the_primary():
    """A peak 72 dB below the end face beyond the target (stray light): an air path, so a second target,
    measured at the coefficient of the strong one (the primary: the strongest target); with the hint the faint
    peak is the primary, measured with its own (large) std."""
    inst = CLEAN_20_DB.with_(targets=((6.5, 0.6), (12.0, 5e-4)), target_snr_db=40.0, primary=0)
    result = calib.calibrate(build(inst, rng=1))
    assert result.success, result.message
    assert abs(result.distance_m - 6.5) < 3 * result.distance_std_m + SLACK_M   # the strong one was used
    assert [round(t["distance_m"], 1) for t in result.targets] == [6.5, 12.0]
    faint = result.targets[1]
    assert abs(faint["distance_m"] - 12.0) < 3 * faint["distance_std_m"] + SLACK_M
    hinted = calib.calibrate(build(inst, rng=1), target_range_m=22.0)
    assert hinted.success and abs(hinted.distance_m - 12.0) < 3 * hinted.distance_std_m + SLACK_M
    assert hinted.distance_std_m > 100 * result.distance_std_m


def test_frequency_noise_too_fast_for_the_clock_says_so():
    """A 1 MHz linewidth through a 100 m reference sampled at 1 MHz: the beat's frequency jitters over the
    whole band, so no clock can follow it. The error says that (not "no beat", not "1 strong peak"); a
    channel of noise alone still reads "no beat"."""
    inst = CLEAN_20_DB.with_(linewidth_hz=1e6)
    with pytest.raises(calib.InputError, match="laser frequency noise too fast"):
        calib.calibrate(build(inst, rng=1))
    noise = build(inst, rng=1)
    noise = calib.Capture(reference=np.random.default_rng(0).standard_normal(noise.reference.size),
                          measurement=noise.measurement, fs=noise.fs, reference_delay_s=noise.reference_delay_s)
    with pytest.raises(calib.InputError, match="no beat above its noise floor"):
        calib.calibrate(noise)


@pytest.mark.parametrize("window", ["rectangular", "hann"])
def test_no_resampler_images_near_nyquist(window):
    """A k-clock beat up to 0.49 fs (raw over resampled rate 1.2, noise-free: nothing hides an image): the
    spectrum holds the four reflections, and anything else the detector finds above the numerical floor lies
    90 dB below the strongest (the cubic interpolation's own residue, far below any ADC's floor)."""
    case = next(c for c in IMPERFECTIONS if c.name.startswith("k-clock at 0.49 fs"))
    prepared = calib.prepare(build(case.instrument), window=window)
    top = max(p.amplitude for p in prepared.peaks)
    strong = [p for p in prepared.peaks if p.amplitude > top * 10 ** (-90 / 20)]
    ranges = [p.frequency * prepared.range_per_cycle_m for p in strong]
    assert np.allclose(ranges, [0.5, 1.5, 10.0, 16.5], atol=1e-3), ranges


def test_a_stored_synthetic_clock_on_an_end_face_that_drifted_is_flagged():
    """Calibrated on a tone of an end face (synthetic clock), then measured on a capture whose reference
    drifts by 1e-6 per second: the stored clock no longer fits, and the measurement says so."""
    from calib.calibration.calfile import Calibration

    capture = build(CLEAN_20_DB, rng=1)
    result = calib.calibrate(capture)
    assert result.clock == "synthetic" and result.success
    calibration = Calibration.from_result(result, capture)
    same = calibration.apply(build(CLEAN_20_DB, rng=2))
    assert same.status is calib.Status.CONVERGED
    drifted = calibration.apply(build(CLEAN_20_DB.with_(drift_per_s=1e-6), rng=2))
    assert drifted.status is calib.Status.CLOCK and not drifted.success and "--clock auto" in drifted.message
    assert drifted.clock_test["chosen"] == "end-face"


def test_the_resamplers_image_of_the_target_is_no_target(monkeypatch):
    """A k-clock near the Nyquist frequency on a sweep linear in time (1.31 raw samples per point): the cubic
    interpolant and the box leave an image of the target at 47.4 m, 86 dB below the strongest peak, a tone
    where the sweep is linear. Its place and level are the resampler's (within 3 dB of the prediction): it is
    listed as the target's image and takes no part. Without the image model it is the "target", the real
    target the end face, and the result "converged" 24 m off at a 3.4 um std."""
    from calib.pipeline import peaks

    inst = Instrument(fs_hz=5.5e5, mu_hz_per_s=(6.3e11,))
    capture = build(inst, rng=1)
    result = calib.calibrate(capture)
    assert result.success and abs(result.distance_m - inst.distance_m) < 0.1e-6
    image, = [p for p in result.peaks if p.get("role") == "image"]
    assert image["range_m"] == pytest.approx(47.36, abs=0.01) and image["image_order"] == 1
    assert image["image_of_m"] == pytest.approx(16.5, abs=1e-3)
    assert abs(image["level_db"] - image["image_predicted_db"]) < 3.0
    monkeypatch.setattr(peaks, "resampler_images", lambda *args, **kwargs: {})
    blind = calib.calibrate(capture)
    assert blind.success and abs(blind.distance_m - inst.distance_m) > 1.0


def test_a_mode_hop_is_found_in_the_reference_phase_and_the_record_cut_before_it(monkeypatch):
    """A 1 GHz hop of the laser late in the sweep: a step of the reference phase far beyond its noise, found
    where it is; the record is calibrated on its part before the hop, right within its std. Without the search
    for hops the same capture is "converged", metres off (the compensated target stays nearly a tone)."""
    from calib.pipeline import reference

    inst = CLEAN_20_DB.with_(mode_hops=((1.6, 1e9),))
    capture = build(inst, rng=1)
    result = calib.calibrate(capture)
    assert result.success and abs(result.distance_m - inst.distance_m) < 3 * result.distance_std_m + SLACK_M
    assert [round(h["time_s"], 3) for h in result.reference_hops] == [1.6]
    assert result.reference_hops[0]["sigmas"] > 50
    monkeypatch.setattr(reference, "phase_steps", lambda phase, bridged=(), flat=None: [])
    blind = calib.calibrate(capture)
    assert blind.success and abs(blind.distance_m - inst.distance_m) > 100 * blind.distance_std_m


def test_where_the_clock_runs_is_in_the_result():
    """A mode hop at 1.6 s of a 2 s record: the clock runs 0-1.6 s, 80 % of it, and the result and its summary
    say so; a clean record's clock runs through."""
    result = calib.calibrate(build(CLEAN_20_DB.with_(mode_hops=((1.6, 1e9),)), rng=1))
    extent = result.reference_extent
    assert extent["start_s"] == pytest.approx(0.0, abs=1e-3) and extent["stop_s"] == pytest.approx(1.6, abs=1e-3)
    assert extent["record_s"] == 2.0 and extent["kept_fraction"] == pytest.approx(0.8, abs=1e-3)
    assert "clock        0-1.6 s of the record's 2 s (80 %), cut before a mode hop at 1.6 s" in result.summary()
    clean = calib.calibrate(build(CLEAN_20_DB, rng=1)).reference_extent
    assert clean["kept_fraction"] == pytest.approx(1.0, abs=1e-6)


def test_a_mode_hop_early_in_the_sweep_leaves_the_part_before_it_saying_so():
    """A hop at 0.4 s of a 2 s sweep: the part before it is calibrated (a fifth of the clock: a measurable
    capture is not refused), and the hop's row says that a later part is longer and how to calibrate it. The
    result is right within its std, or its status says why not."""
    inst = CLEAN_20_DB.with_(mode_hops=((0.4, 1e9),))
    result = calib.calibrate(build(inst, rng=1))
    hop = result.reference_hops[0]
    assert round(hop["time_s"], 3) == 0.4 and 0.15 < hop["kept_fraction"] < 0.25
    assert "a later part is longer" in hop["note"]
    if result.success:
        assert abs(result.distance_m - inst.distance_m) < 3 * result.distance_std_m + SLACK_M


def test_no_hops_in_a_noisy_reference_or_a_broad_laser():
    """The hop search's false alarms: none in references at 3 and 10 dB per sample, nor with a 700 kHz laser."""
    from calib.pipeline.reference import reference_phase

    for inst in (CLEAN_20_DB.with_(reference_snr_db=10.0), CLEAN_20_DB.with_(reference_snr_db=3.0),
                 CLEAN_20_DB.with_(linewidth_hz=7e5)):
        capture = build(inst, rng=2)
        assert reference_phase(np.asarray(capture.reference, float), capture.fs).hops == ()


def test_a_target_moving_at_10_um_per_s_is_a_misfit_and_without_the_test_it_is_millimetres_off(monkeypatch):
    """The Doppler term of a target at 10 um/s on an accelerating sweep is a chirp no dispersion gives: the
    coefficient absorbs its quadratic part (2x off), the rest stays in the compensated target, which the fit
    test finds (its bias bound beyond twice the std). Without the test: "converged", millimetres off."""
    from calib.pipeline import fit

    inst = CLEAN_20_DB.with_(velocity_m_per_s=1e-5)
    capture = build(inst, rng=1)
    result = calib.calibrate(capture)
    assert result.status is calib.Status.MISFIT and result.fit_test["misfit"]
    assert result.fit_test["bias_bound_m"] > fit.MISFIT_SIGMAS * result.distance_std_stat_m
    # what remains is said: the phase ripples, the amplitude does not (a chirp, not a beat)
    assert "a chirp no dispersion gives remains" in result.message and "a beat" not in result.message
    assert result.fit_test["amplitude_rms"] < 0.1 * result.fit_test["phase_rms_rad"]
    # the FWHM criterion's optimum is off the amplitude's by ~5 um here: that shift is no cover for the misfit
    # (the test is made at the amplitude criterion's optimum, weighed against the noise); it was "converged" 3 mm off
    fwhm = calib.calibrate(capture, criterion="fwhm")
    assert fwhm.status is calib.Status.MISFIT and fwhm.fit_test["at"] == "the amplitude criterion's optimum"
    monkeypatch.setattr(fit, "BIAS_PER_BIN", 0.0)
    blind = calib.calibrate(capture)
    assert blind.success and abs(blind.distance_m - inst.distance_m) > 1e-3


def test_a_second_reflection_within_the_resolution_is_a_misfit_that_says_so():
    """A second reflector a bin (0.11 mm) behind the target, a third of its amplitude: one peak in the spectrum,
    but the compensated target beats with it, its amplitude rippling as much as its phase: a misfit whose message
    names a second reflection (not a moving target). Nearer still (a third of a bin) the beat is too slow to
    show in the test's bins: docs/hard-cases.md says what it costs."""
    inst = CLEAN_20_DB.with_(targets=((6.5, 0.6), (6.5 + 1.09e-4, 0.2)))
    result = calib.calibrate(build(inst, rng=1))
    assert result.status is calib.Status.MISFIT
    assert "a beat: a second reflection" in result.message and "a chirp no dispersion" not in result.message
    ripple = result.fit_test
    assert 0.5 < ripple["amplitude_rms"] / ripple["phase_rms_rad"] < 2


def test_the_ripples_of_a_chirp_and_of_a_beat():
    """Closed forms: a phase of c P3(x) (Legendre) ripples the phase by c sqrt(1/7) rms and not the amplitude; a
    second tone of relative amplitude b at m cycles over the record ripples each by b / sqrt(2)."""
    from calib.pipeline.fit import ripples

    n = 20000
    x = np.linspace(-1, 1, n)
    core = slice(n // 16, n - n // 16)
    cubic = 0.01 * (2.5 * x**3 - 1.5 * x)
    phase, amplitude = ripples(np.exp(1j * cubic))
    expected = np.sqrt(np.mean((cubic[core] - np.polyval(np.polyfit(x[core], cubic[core], 2), x[core])) ** 2))
    assert phase == pytest.approx(expected, rel=1e-3) and amplitude < 1e-9
    beat = 1 + 0.01 * np.exp(2j * np.pi * 7 * (x + 1) / 2)
    phase, amplitude = ripples(beat)
    assert phase == pytest.approx(0.01 / np.sqrt(2), rel=0.05) and amplitude == pytest.approx(0.01 / np.sqrt(2), rel=0.05)


def test_a_target_smeared_by_motion_is_detected_and_without_the_smallest_of_floor_it_is_metres_off(monkeypatch):
    """At 1 mm/s the target smears over 6 cm (700 bins): its own block's median is the smear, but the lowest
    floor around it is the noise's, so it is detected, taken as the target, and fails the fit test. With each
    block's own median as the floor it vanishes from the peaks (the end face was then taken for the target:
    "converged", metres off; the chirps' own test now flags that choice as ambiguous)."""
    from calib.pipeline import peaks

    inst = CLEAN_20_DB.with_(velocity_m_per_s=1e-3)
    capture = build(inst, rng=1)
    result = calib.calibrate(capture)
    assert not result.success
    assert any(p.get("role") == "target" and 16.7 < p["range_m"] < 16.9 for p in result.peaks)
    monkeypatch.setattr(peaks, "FLOOR_NEIGHBOURS", 0)
    blind = calib.calibrate(capture)
    assert not any(16.7 < p.get("range_m", 0.0) < 16.9 for p in blind.peaks)
    assert not (blind.success and abs(blind.distance_m - inst.distance_m) < 1.0)


def test_a_drift_during_a_linear_sweep_is_hidden_and_moves_the_coefficient_as_physics_says():
    """What no single sweep can see (docs/model.md, section 8): a target drifting at v during a linear sweep adds
    the Doppler shift v nu0 / mu to its range and the chirp of its range's change, ``pi v n**2 / (c tau_ref**2
    mu)``, the shape of the air path's dispersion term: the coefficient comes out lower by ``v / (2 R tau_ref
    mu)``, 1.6 % per um/s here, within its std of that, and the fit test passes."""
    for v in (1e-6, -2e-6):
        inst = CLEAN_20_DB.with_(mu_hz_per_s=(6.3e11, 0.0, 0.0), velocity_m_per_s=v)
        result = calib.calibrate(build(inst, rng=1))
        assert result.success and result.fit_test["p_value"] > 1e-4
        implied = inst.coefficient - v / (2 * inst.distance_m * inst.tau_ref_s * 6.3e11)
        assert abs(result.coefficient - implied) < 3 * result.coefficient_std, (v, result.coefficient, implied)
        assert abs(result.coefficient - inst.coefficient) > 10 * result.coefficient_std


def test_the_fit_test_rarely_fails_a_capture_the_model_explains():
    """Clean captures at 20 dB and -30 dB per sample (noise far above the method's floor): the statistic is
    chi-squared with 16 degrees of freedom, no p-value below the false-alarm probability."""
    from calib.pipeline import fit

    stats = []
    for snr, seed in [(20.0, 1), (20.0, 2), (-30.0, 1), (-30.0, 2), (-30.0, 4), (-30.0, 5)]:
        result = calib.calibrate(build(CLEAN_20_DB.with_(target_snr_db=snr), rng=seed))
        assert result.success and result.fit_test["dof"] == 16
        assert result.fit_test["p_value"] > fit.MISFIT_PROBABILITY, (snr, seed, result.fit_test)
        stats.append(result.fit_test["statistic"])
    assert 4 < np.median(stats[2:]) < 40          # the noise-dominated ones: around the degrees of freedom


def test_a_fade_the_noise_swallows_is_bridged():
    """The reference fading to 3 % and 5 % at 10 dB per sample: its phase is lost in the noise there (the phase
    floor says so), and was refused as a dropout. It is bridged: the sweep's phase either side carries the
    turns across (:func:`calib.pipeline.reference.bridge_phase`), the result is right at the precision of the
    same capture without the fades, the bridges are listed and their cost is in the systematic part. A mode
    hop during a fade leaves no whole number of turns across it: refused, saying so."""
    from calib.pipeline.preparation import prepare

    steady = CLEAN_20_DB.with_(reference_snr_db=10.0)
    inst = steady.with_(fading=((0.5, 0.02, 0.03), (1.4, 0.03, 0.05)))
    capture = build(inst, rng=1)
    result = calib.calibrate(capture)
    assert result.success, result.message
    assert abs(result.distance_m - inst.distance_m) < 3 * result.distance_std_m + SLACK_M
    assert result.distance_std_m < 1.5 * calib.calibrate(build(steady, rng=1)).distance_std_m
    assert [round(b["start_s"], 1) for b in result.reference_bridges] == [0.5, 1.4]
    assert all(b["slip_probability"] < 1e-6 and b["std_rad"] < 0.05 for b in result.reference_bridges)
    bridge = prepare(capture).bridge_m()
    assert 0 < bridge <= result.distance_std_sys_m
    from calib.calibration.records import calibrate_record        # the command line's default: sweeps found

    record = calibrate_record(capture)          # a fade, not a fly-back: the measurement stays lit
    assert record.success and record.distance_m == result.distance_m
    hopped = steady.with_(fading=((0.5, 0.02, 0.03),), mode_hops=((0.5, 20e6),))
    with pytest.raises(calib.InputError, match="drops out between 0.4.*stepped it during the fade"):
        calib.calibrate(build(hopped, rng=1))


def test_a_known_channel_skew_is_taken_out_and_kept_in_the_calibration_file(tmp_path):
    """30 samples of skew chirp the end face on this accelerating sweep: the end-face clock is chosen, at
    about ten times the clean capture's std. With ``channel_skew_s`` the measurement is read that much later:
    the end face is a tone again (synthetic clock), the std the clean capture's, right within it; the
    calibration file keeps the skew and measures a new capture with it."""
    from calib.calibration.calfile import Calibration

    inst = CLEAN_20_DB.with_(skew_s=30e-6)
    capture = build(inst, rng=1)
    clean = calib.calibrate(build(CLEAN_20_DB, rng=1))
    skewed = calib.calibrate(capture)
    corrected = calib.calibrate(capture, channel_skew_s=30e-6)
    assert skewed.clock == "end-face" and skewed.distance_std_m > 3 * clean.distance_std_m
    assert corrected.success and corrected.clock == "synthetic"
    assert corrected.distance_std_m < 1.5 * clean.distance_std_m
    assert abs(corrected.distance_m - inst.distance_m) < 3 * corrected.distance_std_m + SLACK_M
    path = Calibration.from_result(corrected, capture, channel_skew_s=30e-6).save(tmp_path / "skew.json")
    stored = Calibration.load(path)
    assert stored.channel_skew_s == 30e-6
    measured = stored.apply(build(inst, rng=2))
    assert measured.success and abs(measured.distance_m - inst.distance_m) < 3 * measured.distance_std_m + SLACK_M
    with pytest.raises(calib.InputError, match="channel skew"):
        calib.calibrate(capture, channel_skew_s=1.0)


def test_a_prior_alone_does_not_decide_the_end_face_and_the_peak_map_settles_it(monkeypatch):
    """Two strong targets 2 m and 6.5 m beyond the end face on a fibre of 1 ps^2/km: the chirps are too weak
    to tell the nearer target from the end face, and the prior (one air path) takes it for the end face at a
    posterior of 0.998: 2 m off. The chirps alone give that choice a third: ambiguous, naming the options.
    A calibration of the instrument made with the hint keeps its peak map; matched first, it settles the
    next capture. Without the chirps' own test the same capture is "converged", metres off."""
    from calib.calibration.calfile import Calibration
    from calib.pipeline import peaks

    inst = CLEAN_20_DB.with_(beta2_s2_per_m=1e-27, targets=((6.5, 0.6), (2.0, 0.5)), primary=0)
    capture = build(inst, rng=1)
    result = calib.calibrate(capture)
    assert result.status is calib.Status.AMBIGUOUS and "--peak-map" in result.message
    row = next(p for p in result.peaks if p.get("role") == "assignment")
    assert row["probability"] > 0.99 > row["data_probability"]
    hinted = calib.calibrate(capture, fiber_range_m=10.0)
    assert hinted.success and abs(hinted.distance_m - inst.distance_m) < 3 * hinted.distance_std_m + SLACK_M
    stored = Calibration.from_result(hinted, capture)
    again = calib.calibrate(build(inst, rng=2), peak_map=stored.peak_map_pairs())
    assert again.success and abs(again.distance_m - inst.distance_m) < 3 * again.distance_std_m + SLACK_M
    assert next(p for p in again.peaks if p.get("role") == "peak-map")["matched"]
    monkeypatch.setattr(peaks, "posterior_probabilities",
                        lambda assignments, prior=True, _real=peaks.posterior_probabilities: _real(assignments))
    blind = calib.calibrate(capture)
    assert blind.success and abs(blind.distance_m - inst.distance_m) > 1.0
