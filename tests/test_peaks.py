"""The roles of the peaks by a model of their chirps (calib.pipeline.peaks.choose_peaks), on peaks whose chirps
are given in closed form: a fibre path carries ``c r``, an air path ``c r + a R`` (docs/model.md, section 3)."""

import numpy as np
import pytest

from calib import InputError
from calib.pipeline.peaks import AIR_PRIOR_ODDS, ASSIGNMENT_PROBABILITY, CHIRP_MODEL_RAD, Peak, choose_peaks

RANGE_PER_CYCLE = 100.0
AIR = -4.0          # rad over the record per metre of air range (the dispersion's chirp)


def _peaks(ranges, amplitudes):
    return [Peak(int(r * 1000), r / RANGE_PER_CYCLE, a) for r, a in zip(ranges, amplitudes)]


def _chirps(ranges, end_face, std=1e-3, fibre=0.0):
    values = [fibre * r + (AIR * (r - ranges[end_face]) if i > end_face else 0.0) for i, r in enumerate(ranges)]
    return lambda i: (values[i], std)


def _choose(ranges, amplitudes, chirp, **hints):
    return choose_peaks(_peaks(ranges, amplitudes), chirp, RANGE_PER_CYCLE, hints.get("fiber"), hints.get("target"),
                        resolution_m=1e-3)


def test_a_stray_behind_a_bright_target_leaves_the_end_face_in_place():
    """The case a precision-weighted median of the chirps per metre gets wrong: the bright target's air chirp
    dominates the median, the end face then looks unlike a fibre path and the target is taken for it."""
    ranges, amplitudes = [0.5, 1.5, 10.0, 16.5, 18.5], [0.3, 0.4, 1.0, 2.0, 0.06]
    fiber, targets, primary, ambiguity, roles = _choose(ranges, amplitudes, _chirps(ranges, 2))
    assert (fiber, targets, primary, ambiguity) == (2, [3, 4], 3, "")
    assert [r["role"] for r in roles[:-1]] == ["fibre", "fibre", "end-face", "target", "target"]
    assert roles[-1]["probability"] > ASSIGNMENT_PROBABILITY
    assert roles[-1]["air_chirp_per_m"] == pytest.approx(AIR, rel=1e-3)


def test_a_drift_gives_every_fibre_path_a_chirp_per_metre():
    ranges, amplitudes = [0.5, 1.5, 10.0, 16.5], [0.3, 0.4, 1.0, 0.6]
    fiber, targets, primary, ambiguity, roles = _choose(ranges, amplitudes, _chirps(ranges, 2, fibre=0.3))
    assert (fiber, targets, primary, ambiguity) == (2, [3], 3, "")
    assert roles[-1]["fibre_chirp_per_m"] == pytest.approx(0.3, rel=1e-3)


def test_a_double_reflection_is_a_ghost_not_a_target():
    ranges, amplitudes = [0.5, 1.5, 10.0, 16.5, 23.0], [0.3, 0.4, 1.0, 0.6, 0.02]
    fiber, targets, primary, ambiguity, roles = _choose(ranges, amplitudes, _chirps(ranges, 2))
    assert (fiber, targets, primary) == (2, [3], 3)
    assert roles[4]["role"] == "ghost" and roles[4]["ghost_of_m"] == pytest.approx(16.5)


def test_without_chirps_the_prior_chooses_but_the_result_is_ambiguous():
    """No dispersion: every chirp is zero and the data cannot tell; the prior (AIR_PRIOR_ODDS per extra air
    peak) takes the end face as the last peak but one, with that posterior, but the chirps alone give each
    candidate a third: a prior is no measurement, so the result is ambiguous and names the options that settle
    it (a hint, or the instrument's stored peak map)."""
    ranges, amplitudes = [0.5, 1.5, 10.0, 16.5], [0.3, 0.4, 1.0, 0.6]
    fiber, targets, primary, ambiguity, roles = _choose(ranges, amplitudes, lambda i: (0.0, 1e-3))
    assert (fiber, targets) == (2, [3])
    assert "--fiber-range" in ambiguity and "--peak-map" in ambiguity
    expected = 1 / (1 + AIR_PRIOR_ODDS + AIR_PRIOR_ODDS**2)
    assert roles[-1]["probability"] == pytest.approx(expected, rel=1e-6)
    assert roles[-1]["data_probability"] == pytest.approx(1 / 3, rel=1e-6)
    settled = _choose(ranges, amplitudes, lambda i: (0.0, 1e-3), fiber=10.0)
    assert settled[:2] == (2, [3]) and settled[3] == ""


def test_chirps_that_cannot_decide_make_the_result_ambiguous_and_name_both():
    """The end-face candidate's chirp lies on the air line of "the end face is the port at 1.5 m", and its std
    makes "the end face is at 10 m" cost exactly the prior odds of the extra air peak: two assignments are
    equally probable (a half each), and the result says so."""
    ranges, amplitudes = [1.5, 10.0, 16.5], [0.4, 1.0, 0.6]
    on_the_other_line = AIR * 6.5 / 15 * 8.5
    std = float(np.sqrt((on_the_other_line**2 / (2 * np.log(1 / AIR_PRIOR_ODDS))) - CHIRP_MODEL_RAD**2))
    chirp = {0: (0.0, 1e-6), 1: (on_the_other_line, std), 2: (AIR * 6.5, 1e-6)}
    fiber, targets, primary, ambiguity, roles = _choose(ranges, amplitudes, chirp.__getitem__)
    assert 0.4 < roles[-1]["probability"] < 0.6
    assert "--fiber-range" in ambiguity and "1.5 m" in ambiguity and "10 m" in ambiguity, ambiguity


def test_hints_fix_the_roles_and_are_checked():
    ranges, amplitudes = [0.5, 1.5, 10.0, 16.5, 18.5], [0.3, 0.4, 1.0, 2.0, 0.06]
    fiber, targets, primary, _, _ = _choose(ranges, amplitudes, _chirps(ranges, 2), target=18.5)
    assert (fiber, primary) == (2, 4)
    fiber, targets, primary, _, _ = _choose(ranges, amplitudes, _chirps(ranges, 2), fiber=10.0)
    assert (fiber, primary) == (2, 3)
    with pytest.raises(InputError, match="end face must lie nearer"):
        _choose(ranges, amplitudes, _chirps(ranges, 2), fiber=16.5, target=10.0)
    with pytest.raises(InputError, match="no peak near"):
        _choose(ranges, amplitudes, _chirps(ranges, 2), fiber=5.0)


def test_a_peak_on_a_stronger_peaks_image_track_at_its_level_is_its_image():
    """At a constant 1.3086 raw samples per point a target at 0.165 cycles per point has its first image at
    0.165 + 1.3086 folded (0.4736) with the level image_levels gives: a peak there at that level is its image
    (order 1); the same peak 30 dB stronger, or one 20 bins off the track, is not; with no rate, none is."""
    from calib.dsp.resample import image_levels
    from calib.pipeline.peaks import resampler_images

    size, per_point = 1 << 18, np.full((1 << 18) - 1, 1.3086)
    level = float(image_levels(0.165, 1.3086, np.array([1]))[0])
    place = abs((0.165 + 1.3086 + 0.5) % 1.0 - 0.5)
    frequencies = np.array([0.1, 0.165, place, place + 20 / size])
    amplitudes = np.array([1.0, 0.5, 0.5 * level, 0.5 * level])
    found = resampler_images(frequencies, amplitudes, per_point, size=size)
    assert set(found) == {2} and found[2]["image_of"] == 1 and found[2]["order"] == 1
    assert found[2]["predicted_db"] == pytest.approx(20 * np.log10(level), abs=1e-6)
    assert resampler_images(frequencies, amplitudes * np.array([1, 1, 31.6, 1]), per_point, size=size) == {}
    assert resampler_images(frequencies, amplitudes, None, size=size) == {}


def test_an_image_takes_no_part_in_the_roles():
    """The image of a target beyond it would be the target, and the target the end face; as an image it is
    listed with its source and order, and the end face stays."""
    ranges, amplitudes = [0.5, 10.0, 16.5, 47.36], [0.3, 1.0, 0.6, 1e-4]
    chirp = _chirps([0.5, 10.0, 16.5], 1)
    values = lambda i: chirp(i) if i < 3 else (-0.0, 1e-3)
    images = {3: dict(image_of=2, order=1, predicted_db=-80.0, level_db=-75.6)}
    fiber, targets, primary, _, roles = choose_peaks(_peaks(ranges, amplitudes), values, RANGE_PER_CYCLE, None,
                                                     None, resolution_m=1e-3, images=images)
    assert (fiber, targets, primary) == (1, [2], 2)
    assert roles[3]["role"] == "image" and roles[3]["image_of_m"] == 16.5 and roles[3]["image_order"] == 1
