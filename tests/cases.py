"""The hard cases and the wrong inputs, in one table (like optimistix's tests/helpers.py).

Each hard case is valid data that must come out right: a scene (or a capture
built from one), the calibration's options, and what "right" means: a
tolerance on the coefficient and the distance, or an expected status. Each
wrong input must be refused with a message that names the problem.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

import calib
from calib import Status
from calib.sim.scene import Noise, Reference, Reflector, Sweep

TABLE1 = calib.preset("paper-table1")


def base(**changes):
    """The paper's Table-1 scene at 1 MHz (the same reference-resampled record, 8x fewer raw samples)."""
    return TABLE1.replace(**{"fs_hz": 1.0e6, **changes})


def with_sweep(scene, **changes):
    return scene.replace(sweep=Sweep(**{**scene.sweep.__dict__, **changes}))


def with_reference(scene, **changes):
    return scene.replace(reference=Reference(**{**scene.reference.__dict__, **changes}))


def with_reflectors(scene, *reflectors):
    return scene.replace(reflectors=tuple(reflectors))


FIBRE = (Reflector("leakage", 0.5, 0.3), Reflector("port", 1.5, 0.4), Reflector("end-face", 10.0, 1.0))


@dataclass(frozen=True)
class Case:
    """One hard case.

    ``k_rel`` / ``distance_m``: absolute tolerances (relative for k), or
    ``sigmas``: the truth within that many stated standard deviations (noisy
    cases). ``status``: the expected status, or a tuple of acceptable ones (``None``: any success).
    ``distances``: the air ranges of all targets, for several-target scenes.
    """

    name: str
    scene: Callable[[], Any]
    k_rel: float | None = 0.01
    distance_m: float | None = 1e-6
    sigmas: float | None = None
    status: Status | tuple[Status, ...] | None = None
    options: dict = field(default_factory=dict)
    capture: Callable[[Any], Any] | None = None   # turns the simulated capture into the one calibrated
    strategies: tuple[str, ...] = ("sweep", "brent", "nlopt", "optimistix")
    seed: int = 7


def _raw_counts(capture):
    """int16 DAQ counts with a scale, DC offsets, and a few clipped samples: the ADC's full scale lies at the
    measurement's 40th highest sample, so the 40 above it read the top code (clipping lowers a sample; setting
    the 40 highest to the top code instead, as this case once did, adds impulses of a fifth of the full scale,
    whose features 93 dB down the detector sees)."""
    scale = 2.6 / 32767
    reference = np.round(capture.reference / scale * 0.9 + 1200).astype(np.int16)
    counts = capture.measurement / scale * 0.9 + 800
    top = np.sort(counts)[-40]
    measurement = np.round(np.minimum(counts, top) * (32767 / top)).astype(np.int16)   # clip the 40 highest
    return calib.Capture(reference=reference, measurement=measurement, fs=capture.fs,
                         reference_delay_s=capture.reference_delay_s, measurement_scale=scale / 0.9 * top / 32767)


def _float32(capture):
    return calib.Capture(reference=capture.reference.astype(np.float32) + np.float32(0.3),
                         measurement=capture.measurement.astype(np.float32) - np.float32(0.2),
                         fs=capture.fs, reference_delay_s=capture.reference_delay_s)


HARD_CASES = [
    Case("weak target, 30 dB below the end face",
         lambda: with_reflectors(base(), *FIBRE, Reflector("target", 6.5, 10 ** (-30 / 20)))),
    Case("target at 0 dB per sample", lambda: base(noise=Noise(measurement_snr_db=0.0)), sigmas=4.0,
         k_rel=None, distance_m=None),
    Case("target at -10 dB per sample", lambda: base(noise=Noise(measurement_snr_db=-10.0)), sigmas=4.0,
         k_rel=None, distance_m=None),
    Case("noisy reference, 10 dB per sample", lambda: base(noise=Noise(reference_snr_db=10.0)), sigmas=4.0,
         k_rel=None, distance_m=None),
    # no dispersion: no chirp tells the end face from a target, the prior's guess (one target) is taken but the
    # result is ambiguous; the hint (or the instrument's stored peak map) settles it
    Case("no dispersion (beta2 = 0)", lambda: with_reference(base(), beta2_s2_per_m=0.0), sigmas=4.0,
         k_rel=None, distance_m=1e-6, status=Status.AMBIGUOUS),
    Case("no dispersion, the end face hinted", lambda: with_reference(base(), beta2_s2_per_m=0.0), sigmas=4.0,
         k_rel=None, distance_m=1e-6, options={"fiber_range_m": 10.0}),
    # 10x the dispersion makes k2 = 2 k**2 matter (0.03 rad over the record): the one-coefficient model carries it
    Case("strong dispersion, 10x the paper's coefficient", lambda: with_reference(base(), beta2_s2_per_m=230e-27),
         distance_m=0.1e-6),
    Case("long reference, c tau_ref = 400 m", lambda: with_reference(base(fs_hz=4.0e6),
                                                                     tau_ref_s=4 * TABLE1.reference.tau_ref_s)),
    Case("down-sweep (negative coefficient)", lambda: with_sweep(base(), direction="down")),
    Case("sweep starting almost at rest", lambda: with_sweep(base(), mu_hz_per_s=(3e9, 6.3e11))),
    Case("strong nonlinearity, speed 5x across the sweep",
         lambda: with_sweep(base(fs_hz=2.0e6), mu_hz_per_s=(3e11, 0.0, 3e11))),
    # 2 cm of air chirp the target too little to tell it from the end face: ambiguous unless hinted (the case is
    # about the bands, so it is hinted)
    Case("target close behind the end face (bands nearly touch)",
         lambda: with_reflectors(base(), *FIBRE, Reflector("target", 0.02, 0.6)), k_rel=0.1, distance_m=1e-7,
         options={"fiber_range_m": 10.0}),
    Case("target farther beyond the end face than its range",
         lambda: with_reflectors(base(), *FIBRE, Reflector("target", 25.0, 0.6))),
    Case("target farther, denser synthetic clock",
         lambda: with_reflectors(base(), *FIBRE, Reflector("target", 25.0, 0.6)), options={"density": 1.0}),
    Case("target farther, the end-face clock",
         lambda: with_reflectors(base(), *FIBRE, Reflector("target", 25.0, 0.6)), options={"clock": "end-face"}),
    Case("several targets, one coefficient",
         lambda: with_reflectors(base(), *FIBRE, Reflector("target", 3.0, 0.5), Reflector("target", 6.5, 0.6),
                                 Reflector("target", 12.0, 0.4))),
    Case("third-order dispersion, two coefficients",
         lambda: with_reference(base(), beta3_s3_per_m=5e-39), strategies=("sweep", "nlopt", "optimistix")),
    Case("int16 counts with a scale, DC offsets, clipped samples", base, capture=_raw_counts),
    Case("float32 samples with DC offsets", base, capture=_float32),
    # 16 ms: 7.5e3 resampled samples, too few to place k (noise-free: the grid's best is the bound)
    Case("2**14 samples", lambda: with_sweep(base(), duration_s=2**14 / 1e6), k_rel=None, distance_m=None,
         status=(Status.FLAT, Status.EDGE), strategies=("sweep",)),
    Case("2**18 samples", lambda: with_sweep(base(), duration_s=2**18 / 1e6), k_rel=None, distance_m=None,
         sigmas=4.0, strategies=("sweep",)),
    Case("2**20 samples", lambda: with_sweep(base(), duration_s=2**20 / 1e6), k_rel=None, distance_m=None,
         sigmas=4.0, strategies=("sweep",)),
]


def _arrays(n=1 << 14):
    t = np.arange(n) / 1e6
    return {"reference": np.cos(2 * np.pi * 2e5 * t + 1e6 * t**2), "measurement": np.cos(2 * np.pi * 3e4 * t),
            "fs": 1e6, "reference_delay_s": 3.3e-7}


def _change(**changes):
    def build():
        data = _arrays()
        for key, value in changes.items():
            if value is None:
                data.pop(key)
            else:
                data[key] = value(data) if callable(value) else value
        return data
    return build


def _nan(data):
    x = data["measurement"].copy()
    x[100] = np.nan
    return x


def _dropout(data):
    """A millisecond without the reference, and its beat's sign flipped after it (half a turn): no whole number
    of turns carries the phase across, and the refusal says where. (A dropout alone is bridged:
    tests/test_realistic.py.)"""
    x = data["reference"].copy()
    x[6000:7000] = 0.0
    x[7000:] *= -1
    return x


WRONG_FILES = [  # (name, arrays for np.savez, message)
    ("NaN sample", _change(measurement=_nan), "NaN or inf"),
    ("inf sample", _change(reference=lambda d: np.where(np.arange(d["reference"].size) == 5, np.inf, d["reference"])),
     "NaN or inf"),
    ("empty channels", _change(reference=np.zeros(0), measurement=np.zeros(0)), "at least"),
    ("2-D channel", _change(reference=lambda d: d["reference"].reshape(2, -1)), "not one channel"),
    ("unequal lengths", _change(measurement=lambda d: d["measurement"][:-10]), "same length"),
    ("non-numeric dtype", _change(reference=lambda d: d["reference"].astype(str)), "real numeric"),
    ("complex dtype", _change(reference=lambda d: d["reference"].astype(complex)), "real numeric"),
    ("missing fs", _change(fs=None), "missing fs"),
    ("non-positive fs", _change(fs=0.0), "positive"),
    ("missing reference_delay_s", _change(reference_delay_s=None), "missing reference_delay_s"),
    ("negative reference_delay_s", _change(reference_delay_s=-1e-7), "positive"),
    ("flat reference", _change(reference=lambda d: np.zeros_like(d["reference"])), "flat"),
    ("reference of pure noise", _change(reference=lambda d: np.random.default_rng(1).standard_normal(d["reference"].size)),
     "no beat"),
    ("reference with a dropout", _change(reference=_dropout), "drops out"),
    ("no target (one peak)", _change(), "strong peak"),
]

WRONG_OPTIONS = [  # (name, calibrate options, message), on a valid capture
    ("hint beyond the spectrum", {"target_range_m": 80.0}, "outside the spectrum"),
    ("hint at no peak", {"fiber_range_m": 30.0}, "no peak near"),
    ("bounds that bracket nothing", {"bounds": [(2e-11, 1e-11)]}, "do not bracket"),
    ("unknown method", {"method": "simplex"}, "unknown method"),
    ("unknown algorithm", {"method": "nlopt", "algorithm": "LN_MAGIC"}, "unknown nlopt algorithm"),
    ("one-dimensional NEWUOA", {"method": "nlopt", "algorithm": "LN_NEWUOA_BOUND"}, "two or more"),
]


def true_distances(scene) -> list[float]:
    return sorted(t.range_m for t in scene.targets)


def check(case: Case, scene, result) -> None:
    """Assert that ``result`` is right for ``case`` (tolerances or status)."""
    truth_k, truth_d = scene.coefficient, true_distances(scene)
    if case.status is not None:
        expected = case.status if isinstance(case.status, tuple) else (case.status,)
        assert result.status in expected, (case.name, result.status, result.message)
    else:
        assert result.success, (case.name, result.status, result.message)
    if case.k_rel is not None:
        assert abs(result.coefficient / truth_k - 1) < case.k_rel, (case.name, result.coefficient, truth_k)
    if case.distance_m is not None:
        measured = sorted(t["distance_m"] for t in result.targets)
        assert len(measured) == len(truth_d), (case.name, measured)
        for m, t in zip(measured, truth_d):
            assert abs(m - t) < case.distance_m, (case.name, m, t)
    if result.success:      # the rule of every result, noise-free or not: right within 3 stated sigma + 50 nm
        measured = sorted(t["distance_m"] for t in result.targets)
        stds = [t["distance_std_m"] for t in sorted(result.targets, key=lambda t: t["distance_m"])]
        if len(measured) == len(truth_d):
            for m, s, t in zip(measured, stds, truth_d):
                assert abs(m - t) < 3 * s + 50e-9, (case.name, m - t, s)
    if case.sigmas is not None:
        assert abs(result.distance_m - truth_d[-1]) < case.sigmas * result.distance_std_m, (
            case.name, result.distance_m, result.distance_std_m)
        if case.k_rel is None and truth_k == 0:
            assert abs(result.coefficient) < case.sigmas * result.coefficient_std, (case.name, result.coefficient)
        elif math.isfinite(result.coefficient_std) and result.status is not Status.FLAT:
            assert abs(result.coefficient - truth_k) < case.sigmas * result.coefficient_std, (
                case.name, result.coefficient, result.coefficient_std)


# -- what a real instrument adds: captures built with plain numpy (tests/realistic.py) --------------------

from realistic import Instrument  # noqa: E402  (the builder lives beside this table)

_AT_20_DB = Instrument(target_snr_db=20.0)


@dataclass(frozen=True)
class Imperfection:
    """One departure from the ideal instrument, and what "right" means for it.

    ``inside``: the model covers it, so the result must succeed within ``within_m`` of the truth (noise-free
    captures, ``within_m`` absolute). ``harmless``: physics says it costs nothing, so the result must succeed
    with a std within twice the clean capture's. Otherwise the rule of every result: a success lies within
    3 stated sigma + 50 nm of the truth; where the method cannot be right, the status is not success.
    """

    name: str
    instrument: Instrument
    inside: bool = False
    within_m: float = 0.1e-6
    harmless: bool = False      # physically harmless: must succeed, with the clean capture's precision (2x)


IMPERFECTIONS = [
    Imperfection("clean, noise-free", Instrument(), inside=True),
    Imperfection("standard fibre's beta3, up-sweep, noise-free", Instrument(beta3_s3_per_m=1e-40), inside=True),
    Imperfection("standard fibre's beta3, down-sweep, noise-free", Instrument(beta3_s3_per_m=1e-40, direction=-1),
                 inside=True),
    Imperfection("power envelope and DC offsets, noise-free", Instrument(envelope=(0.2, -0.05), dc=(0.3, -0.2)),
                 inside=True),
    Imperfection("k-clock at 0.49 fs, noise-free (raw over resampled rate 1.2)", Instrument(fs_hz=5.5e5), inside=True),
    Imperfection("k-clock at 0.38 fs on a sweep linear in time, noise-free (the resampler's images are tones)",
                 Instrument(fs_hz=5.5e5, mu_hz_per_s=(6.3e11,)), inside=True),
    Imperfection("clean, 20 dB", _AT_20_DB),
    Imperfection("standard fibre's beta3, 20 dB, up", _AT_20_DB.with_(beta3_s3_per_m=1e-40)),
    Imperfection("standard fibre's beta3, 20 dB, down", _AT_20_DB.with_(beta3_s3_per_m=1e-40, direction=-1)),
    Imperfection("reference drift 1e-8 per s", _AT_20_DB.with_(drift_per_s=1e-8)),
    Imperfection("reference drift 1e-7 per s", _AT_20_DB.with_(drift_per_s=1e-7)),
    Imperfection("reference drift 1e-6 per s", _AT_20_DB.with_(drift_per_s=1e-6)),
    Imperfection("delay fibre beta2 +1 %", _AT_20_DB.with_(delay_beta2_s2_per_m=23e-27 * 1.01)),
    Imperfection("delay fibre beta2 +3 %", _AT_20_DB.with_(delay_beta2_s2_per_m=23e-27 * 1.03)),
    Imperfection("delay fibre of another type (5 ps^2/km)", _AT_20_DB.with_(delay_beta2_s2_per_m=5e-27)),
    Imperfection("laser linewidth 50 kHz", _AT_20_DB.with_(linewidth_hz=5e4)),
    Imperfection("laser linewidth 200 kHz", _AT_20_DB.with_(linewidth_hz=2e5)),
    Imperfection("laser linewidth 700 kHz (fast frequency noise)", _AT_20_DB.with_(linewidth_hz=7e5)),
    Imperfection("envelope and DC, 20 dB", _AT_20_DB.with_(envelope=(0.2, -0.05), dc=(0.3, -0.2))),
    Imperfection("k-clock near Nyquist (beat at 0.38 fs)", _AT_20_DB.with_(fs_hz=7.0e5)),
    Imperfection("14-bit ADC", _AT_20_DB.with_(adc_bits=14)),
    Imperfection("all at once: beta3, drift 1e-7, delay fibre +1 %, 100 kHz, envelope, 14 bits",
                 _AT_20_DB.with_(beta3_s3_per_m=1e-40, drift_per_s=1e-7, delay_beta2_s2_per_m=23e-27 * 1.01,
                                 linewidth_hz=1e5, envelope=(0.2, -0.05), dc=(0.3, -0.2), adc_bits=14)),
    # docs/model.md, section 8: more of a real bench
    Imperfection("a stray 30 dB below a target brighter than the end face, 2 m behind it",
                 _AT_20_DB.with_(targets=((6.5, 2.0), (8.5, 2.0 * 10 ** (-30 / 20))), primary=0)),
    Imperfection("a ghost (double reflection) at twice the target's air range",
                 _AT_20_DB.with_(targets=((6.5, 0.6), (13.0, 0.6 * 0.03)), primary=0)),
    Imperfection("a connector brighter than the end face", _AT_20_DB.with_(fibre_peaks=((0.5, 0.3), (1.5, 2.0)))),
    Imperfection("a weak target, 65 dB below the end face", _AT_20_DB.with_(targets=((6.5, 10 ** (-65 / 20)),))),
    Imperfection("a weak target, 75 dB below the end face", _AT_20_DB.with_(targets=((6.5, 10 ** (-75 / 20)),),
                                                                           target_snr_db=30.0)),
    # 1/f noise of 0.02 rms lies far below the white floor at the beats (tens of kHz): harmless there
    Imperfection("mains hum with harmonics and a 1/f floor", _AT_20_DB.with_(hum=(50.0, 0.3, 6), flicker_rms=0.02),
                 harmless=True),
    Imperfection("mains hum and a 1/f floor as strong as the white one at the beats",
                 _AT_20_DB.with_(hum=(50.0, 0.3, 6), flicker_rms=0.1)),
    Imperfection("strong 60 Hz hum, 20 harmonics", _AT_20_DB.with_(hum=(60.0, 3.0, 20))),
    # a sub-sample skew chirps the end face on this accelerating sweep (the clock test sees it at 20 dB): the
    # end-face clock is chosen, at a larger std; physics, not a fault
    Imperfection("channel skew of 0.3 samples", _AT_20_DB.with_(skew_s=0.3e-6)),
    Imperfection("channel skew of 3 samples", _AT_20_DB.with_(skew_s=3e-6)),
    Imperfection("channel skew of 30 samples", _AT_20_DB.with_(skew_s=30e-6)),
    Imperfection("an anti-alias filter at 0.4 fs on the measurement channel",
                 _AT_20_DB.with_(measurement_lowpass=(4, 0.4e6)), harmless=True),
    Imperfection("reference fading to 3 % and 5 % (polarisation)",
                 _AT_20_DB.with_(fading=((0.5, 0.02, 0.03), (1.4, 0.03, 0.05))), harmless=True),
    # at 10 dB per sample the fades' phase is lost in the noise: bridged from the sweep either side
    Imperfection("reference fading to 3 % and 5 % at 10 dB per sample (phase lost there)",
                 _AT_20_DB.with_(reference_snr_db=10.0, fading=((0.5, 0.02, 0.03), (1.4, 0.03, 0.05))),
                 harmless=True),
    Imperfection("a small mode hop (20 MHz) mid-sweep", _AT_20_DB.with_(mode_hops=((1.0, 20e6),))),
    Imperfection("a mode hop (1 GHz) late in the sweep", _AT_20_DB.with_(mode_hops=((1.6, 1e9),))),
    Imperfection("a large mode hop (2 GHz) mid-sweep", _AT_20_DB.with_(mode_hops=((1.0, 2e9),))),
    # a moving target: its Doppler chirp on this accelerating sweep is no dispersion's: misfit (the fit test), or at
    # 1 mm/s smeared over 6 cm, a feature the smallest-of floor still detects (docs/model.md, section 8)
    Imperfection("a target moving at 1 um/s", _AT_20_DB.with_(velocity_m_per_s=1e-6)),
    Imperfection("a target moving at 10 um/s", _AT_20_DB.with_(velocity_m_per_s=1e-5)),
    Imperfection("a target moving at 0.1 mm/s", _AT_20_DB.with_(velocity_m_per_s=1e-4)),
    Imperfection("a target moving at 1 mm/s", _AT_20_DB.with_(velocity_m_per_s=1e-3)),
    Imperfection("several at once: stray, ghost, hum, connector, skew of 2 samples",
                 _AT_20_DB.with_(targets=((6.5, 2.0), (8.5, 0.06), (13.0, 0.04)), primary=0,
                                 fibre_peaks=((0.5, 0.3), (1.5, 2.5)), hum=(50.0, 0.3, 6), skew_s=2e-6)),
]
