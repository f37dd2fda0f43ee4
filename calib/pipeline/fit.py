"""Goodness of fit: whether the compensated target is the tone the model says it is.

After compensation at the fitted coefficients the model predicts one tone on the compensated clock,
in white noise of the power ``P`` the spectrum shows near the target (docs/model.md, sections 4 and 6).
The model's claim is about phase: turned back by the fitted tone (frequency and phase), the compensated
record is real (its amplitude may vary: a power envelope, fading) and its quadrature part is noise alone,
``P / 2`` per bin on average. So the quadrature energy ``E`` at the ``M`` bins above the peak's, times
``4 / P``, is chi-squared with ``2 M`` degrees of freedom where the model holds, beyond the method's own
floor (:data:`MODEL_FLOOR`). A target the model does not explain (a Doppler chirp, a mode hop, a second
reflection unresolved from it) puts a phase departure there: its p-value is tiny, and where the departure is
material (:data:`MISFIT_FRACTION`) the calibration's status is ``misfit``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from calib.dsp.dtft import evaluate, local_spectrum, refine_peak

from .compensation import AirProblem, compensate, output_weights
from .objective import air_frequency

FIT_REACH_BINS = 8
"""Bins above the compensated peak's (``M``) the quadrature part is read at."""
MODEL_FLOOR = 1e-9
"""Quadrature energy at those bins, as a fraction of the peak's, that the method itself leaves on a noise-free
capture (the band-pass's ends, the clock's last fraction of a sample): at most 4e-11 over the noise-free
captures of tests/cases.py; 1e-9 is taken as known and not held against the model."""
MISFIT_PROBABILITY = 1e-4
"""False-alarm probability of the test: a capture the model explains fails it this rarely."""
MISFIT_FRACTION = 1e-3
"""Materiality: a capture fails the test (significance) and is a misfit only where the quadrature energy beyond
what noise and the floor explain exceeds this fraction of the peak's. At high SNR the test sees departures far too
small to move the peak (end-face leakage into a weak target's band, a reference's clock jitter, a skew of a few
samples: 1e-8 to 1e-4 of the peak's energy in tests/cases.py), while a target the model does not explain loses a
large share of its energy to them (a mode hop: 15 to 30 %; a target at 0.1 mm/s: 40 %)."""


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
    misfit : bool
        ``p_value < MISFIT_PROBABILITY`` and the excess over ``expected_fraction`` above :data:`MISFIT_FRACTION`.
    """

    statistic: float
    dof: int
    p_value: float
    off_peak_fraction: float
    expected_fraction: float
    misfit: bool

    def record(self) -> dict[str, Any]:
        """The figures as a JSON-ready dict, the false-alarm probability beside them."""
        return dict(asdict(self), false_alarm=MISFIT_PROBABILITY, material_fraction=MISFIT_FRACTION)


def fit_test(problem: AirProblem, noise_power: float, k: float, k2: float, distance_m: float) -> FitTest:
    """The goodness of fit of the compensated target at ``(k, k2)``, its peak near air range ``distance_m``.

    ``noise_power`` is ``P`` near the target (:attr:`calib.pipeline.preparation.Target.noise_power`).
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
    statistic = 4 * max(off - MODEL_FLOOR * top, 0.0) / noise_power if noise_power > 0 else math.inf
    p_value = chi2_sf_even(statistic, dof)
    fraction = off / top if top > 0 else math.inf
    expected = (FIT_REACH_BINS * noise_power / 2 + MODEL_FLOOR * top) / top if top > 0 else math.inf
    return FitTest(statistic=float(statistic), dof=dof, p_value=p_value, off_peak_fraction=float(fraction),
                   expected_fraction=float(expected),
                   misfit=p_value < MISFIT_PROBABILITY and fraction - expected > MISFIT_FRACTION)


def describe(record: dict[str, Any]) -> str:
    """What a misfit's message says, from :meth:`FitTest.record`."""
    return (f"a phase departure of {100 * record['off_peak_fraction']:.3g} % of the compensated target's energy "
            f"remains, where noise and the method leave {100 * record['expected_fraction']:.2g} % (chi-squared "
            f"{record['statistic']:.4g} with {record['dof']} degrees of freedom, p = {record['p_value']:.2g}): the "
            "target is not one tone after compensation: it may be moving, the laser may have hopped, or a second "
            "reflection lies within the resolution of it")
