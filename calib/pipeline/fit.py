"""Goodness of fit: whether the compensated target is the tone the model says it is.

After compensation at the fitted coefficients the model predicts one tone on the compensated clock,
in white noise of the power ``P`` the spectrum shows near the target (docs/model.md, sections 4 and 6).
The model's claim is about phase: turned back by the fitted tone (frequency and phase), the compensated
record is real (its amplitude may vary: a power envelope, fading) and its quadrature part is noise alone,
``P / 2`` per bin on average. So the quadrature energy ``E`` at the ``M`` bins above the peak's, times
``4 / P``, is chi-squared with ``2 M`` degrees of freedom where the model holds, beyond the method's own
floor (:data:`MODEL_FLOOR`, and the other peaks' rectangular-window leakage into the target's band: the
bands are cut from the rectangular spectrum). A target the model does not explain (a Doppler chirp, a mode hop, a second
reflection unresolved from it) puts a phase departure there: its p-value is tiny, and where the departure could
move the distance by more than twice its noise std (:func:`material`) the calibration's status is ``misfit``; a
smaller significant departure enters the distance's budget (:func:`departure_std`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from calib.dsp.dtft import evaluate, local_spectrum, refine_peak

from .compensation import AirProblem, compensate, output_weights
from .objective import air_frequency, air_range

FIT_REACH_BINS = 8
"""Bins above the compensated peak's (``M``) the quadrature part is read at."""
MODEL_FLOOR = 1e-9
"""Quadrature energy at those bins, as a fraction of the peak's, that the method itself leaves on a noise-free
capture (the band-pass's ends, the clock's last fraction of a sample): at most 4e-11 over the noise-free
captures of tests/cases.py; 1e-9 is taken as known and not held against the model."""
MISFIT_PROBABILITY = 1e-4
"""False-alarm probability of the test: a capture the model explains fails it this rarely."""
BIAS_PER_BIN = 1.0
"""How far (in bins of the compensated record) a phase departure of 1 rad rms at the tested bins can move the
peak: a phase ripple of ``m`` cycles over the record and amplitude ``c`` puts ``c**2 / 4`` of the energy at bin
``m`` above the peak (the quadrature part read) and moves a least-squares frequency by ``3 c / (pi**2 m)`` bins,
so at most ``0.6 sqrt(excess)`` bins for ``m = 1``; 1 rounds it up."""


MISFIT_SIGMAS = 2.0
"""A significant departure that could move the distance by more than this many of its noise std is not the
model's target: a bias no stated std should carry (a moving target, a mode hop). A smaller one is a systematic
term of the distance's budget (:func:`departure_std`): at high SNR the test sees departures too small to matter
as a fault (end-face leakage into a weak target's band, a reference's clock jitter), not too small to count."""


def significant(record: dict[str, Any]) -> bool:
    """Whether the fit test's p-value is below :data:`MISFIT_PROBABILITY`."""
    return bool(record.get("p_value", 1.0) < MISFIT_PROBABILITY)


def departure_std(record: dict[str, Any]) -> float:
    """The distance's systematic term for a significant departure: its bound ``bias_bound_m``
    (:func:`fit_test`); 0 where the test passes."""
    return float(record.get("bias_bound_m", 0.0)) if significant(record) else 0.0


def material(record: dict[str, Any], distance_std_m: float) -> bool:
    """Whether a fit test's departure makes a misfit of a result whose noise std is ``distance_std_m``:
    significant and able to move the distance by more than :data:`MISFIT_SIGMAS` of it."""
    return significant(record) and not record.get("bias_bound_m", 0.0) <= MISFIT_SIGMAS * distance_std_m


def chi2_sf_even(x: float, dof: int) -> float:
    """Survival function of chi-squared with an even number of degrees of freedom (closed form, as a Poisson
    sum: ``exp(-x/2) sum_{i < dof/2} (x/2)**i / i!``); no scipy.stats at import."""
    if not math.isfinite(x):
        return 0.0
    half, term, total = x / 2, 1.0, 1.0
    for i in range(1, dof // 2):
        term *= half / i
        total += term
    return min(1.0, math.exp(-half) * total) if half < 700 else 0.0


@dataclass(frozen=True)
class FitTest:
    """The test's figures.

    Attributes
    ----------
    statistic : float
        ``4 (E - floor A**2) / P``: the quadrature energy ``E`` beyond the method's floor, over the noise.
    dof : int
        ``2 M``.
    p_value : float
        Probability of a statistic as large where the model holds.
    off_peak_fraction : float
        ``E / A**2``: the quadrature energy at those bins, as a share of the peak's.
    expected_fraction : float
        What noise and the floor put there: ``(M P / 2 + floor A**2) / A**2``.
    bias_bound_m : float
        How far the departure beyond ``expected_fraction`` could move the distance: ``BIAS_PER_BIN`` times the
        square root of that excess, in bins of the compensated record (m of air range).
    phase_rms_rad, amplitude_rms : float
        What remains, by kind (:func:`ripples`): the turned record's phase (rad) and relative amplitude
        ripples beyond their smooth parts and the noise. A chirp no dispersion gives (a moving target's
        Doppler chirp) ripples the phase alone; a second tone within the resolution (an unresolved
        reflection) beats with the target, rippling both alike.
    """

    statistic: float
    dof: int
    p_value: float
    off_peak_fraction: float
    expected_fraction: float
    bias_bound_m: float
    phase_rms_rad: float = 0.0
    amplitude_rms: float = 0.0

    def record(self) -> dict[str, Any]:
        """The figures as a JSON-ready dict, the false-alarm probability beside them."""
        return dict(asdict(self), false_alarm=MISFIT_PROBABILITY)


def fit_test(problem: AirProblem, noise_power: float, k: float, k2: float, distance_m: float, *,
             interference: float = 0.0) -> FitTest:
    """The goodness of fit of the compensated target at ``(k, k2)``, its peak near air range ``distance_m``.

    ``noise_power`` is ``P`` near the target (:attr:`calib.pipeline.preparation.Target.noise_power`).
    ``interference``: the relative amplitude of the other peaks' rectangular-window sidelobes at the target
    (:meth:`calib.pipeline.preparation.Prepared.interference`), which the bands carry whatever the window: its
    energy, ``interference**2`` of the peak's, is the method's, not held against the model (what it does to
    the distance is in the budget, :meth:`calib.pipeline.preparation.Prepared.leakage_m`).
    """
    output, step = compensate(problem, k, k2)
    count = int(output.shape[0])
    weights = output_weights(count, "rectangular")
    spec = local_spectrum(output, 0.0, (FIT_REACH_BINS + 2) / count, weights=weights)
    guess = float(air_frequency(problem, distance_m, float(step)))
    guess = guess if math.isfinite(guess) else 0.0
    peak, _ = refine_peak(spec, guess, 0.125 / count, points=17)
    tone = complex(evaluate(spec, peak))
    n = np.arange(count)
    turned = np.asarray(output) * np.exp(-1j * (2 * math.pi * float(peak) * n + np.angle(tone)))
    quadrature = local_spectrum(1j * turned.imag, 0.0, (FIT_REACH_BINS + 1) / count, weights=weights)
    power = np.abs(evaluate(quadrature, np.arange(1, FIT_REACH_BINS + 1) / count)) ** 2
    top = abs(tone) ** 2
    off = float(power.sum())
    dof = 2 * FIT_REACH_BINS
    floor = MODEL_FLOOR + interference**2
    statistic = 4 * max(off - floor * top, 0.0) / noise_power if noise_power > 0 else math.inf
    p_value = chi2_sf_even(statistic, dof)
    fraction = off / top if top > 0 else math.inf
    expected = (FIT_REACH_BINS * noise_power / 2 + floor * top) / top if top > 0 else math.inf
    bin_m = abs(float(air_range(problem, 1.0 / count, float(step)) - air_range(problem, 0.0, float(step))))
    bias = BIAS_PER_BIN * math.sqrt(max(fraction - expected, 0.0)) * bin_m if math.isfinite(fraction) else math.inf
    phase_rms, amplitude_rms = ripples(turned)
    return FitTest(statistic=float(statistic), dof=dof, p_value=p_value, off_peak_fraction=float(fraction),
                   expected_fraction=float(expected), bias_bound_m=float(bias), phase_rms_rad=phase_rms,
                   amplitude_rms=amplitude_rms)


RIPPLE_DEGREE = 2
"""The smooth part of the turned record's phase and amplitude that :func:`ripples` takes out: the line the tone
leaves (and the quadratic its coefficient leaves at a grid's point); for the amplitude, a power envelope's."""
RIPPLE_LAG = 8
"""Samples apart of the differences :func:`ripples` reads the noise from (beyond the compensated record's
oversampling, so that the noise in them is independent)."""


def ripples(turned: np.ndarray) -> tuple[float, float]:
    """The phase (rad) and relative amplitude ripples of ``turned`` (the compensated record turned back by its
    tone) beyond the noise: each one's rms about its least-squares polynomial of degree :data:`RIPPLE_DEGREE`
    (weighted by the power), less the noise's (half the mean square of differences :data:`RIPPLE_LAG` samples
    apart), in quadrature. All but the sixteenth at each end count (the band-pass's transients droop the
    amplitude there by ~1 %)."""
    turned = turned[turned.size // 16: turned.size - turned.size // 16]
    amplitude = np.abs(turned)
    weights = amplitude**2
    if turned.size <= 4 * RIPPLE_LAG or not weights.sum() > 0:
        return 0.0, 0.0
    x = np.linspace(-1.0, 1.0, turned.size)
    root = np.sqrt(weights)
    basis = np.vander(x, RIPPLE_DEGREE + 1) * root[:, None]

    def excess(values: np.ndarray) -> float:
        coef, *_ = np.linalg.lstsq(basis, values * root, rcond=None)
        ripple = float(np.sum((values * root - basis @ coef) ** 2) / weights.sum())
        steps = values[RIPPLE_LAG:] - values[:-RIPPLE_LAG]
        noise = float(np.sum(weights[RIPPLE_LAG:] * steps**2) / weights[RIPPLE_LAG:].sum()) / 2
        return math.sqrt(max(ripple - noise, 0.0))

    level = float(np.sum(weights * amplitude) / weights.sum())
    return excess(np.unwrap(np.angle(turned))), excess(amplitude / level) if level > 0 else 0.0


def describe(record: dict[str, Any]) -> str:
    """What a misfit's message says, from :meth:`FitTest.record`."""
    return (f"a phase departure of {100 * record['off_peak_fraction']:.3g} % of the compensated target's energy "
            f"remains, where noise and the method leave {100 * record['expected_fraction']:.2g} % (chi-squared "
            f"{record['statistic']:.4g} with {record['dof']} degrees of freedom, p = {record['p_value']:.2g}), "
            f"enough to move the distance by up to {record['bias_bound_m'] * 1e6:.3g} um: {remains(record)}")


PHASE_ALONE = 0.5
"""A departure is the phase's alone where the amplitude's ripple beyond the noise is less than this share of the
phase's (a beat of two tones ripples both alike)."""


def remains(record: dict[str, Any]) -> str:
    """What a misfit's departure is, by kind (:func:`ripples`): the phase's alone, or a beat."""
    phase, amplitude = record.get("phase_rms_rad", 0.0), record.get("amplitude_rms", 0.0)
    if amplitude < PHASE_ALONE * phase:
        return (f"the compensated target's phase ripples by {phase:.2g} rad rms beyond a line and the noise, its "
                f"amplitude by {amplitude:.2g} rms only: a chirp no dispersion gives remains: the target may be "
                "moving (a Doppler chirp on a nonlinear sweep), or the laser hopped (reference_hops)")
    return (f"the compensated target's amplitude ripples with its phase ({amplitude:.2g} rms against "
            f"{phase:.2g} rad rms beyond the noise): a beat: a second reflection lies within the resolution of "
            "the target, or it vibrates")
