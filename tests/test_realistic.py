"""Captures of a real instrument that calib did not write (tests/realistic.py): right within the stated
uncertainty, or a status that says why not. The table is tests/cases.py's IMPERFECTIONS."""

import numpy as np
import pytest

import calib

from cases import IMPERFECTIONS, OPEN_IMPERFECTIONS
from realistic import build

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
    seeds = (1,) if case.inside else (1, 2)
    for seed in seeds:
        clean = calib.calibrate(build(CLEAN_20_DB, rng=seed), window=window) if case.harmless else None
        _judge(case, calib.calibrate(build(case.instrument, rng=seed), window=window), clean)


@pytest.mark.slow
@pytest.mark.parametrize("case", [pytest.param(c, id=c.name) for c in OPEN_IMPERFECTIONS])
@pytest.mark.xfail(strict=True, reason="open: a moving target's Doppler chirp is absorbed by the coefficient "
                                       "(10 um/s) or smears the target below detection (1 mm/s)")
def test_open_imperfections_are_right_or_flagged(case):
    seed = 1
    try:
        result = calib.calibrate(build(case.instrument, rng=seed))
    except calib.InputError as error:
        raise AssertionError(f"refused: {error}") from None
    clean = calib.calibrate(build(CLEAN_20_DB, rng=seed)) if case.harmless else None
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
    spectrum holds the four reflections and nothing else."""
    case = next(c for c in IMPERFECTIONS if c.name.startswith("k-clock at 0.49 fs"))
    prepared = calib.prepare(build(case.instrument), window=window)
    ranges = [p.frequency * prepared.range_per_cycle_m for p in prepared.peaks]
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


def test_a_mode_hop_is_a_misfit_and_without_the_test_it_is_metres_off(monkeypatch):
    """A 1 GHz hop of the laser late in the sweep: the compensated target is no tone (a phase departure well
    beyond the noise and material), so the status is misfit and says what remains. Without the test the same capture
    is "converged", metres off."""
    from calib.pipeline import fit

    inst = CLEAN_20_DB.with_(mode_hops=((1.6, 1e9),))
    capture = build(inst, rng=1)
    result = calib.calibrate(capture)
    assert result.status is calib.Status.MISFIT and not result.success
    assert result.fit_test["p_value"] < fit.MISFIT_PROBABILITY and result.fit_test["off_peak_fraction"] > fit.MISFIT_FRACTION
    assert "moving" in result.message and "hopped" in result.message
    monkeypatch.setattr(fit, "MISFIT_FRACTION", float("inf"))
    blind = calib.calibrate(capture)
    assert blind.success and abs(blind.distance_m - inst.distance_m) > 100 * blind.distance_std_m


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


def test_a_fade_the_noise_swallows_is_still_a_dropout():
    """The reference fading to 3 % at 10 dB per sample: its phase is lost in the noise there (the phase floor
    says so), and the record is refused, saying where."""
    inst = CLEAN_20_DB.with_(reference_snr_db=10.0, fading=((0.5, 0.02, 0.03),))
    with pytest.raises(calib.InputError, match="drops out between 0.4"):
        calib.calibrate(build(inst, rng=1))
