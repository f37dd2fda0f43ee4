"""Calibration: capture -> reference resampling -> spectrum -> peaks -> separation -> objective -> estimator -> distance.

The conductor of the stages, each of which lives in its own module:
:func:`prepare` runs the one-off stages of a capture (docs/model.md, section
4, steps 1-4) and sets up the objective; :func:`calibrate` adds the search
and reports the coefficient, the compensated distance and FWHM beside the
uncompensated ones, with their uncertainty.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from .capture import Capture
from .compensation import CLOCKS, AirProblem, air_problem
from .distance import measure_target, target_record
from .errors import InputError, check_choice
from .likelihood import PosteriorModel, joint_model, target_model
from .objective import CRITERIA, Objective
from .peaks import Peak, PeakFit, identify_peaks
from .physics import default_bounds, tied_coefficient2
from .reference import STEP_FILL, ClockPhase, ReferenceResampled, resample_measurement
from .result import CalibrationResult, Status, html_table
from .bands import phase_fit
from .separation import START_DEGREE, Separated, separate
from .spectrum import check_window, distance_spectrum
from .uncertainty import MAX_SNR_PER_SAMPLE, NoiseModel, raw_noise_sigma, effective_noise_power, fisher_uncertainty, noise_power, noise_variance

PREPARE_OPTIONS = ("window", "clock", "density", "fiber_range_m", "target_range_m", "half_width_bins",
                   "reference_delay_std_s", "step")
"""Options of :func:`prepare` (the rest of :func:`calibrate`'s go to the estimator)."""
BOOTSTRAP_REPLICATES = 24
"""Noise replicates of an uncertainty without a closed form (``criterion="fwhm"``): the std to ~15 %."""
BOOTSTRAP_REACH_RESOLUTIONS = 8.0
"""Half width (coefficient resolutions) of a replicate's one-coefficient search around the data's optimum."""
AMPLITUDE_ONLY = {"optimistix": "follows the amplitude's gradient (the FWHM's has none through JAX here)",
                  "emcee": "samples the likelihood, whose criterion is the amplitude"}
"""Methods whose criterion is the amplitude by construction."""
ORDER_THRESHOLD = 2.0
"""Two coefficients when they raise the joint log-likelihood by more than 1 (the likelihood-ratio statistic
``2 dlogL`` above 2, Akaike's criterion for one more parameter). A cubic residual left in the data biases the
one-coefficient distance; the criterion errs towards the larger, unbiased model, whose uncertainty says what
it costs."""
AVERAGE_PENALTY = 0.0
"""The penalty on the likelihood ratio in the averaging weights (:meth:`OrderTest.weight`): none, where
Akaike's weights take 2. The two-coefficient fit is unbiased with or without ``beta3``, the one-coefficient
fit only without; a penalty pulls the average towards the fit that may be biased. Measured on the small
Table-1 scene (default settings): with Akaike's 2 the one-sigma coverage was 0.82 without ``beta3`` (100
seeds at 0 dB) and 0.57 and 0.55 with standard fibre's at 0 and -10 dB (60 seeds); with none 0.80, 0.60 and
0.58, at a stated std 1.16 times larger without ``beta3`` (:meth:`OrderTest.averaged` for the rest). The order
reported stays Akaike's (:data:`ORDER_THRESHOLD`)."""
ORDER_DISTANCE_FLOOR = 2e-4
"""...and when they move the distance by more than this fraction of the range resolution ``c tau_ref / N``
(22 nm in the paper's scene). Noise-free captures leave processing residuals (band edges, interpolation) that
a second coefficient absorbs by a likelihood ratio of up to ~40 while moving the distance by 2-11 nm (the hard
cases of tests/cases.py); a second coefficient that moves nothing a user can see is not taken."""


CLOCK_THRESHOLD = 16.27
"""The end face is not a tone when its phase's terms beyond the line (degrees 2 to :data:`START_DEGREE`) are
nonzero at p < 0.001 (chi-squared with 3 degrees of freedom)..."""
CLOCK_DISTANCE_FLOOR = ORDER_DISTANCE_FLOOR
"""...and when taking the end face for a tone would move the distance by more than this fraction of the
resolution (the distance scale from its mean frequency instead of its start's)."""


@dataclass(frozen=True)
class ClockTest:
    """Is the end face a pure tone after reference resampling? The answer picks the modulated clock.

    A tone: the synthetic clock (the fitted tone; it reaches the joint-model bound). Not a tone (a drifting
    reference, a delay fibre unlike the reference, ...): the end-face clock, whose scale is the end face's
    frequency at the sweep start, which follows what the end face shares with the target.

    Attributes
    ----------
    clock : str
        The clock chosen.
    statistic : float
        ``c' C^-1 c`` of the end-face phase's terms beyond the line (``c``, covariance ``C`` from the fit's
        residuals), chi-squared with ``START_DEGREE - 1`` degrees of freedom for a tone.
    threshold : float
    shift_m : float
        How far the distance moves between the two scales (the end face's mean and start frequencies).
    """

    clock: str
    statistic: float
    threshold: float
    shift_m: float

    def record(self) -> dict:
        return {"chosen": self.clock, "statistic": self.statistic, "threshold": self.threshold,
                "shift_m": self.shift_m}


def choose_clock(separated: Separated, *, fiber_frequency: float, air_range_m: float,
                 resolution_m: float) -> ClockTest:
    """Test the end face for a tone (:class:`ClockTest`) and choose the clock."""
    coef, cov = phase_fit(separated.fiber, separated.size, degree=START_DEGREE)
    beyond = coef[2:]
    statistic = float(beyond @ np.linalg.solve(cov[2:, 2:], beyond))
    start = separated.fiber_start_frequency()
    shift = air_range_m * (fiber_frequency - start) / start
    tone = not (statistic > CLOCK_THRESHOLD and abs(shift) > CLOCK_DISTANCE_FLOOR * resolution_m)
    return ClockTest(clock="synthetic" if tone else "end-face", statistic=statistic, threshold=CLOCK_THRESHOLD,
                     shift_m=float(shift))


@dataclass(frozen=True)
class Target:
    """A target behind the end face, ready to be measured.

    Attributes
    ----------
    fit : PeakFit
        Its true peak on the reference-resampled axis.
    separated : Separated
        Its band and the end face's, and the air signal.
    noise_power : float
        ``P`` near it (mean squared normalised noise amplitude, :func:`calib.uncertainty.noise_power`).
    """

    fit: PeakFit
    separated: Separated
    noise_power: float


@dataclass(frozen=True)
class Prepared:
    """A capture after the one-off stages; the objective's problem is ready.

    Attributes
    ----------
    resampled : ReferenceResampled
    n_fft : int
        Length of the zero-padded distance spectrum.
    peaks : list of Peak
        Every strong peak of the reference-resampled spectrum.
    fiber : PeakFit
        The end face.
    targets : tuple of Target
        Every target beyond the end face, the primary (the one calibrated on) first.
    problem : AirProblem
        The compensation of the primary target.
    range_per_cycle_m : float
        Range of one cycle per resampled sample, ``c * tau_ref / step``
        (:attr:`calib.reference.ReferenceResampled.range_per_cycle_m`): the
        spectrum, peaks and bands are in resampled samples, the coefficients in half cycles.
    window : str
    noise_fiber : float
        Mean squared normalised amplitude of the noise near the end face
        (rectangular window): ``4 sigma**2 / N`` for white noise.
    timings_s : dict
    density : float or None
        Synthetic clock density asked for.
    clock_test : ClockTest or None
        The end face's test for a tone: with ``clock="auto"`` it chose the
        clock; a forced synthetic clock it rejects makes the result's status ``clock``.
    ambiguity : str
        Empty, or why the end face is not sure (:func:`calib.peaks.choose_peaks`).
    reference_delay_std_relative : float
        ``tau_ref``'s relative uncertainty, as given (every distance is proportional to it).
    half_width_bins : float or None
        The band half width asked for (``None``: from the peak spacing).
    capture : Capture or None
        The capture it was prepared from (:meth:`replicate` adds noise to its measurement channel).
    """

    resampled: ReferenceResampled
    n_fft: int
    peaks: list[Peak]
    fiber: PeakFit
    targets: tuple[Target, ...]
    problem: AirProblem
    range_per_cycle_m: float
    window: str
    noise_fiber: float
    timings_s: dict[str, float] = field(default_factory=dict)
    density: float | None = None
    clock_test: ClockTest | None = None
    ambiguity: str = ""
    reference_delay_std_relative: float = 0.0
    half_width_bins: float | None = None
    capture: Capture | None = field(default=None, repr=False, compare=False)

    def _rows(self) -> list[tuple[str, str]]:
        """What a notebook shows of a preparation: the record, the clock, the peaks, the noise."""
        um = 1e6
        step = self.resampled.step
        rows = [("samples", f"{self.resampled.size:,} reference-resampled"
                            + (f", {step} half cycles each" if step > 1 else "") + f" (spectrum of {self.n_fft:,})"),
                ("clock", f"{self.problem.clock}" + (f" ({self.clock_test.statistic:.1f} against "
                                                      f"{self.clock_test.threshold:g})" if self.clock_test else "")),
                ("window", self.window),
                ("end face", f"{self.fiber.range_m:.6f} m, FWHM {self.fiber.fwhm_m * um:.2f} µm"),
                ("targets", "; ".join(f"{t.fit.range_m - self.fiber.range_m:.7f} m beyond the end face"
                                      for t in self.targets)),
                ("peaks", f"{len(self.peaks)} strong"),
                ("noise sigma", f"{self.noise_sigma:.3g} per sample near the target"),
                ("tau_ref", f"{self.resampled.tau_ref_s:.9g} s")]
        if self.ambiguity:
            rows.append(("ambiguity", self.ambiguity))
        if self.timings_s:
            rows.append(("timings", ", ".join(f"{k} {v:.3f} s" for k, v in self.timings_s.items())))
        return rows

    def __repr__(self) -> str:
        rows = self._rows()
        width = max(len(name) for name, _ in rows)
        return "Prepared\n" + "\n".join(f"{name:>{width}}: {text}" for name, text in rows)

    def _repr_html_(self) -> str:
        return html_table(self._rows(), "Prepared capture")

    @property
    def target(self) -> PeakFit:
        """The primary target's peak."""
        return self.targets[0].fit

    @property
    def separated(self) -> Separated:
        """The primary target's bands."""
        return self.targets[0].separated

    @property
    def noise_target(self) -> float:
        """``P`` near the primary target."""
        return self.targets[0].noise_power

    @property
    def noise_sigma(self) -> float:
        """Noise per reference half cycle, near the target (``P = 4 sigma**2 / N``, ``N`` in half cycles)."""
        return math.sqrt(noise_variance(self.noise_target, self.resampled.half_cycles))

    @property
    def uncompensated_distance_m(self) -> float:
        return self.target.range_m - self.fiber.range_m

    def objective(self, order: int = 1, criterion: str = "amplitude") -> Objective:
        return Objective(self.problem, order=order, posterior=self.posterior_model, criterion=criterion)

    def posterior_model(self, order: int = 1) -> PosteriorModel:
        """The posterior model of the primary target on the prepared clock (:mod:`calib.likelihood`)."""
        if self.problem.clock == "end-face":
            return PosteriorModel(model=target_model(self, order=order), noise=self.noise_model(),
                                  fiber_frequency=None, size=self.resampled.half_cycles)
        return PosteriorModel(model=joint_model(self, order=order), noise=self.noise_model(clock="synthetic"),
                              fiber_frequency=self.fiber.frequency / self.resampled.step,
                              size=self.resampled.half_cycles)

    def noise_model(self, target: Target | None = None, *, clock: str | None = None) -> NoiseModel:
        """The white-noise model of the end face and ``target`` (default the primary), for the Fisher covariance:
        in half cycles, as the coefficients (``P`` per bin is the same in any step's record)."""
        target = self.targets[0] if target is None else target
        step = self.resampled.step
        return NoiseModel(size=self.resampled.half_cycles, noise_fiber=self.noise_fiber,
                          noise_target=target.noise_power, fiber_amplitude=self.fiber.amplitude,
                          fiber_range_m=self.fiber.range_m, air_carrier=target.separated.air_carrier / step,
                          range_per_cycle_m=self.range_per_cycle_m * step, window=self.window,
                          clock=clock or self.problem.clock)

    def air_problem(self, separated: Separated | None = None, *, clock: str | None = None) -> AirProblem:
        """The compensation problem of these bands (default: the primary target's) with this capture's settings."""
        return air_problem(self.separated if separated is None else separated, fiber_frequency=self.fiber.frequency,
                           range_per_cycle_m=self.range_per_cycle_m, clock=clock or self.problem.clock,
                           density=self.density, window=self.window, step=self.resampled.step)

    def with_clock(self, clock: str) -> Prepared:
        """The same preparation with the other modulated clock (the one-off stages do not depend on it)."""
        return replace(self, problem=self.air_problem(clock=clock))

    def replicate(self, rng: np.random.Generator, sigma: float | None = None) -> Prepared:
        """The capture with white noise of its own level added to the raw measurement channel, resampled on
        the same clock and prepared again the same way (the end face, target and clock as chosen here): one
        replicate of a parametric bootstrap.

        Conditional on the data, an estimate's spread over replicates is its
        sampling spread at the data's noise level (linear regime): the
        uncertainty of estimators without a closed form (``criterion="fwhm"``).
        The noise goes in before reference resampling, which leaves it
        neither white nor stationary (more raw samples per resampled one where
        the sweep is slow): white noise added after it understates the FWHM
        criterion's spread by 1.4x (measured on the small Table-1 scene at
        20 dB). ``sigma`` (raw units): default :meth:`raw_noise_sigma`.
        """
        if self.capture is None:
            raise InputError("replicates need the capture: prepare it with calib.prepare(capture)")
        sigma = self.raw_noise_sigma() if sigma is None else sigma
        raw = self.capture.measurement
        noisy = replace(self.capture, measurement=raw + sigma * rng.standard_normal(raw.size))
        resampled = resample_measurement(noisy, clock=self.resampled.clock, step=self.resampled.step)
        return prepare_resampled(resampled, window=self.window, clock=self.problem.clock, density=self.density,
                                 fiber_range_m=self.fiber.range_m, target_range_m=self.target.range_m,
                                 half_width_bins=self.half_width_bins,
                                 reference_delay_std_s=self.reference_delay_std_relative * self.resampled.tau_ref_s)

    def raw_noise_sigma(self) -> float:
        """White noise of the raw measurement channel (its units), from the band above its fastest beat
        (:func:`calib.uncertainty.raw_noise_sigma`), no less than a 50 dB target leaves
        (:data:`calib.uncertainty.MAX_SNR_PER_SAMPLE`, as for the Fisher covariance).

        Raises
        ------
        InputError
            When the beats fill the raw band (nothing but noise nowhere to read it from).
        """
        capture = self.capture
        fs = capture.fs
        fastest = 2 * max(p.frequency for p in self.peaks) / self.resampled.step * self.resampled.clock.band_hz[1] / fs
        sigma = raw_noise_sigma(capture.measurement, above=1.25 * fastest)
        if not math.isfinite(sigma):
            raise InputError(f"the measurement's beats reach {fastest * fs:.4g} Hz of the {fs / 2:.4g} Hz band: "
                             "no noise-only band in the raw channel to set the replicates' noise from; "
                             "use --criterion amplitude")
        scale = capture.measurement_scale
        floor = self.target.amplitude / scale / math.sqrt(2 * MAX_SNR_PER_SAMPLE)     # the method's own accuracy
        return max(sigma, floor)

    def systematic_relative(self) -> float:
        """The distance's systematic uncertainty as a fraction of it: ``tau_ref``'s, and the end-face clock's
        scale beyond its polynomial (:meth:`calib.separation.Separated.fiber_start_excess`)."""
        clock = self.separated.fiber_start_excess() if self.problem.clock == "end-face" else 0.0
        return math.hypot(self.reference_delay_std_relative, clock)

    def distance_scale(self, coefficient: float) -> float:
        """Air range of the record's first sample to that of the sweep start: 1 unless the clock was trimmed.

        A trimmed record starts ``n_s`` half cycles late, where the linear air
        phase is ``r (1 - 2 k n_s)``: the factor is ``1 / (1 - 2 k n_s)``.
        """
        start = self.resampled.start_index
        return 1.0 / (1.0 - 2.0 * coefficient * start) if start else 1.0


def prepare(capture: Capture, *, window: str = "rectangular", clock: str = "auto", density: float | None = None,
            fiber_range_m: float | None = None, target_range_m: float | None = None,
            half_width_bins: float | None = None, reference_delay_std_s: float = 0.0,
            reference_clock: ClockPhase | None = None, step: int | None = None) -> Prepared:
    """Run the one-off stages on a capture.

    Parameters
    ----------
    capture : Capture
    window : str
        Spectral window of every distance spectrum (``rectangular``, as the paper).
    clock : {"auto", "synthetic", "end-face"}
        Modulated clock (:mod:`calib.compensation`). ``auto`` (default): the
        synthetic clock when the end face is a tone, else the end-face clock
        (:func:`choose_clock`). ``synthetic``:
        the fitted end-face tone, the paper's Discussion; in white measurement
        noise it reaches the joint-model bound (the benchmark suite: RMS over
        bound 0.90-1.06, against 1.30-1.88 for the end-face clock at a -10 dB
        target).
        ``end-face``: the paper's main method, the measured end-face phase;
        better when the reference is noisy and the measurement clean (it
        cancels the clock jitter the two share).
    density : float, optional
        Synthetic clock density (half cycles per sample).
    fiber_range_m, target_range_m : float, optional
        Hints: approximate ranges (m) of the end face and of the target on the
        reference-resampled axis (the target's includes the fibre).
    half_width_bins : float, optional
        Band-pass half width (bins); default from the peak spacing.
    reference_delay_std_s : float
        Standard uncertainty of ``reference_delay_s`` (s): a systematic part of every distance.
    reference_clock : ClockPhase, optional
        The reference phase, when already taken (:func:`calib.sweeps.find_sweeps` takes every sweep's at once).
    step : int, optional
        Reference half cycles per resampled sample; default from the two channels
        (:func:`calib.reference.measurement_step`: 1 unless the measurement's beats lie far below the
        resampled Nyquist frequency). The result does not depend on it beyond its noise.
    """
    check_window(window)
    if not (math.isfinite(reference_delay_std_s) and reference_delay_std_s >= 0):
        raise InputError(f"reference_delay_std_s must be >= 0 (s), got {reference_delay_std_s}")
    check_choice(clock, ("auto",) + CLOCKS, "clock")
    options = dict(window=window, clock=clock, density=density, fiber_range_m=fiber_range_m,
                   target_range_m=target_range_m, half_width_bins=half_width_bins,
                   reference_delay_std_s=reference_delay_std_s)
    start = time.perf_counter()
    resampled = resample_measurement(capture, clock=reference_clock, step=step)
    elapsed = time.perf_counter() - start
    prepared = prepare_resampled(resampled, **options)
    if step is None and resampled.step > 1 and aliased(prepared):
        # a beat the raw periodogram missed came back from beyond the step's Nyquist frequency: every half cycle
        start = time.perf_counter()
        resampled = resample_measurement(capture, clock=resampled.clock, step=1)
        elapsed += time.perf_counter() - start
        prepared = prepare_resampled(resampled, **options)
    return replace(prepared, timings_s={"reference_resampling": elapsed, **prepared.timings_s}, capture=capture)


ALIAS_GUARD = 1.5
"""A peak above this many times :data:`calib.reference.STEP_FILL` (cycles per resampled sample) in a record
resampled at a step > 1 cannot be a beat the step was chosen for: it is one aliased from beyond."""


def aliased(prepared: Prepared) -> bool:
    """Whether ``prepared``'s spectrum holds a peak its step did not leave room for (:data:`ALIAS_GUARD`)."""
    return any(p.frequency > ALIAS_GUARD * STEP_FILL for p in prepared.peaks)


def prepare_resampled(resampled: ReferenceResampled, *, window: str = "rectangular", clock: str = "auto",
                      density: float | None = None, fiber_range_m: float | None = None,
                      target_range_m: float | None = None, half_width_bins: float | None = None,
                      reference_delay_std_s: float = 0.0) -> Prepared:
    """The stages of :func:`prepare` after reference resampling (its options), on a resampled record."""
    timings: dict[str, float] = {}
    start = time.perf_counter()
    y = resampled.samples
    y -= y.mean()   # a DC offset's sidelobes would reach every band: take it out (a real offset, not a peak)
    range_per_cycle = resampled.range_per_cycle_m
    spec = distance_spectrum(y, window)
    choice = identify_peaks(spec, range_per_cycle_m=range_per_cycle, fiber_range_m=fiber_range_m,
                            target_range_m=target_range_m)
    timings["spectrum"] = time.perf_counter() - start

    start = time.perf_counter()
    fiber = choice.fiber.fit
    neighbours = [p.bin for p in choice.peaks]
    tone = (fiber.frequency, fiber.phasor) if np.isfinite(fiber.phasor) else None
    separate_bands = functools.partial(separate, spec.spectrum, spec.n_fft, spec.size, choice.fiber.peak.bin,
                                       neighbours_bins=neighbours, half_width_bins=half_width_bins, fiber_tone=tone)
    noise_near = functools.partial(noise_power, spec.noise_amplitude, size=spec.size, n_fft=spec.n_fft,
                                   exclude_bins=neighbours)

    def target(reflection) -> Target:
        separated = separate_bands(reflection.peak.bin)
        return Target(reflection.fit, separated,
                      noise_near(center_bin=reflection.peak.bin, half_width_bins=max(separated.half_widths_bins)))

    primary = target(choice.target)
    others = [target(r) for i, r in enumerate(choice.targets) if i != choice.primary]
    # the test runs whatever the clock: a forced synthetic clock on an end face that is no tone is flagged
    clock_test = choose_clock(primary.separated, fiber_frequency=fiber.frequency,
                              air_range_m=primary.fit.range_m - fiber.range_m,
                              resolution_m=range_per_cycle / spec.size)
    if clock == "auto":
        clock = clock_test.clock
    problem = air_problem(primary.separated, fiber_frequency=fiber.frequency, range_per_cycle_m=range_per_cycle,
                          clock=clock, density=density, window=window, step=resampled.step)
    noise_fiber = noise_near(center_bin=choice.fiber.peak.bin, half_width_bins=max(primary.separated.half_widths_bins))
    timings["separation"] = time.perf_counter() - start
    return Prepared(resampled=resampled, n_fft=spec.n_fft, peaks=choice.peaks, fiber=fiber,
                    targets=(primary, *others), problem=problem, range_per_cycle_m=range_per_cycle, window=window,
                    noise_fiber=noise_fiber, timings_s=timings, density=density, clock_test=clock_test,
                    ambiguity=choice.ambiguity, half_width_bins=half_width_bins,
                    reference_delay_std_relative=reference_delay_std_s / resampled.tau_ref_s)


@dataclass(frozen=True)
class OrderTest:
    """The nested-model test that chooses the number of coefficients from the data.

    Both models are fitted by the dense sweep (:func:`estimators.dense_sweep`;
    two coefficients along the ``k``-``k2`` ridge through the one-coefficient
    optimum). With amplitudes and phases maximised out the joint
    log-likelihood is ``|a_f|**2 / P_f + |a_t|**2 / P_t`` (:mod:`calib.likelihood`);
    the end-face term is the same in both, so the likelihood-ratio statistic
    is ``2 (A_2**2 - A_1**2) / P_t`` with ``A`` the compensated target peaks,
    ``chi**2`` with one degree of freedom when one coefficient suffices.

    Attributes
    ----------
    order : int
        The order chosen: 2 when ``statistic > threshold`` and the two distances differ by more than
        :data:`ORDER_DISTANCE_FLOOR` of the resolution.
    statistic, threshold, p_value : float
    fits : dict
        Each order's search result (``1`` and ``2``).
    """

    order: int
    statistic: float
    threshold: float
    p_value: float
    fits: dict[int, CalibrationResult]
    distances_m: dict[int, float]
    distance_stds_m: dict[int, float]
    coefficient_stds: dict[int, float] = field(default_factory=dict)
    """Each model's Fisher std of ``k`` at its fit (conditional on the model)."""
    coefficient_covariance_2: np.ndarray | None = None
    """The two-coefficient model's Fisher covariance of ``(k, k2)`` at its fit."""

    def weight(self, order: int) -> float:
        """Weight of the model with ``order`` coefficients in the average: ``1 / (1 + exp(-/+ (statistic - c) / 2))``,
        ``c`` = :data:`AVERAGE_PENALTY`."""
        log_odds = (self.statistic - AVERAGE_PENALTY) / 2.0     # log(w2 / w1) = dlogL - penalty / 2
        w2 = 1.0 / (1.0 + math.exp(-log_odds)) if math.isfinite(log_odds) else float(log_odds > 0)
        return w2 if order == 2 else 1.0 - w2

    def averaged(self, distance_m: float, distance_std_m: float) -> tuple[float, float]:
        """The distance and its std averaged over both models (after Burnham and Anderson 2002, eq. 4.9).

        ``distance_m`` and ``distance_std_m`` are the chosen model's (its own
        search and uncertainty); the other model's come from the test. With
        the weights ``w`` of :meth:`weight`: ``d = w_1 d_1 + w_2 d_2`` and
        ``std = w_1 sqrt(std_1**2 + (d_1 - d)**2) + w_2 std_2``: the
        two-coefficient distance is unbiased with or without ``beta3``, so only
        the one-coefficient distance's departure from the mean is model
        uncertainty (eq. 4.9 adds ``(d_2 - d)**2`` to the second term too:
        coverage 0.80-0.81 without ``beta3`` at 0 dB, above the 80 % a stated
        std must not exceed). A choice of order is uncertain near the
        threshold: noise alone raises the likelihood ratio above it one time in
        six, and a real cubic residual that biases the one-coefficient distance
        by several sigma stays below it now and then. Averaging carries that
        uncertainty, and nothing where the data are decisive. Measured on the
        small Table-1 scene, default settings (the synthetic clock chosen every
        time), 100 seeds at 0 and +20 dB without ``beta3``, 60 at each SNR with
        standard fibre's: one-sigma coverage 0.78 and 0.75 without, 0.67, 0.58
        and 0.58 at +20, 0 and -10 dB with (stated std over RMS error
        0.90-1.11); the end-face clock 0.77, 0.76, 0.67, 0.63, 0.67. Choosing
        one model gave 0.47 without ``beta3`` and 0.25 with it at -10 dB.
        """
        d = dict(self.distances_m)
        std = dict(self.distance_stds_m)
        d[self.order], std[self.order] = distance_m, distance_std_m
        w = {o: self.weight(o) for o in d}
        mean = sum(w[o] * d[o] for o in d)
        return mean, w[1] * math.sqrt(std[1] ** 2 + (d[1] - mean) ** 2) + w[2] * std[2]

    def coefficient_spread(self, order: int) -> np.ndarray:
        """What the choice of order adds to the covariance of the chosen model's ``order`` coefficients (an
        ``order x order`` matrix), beyond that model's own (Fisher, or posterior) covariance.

        The two-coefficient ``k`` is unbiased with or without ``beta3``; the
        one-coefficient ``k`` is unbiased only without: a cubic residual that
        the test cannot see (its ``k2`` within a standard deviation or so of
        ``2 k**2``) still moves the one-coefficient ``k`` by ``RIDGE * N * dk2``, up to the
        two-coefficient model's spread along the ``k``-``k2`` ridge, which is many times the
        one-coefficient std (6 times on a 100 m reference with a 1 m target at 10 dB). And the
        noise that makes the test choose two coefficients moves them along the ridge.
        So the chosen fit's coefficients, from the data, are as uncertain as
        the two-coefficient model's, plus the other model's weight times the outer product of the
        two fits' difference ``delta`` (the choice's own uncertainty): ``w_1 delta delta^T`` when two
        were chosen; ``var_2(k) - var_1(k) + w_2 delta_k**2`` on ``k`` when one was (its ``k2`` is tied).
        Measured on that instrument (40 seeds, captures built with plain numpy): pull RMS of ``k``
        1.14, 3.67, 5.81 and 3.56 without ``beta3`` and with 0.6, 1.2 and 3 times 1e-40 s^3/m (standard
        fibre's is about 1.2e-40) as the chosen model's std alone; 0.71, 0.93, 1.12 and 1.04 with the
        spread. Without ``beta3`` (no real fibre) the std is then cautious where one coefficient was
        chosen (pull RMS 0.14 there): a user who knows the fibre has none says so with ``order=1``.
        """
        delta = self.fits_difference()
        if order == 2:
            return self.weight(1) * np.outer(delta, delta)
        stds = self.coefficient_stds
        excess = max(stds.get(2, 0.0) ** 2 - stds.get(1, 0.0) ** 2, 0.0) if stds else 0.0
        return np.array([[excess + self.weight(2) * delta[0] ** 2]])

    def fits_difference(self) -> np.ndarray:
        """``delta``: the two-coefficient fit's ``(k, k2)`` less the one-coefficient fit's ``(k_1, 2 k_1**2)``."""
        k1, (k, k2) = float(self.fits[1].x[0]), (float(v) for v in self.fits[2].x[:2])
        return np.array([k - k1, k2 - tied_coefficient2(k1)])

    def open_covariance(self) -> np.ndarray | None:
        """Where one coefficient was chosen: how uncertain ``(k, k2)`` are in the two-coefficient model, the
        one-coefficient fit ``(k_1, 2 k_1**2)`` being one of its points: its covariance plus ``w_2 delta
        delta^T`` (:meth:`coefficient_spread`). What a distance measured with that fit carries
        (:func:`calib.distance.measure_target`, through the two-coefficient slopes): a ``beta3`` the test
        missed leaves a cubic residual whose effect on the distance grows with the target's range, which the
        one-coefficient slope does not see. ``None`` where two were chosen or the covariance is unknown."""
        if self.order != 1 or self.coefficient_covariance_2 is None:
            return None
        delta = self.fits_difference()
        return np.asarray(self.coefficient_covariance_2, dtype=float) + self.weight(2) * np.outer(delta, delta)

    def record(self) -> dict:
        """What a result reports of the test: the statistic, and both fits."""
        return {"chosen": self.order, "statistic": self.statistic, "threshold": self.threshold,
                "p_value": self.p_value,
                "fits": {str(order): {"coefficient": float(r.x[0]), "coefficient2": float(r.x[1]) if r.x.size > 1 else tied_coefficient2(float(r.x[0])),
                                      "peak_amplitude": -r.fun, "distance_m": self.distances_m[order],
                                      "distance_std_m": self.distance_stds_m[order],
                                      "weight": self.weight(order), "status": r.status.name.lower()}
                         for order, r in self.fits.items()}}


def target_share(prepared: Prepared, evaluation) -> float:
    """The target's share of the second coefficient's variance, ``Var_t(k2) / Var(k2)`` (Fisher, order 2).

    ``2 (A_2**2 - A_1**2) / P_t`` counts the target's white noise alone. The
    end-face clock carries the end face's phase noise into the air phase as
    well (``(1 + kappa)`` times it: :func:`calib.uncertainty.fisher_covariance`),
    so under one coefficient the statistic is that share's inverse times
    ``chi**2(1)``: measured on the realistic 20 dB capture (24 seeds), a mean of
    2.07 and order 2 chosen in 29 % of them, against 0.72 and 8 % on the
    synthetic clock. Scaled by the share it is ``chi**2(1)`` again; 1 on the
    synthetic clock, whose coefficients the end face's noise does not reach.
    """
    fisher = functools.partial(fisher_uncertainty, prepared.noise_model(), evaluation.distance_m,
                               evaluation.amplitude, order=2)
    total = fisher().covariance[1, 1]
    fiber = fisher(part="fiber").covariance[1, 1]
    return float(min(max(1.0 - fiber / total, 0.0), 1.0)) if total > 0 else 1.0


def choose_order(prepared: Prepared, bounds=None, *, threshold: float = ORDER_THRESHOLD) -> OrderTest:
    """Choose one or two coefficients for ``prepared`` by the likelihood-ratio test of :class:`OrderTest`.

    ``bounds``: one pair, the first coefficient's (default :func:`calib.physics.default_bounds`); the second's
    are the default.
    """
    from estimators import dense_sweep
    from estimators.base import RIDGE

    both = default_bounds(prepared.resampled.tau_ref_s, 2)
    if bounds is not None:
        both = check_bounds(bounds, 1) + both[1:]
    first = dense_sweep(1).minimize(prepared.objective(1), both[:1])
    # the second fit along the ridge through the first: k within RIDGE * N * |k2| of it
    (lo, hi), (lo2, hi2) = both
    reach = RIDGE * prepared.resampled.half_cycles * max(abs(lo2), abs(hi2)) \
        + 4 * prepared.problem.coefficient_resolution(1)
    k1 = float(first.x[0])
    second = dense_sweep(2).minimize(prepared.objective(2), ((max(lo, k1 - reach), min(hi, k1 + reach)), (lo2, hi2)))
    noise = effective_noise_power(prepared.noise_target, -first.fun, prepared.resampled.half_cycles)
    evaluations = {1: prepared.objective(1).evaluate(k1), 2: prepared.objective(2).evaluate(*second.x)}
    statistic = 2 * (second.fun**2 - first.fun**2) / noise * target_share(prepared, evaluations[2])
    p_value = math.erfc(math.sqrt(max(statistic, 0.0) / 2))          # chi-squared(1)'s survival function
    scale = prepared.distance_scale(k1)
    scales = {1: scale, 2: prepared.distance_scale(second.x[0])}
    distances = {o: e.distance_m * scales[o] for o, e in evaluations.items()}
    uncertainties = {o: fisher_uncertainty(prepared.noise_model(), e.distance_m, e.amplitude, order=o)
                     for o, e in evaluations.items()}
    stds = {o: u.std("distance_m") * scales[o] for o, u in uncertainties.items()}
    resolution = prepared.range_per_cycle_m / prepared.resampled.size
    visible = abs(distances[2] - distances[1]) > ORDER_DISTANCE_FLOOR * resolution
    order = 2 if second.success and statistic > threshold and visible else 1     # NaN: 1
    return OrderTest(order=order, statistic=float(statistic), threshold=threshold, p_value=p_value,
                     fits={1: first, 2: second}, distances_m=distances, distance_stds_m=stds,
                     coefficient_stds={o: u.std("coefficient") for o, u in uncertainties.items()},
                     coefficient_covariance_2=np.asarray(uncertainties[2].covariance)[:2, :2])


def calibrate(capture: Capture, method: str = "sweep", *, bounds=None, order: int | None = None,
              window: str = "rectangular", clock: str = "auto", density: float | None = None,
              fiber_range_m: float | None = None, target_range_m: float | None = None,
              half_width_bins: float | None = None, reference_delay_std_s: float = 0.0,
              criterion: str = "amplitude", reference_clock: ClockPhase | None = None,
              step: int | None = None, **options) -> CalibrationResult:
    """Find the modulation coefficient of a capture and the compensated target distance.

    Parameters
    ----------
    capture : Capture
    method : str
        Search strategy (:data:`estimators.METHODS`); ``"sweep"`` (default) is a
        dense grid polished by NLopt (COBYLA; BOBYQA for two coefficients), the most
        accurate available.
    bounds : sequence of (float, float), optional
        Search bounds per coefficient; default :func:`calib.physics.default_bounds`.
    order : {1, 2}, optional
        Number of coefficients: 2 for third-order dispersion. Default: from the
        data (:func:`choose_order`).
    window, clock, density, fiber_range_m, target_range_m, half_width_bins, reference_delay_std_s, reference_clock, step
        See :func:`prepare`.
    criterion : {"amplitude", "fwhm"}
        What a coefficient is judged by: the compensated peak's amplitude
        (default, the paper's peak-variation criterion) or its FWHM
        (:func:`calibrate_prepared`).
    **options
        Settings of the estimator (e.g. ``points=5, finish="none"`` for the paper's sweep).

    Returns
    -------
    CalibrationResult
    """
    import estimators

    estimators.get(method, **options)  # unknown method or option: fail before the work
    start = time.perf_counter()
    prepared = prepare(capture, window=window, clock=clock, density=density, fiber_range_m=fiber_range_m,
                       target_range_m=target_range_m, half_width_bins=half_width_bins,
                       reference_delay_std_s=reference_delay_std_s, reference_clock=reference_clock, step=step)
    result = calibrate_prepared(prepared, method, bounds=bounds, order=order, criterion=criterion, **options)
    return result.replace(elapsed_s=time.perf_counter() - start)


def calibrate_prepared(prepared: Prepared, method: str = "sweep", *, bounds=None, order: int | None = None,
                       order_test: OrderTest | None = None, criterion: str = "amplitude",
                       replicates: int = BOOTSTRAP_REPLICATES, **options) -> CalibrationResult:
    """The search and the report on a prepared capture (many methods can share one preparation).

    ``order=None`` takes the order from the data (:func:`choose_order`; or
    ``order_test``, the test already made on this preparation); ``bounds``
    are then one pair, for ``k``. ``criterion="fwhm"`` judges a coefficient
    by the compensated peak's FWHM (minimised) instead of its amplitude; the
    FWHM estimate has no closed-form uncertainty, so its covariance is that
    of the same search over ``replicates`` noise replicates
    (:meth:`Prepared.replicate`, :func:`bootstrap_covariance`); and it is
    biased (on the noise-free small Table-1 scene by -13 nm, 16 times its
    replicate std): its distance's departure from the amplitude criterion's
    on the same data is a systematic term of the distance.
    """
    import estimators

    check_choice(criterion, CRITERIA, "criterion")
    if criterion != "amplitude" and method in AMPLITUDE_ONLY:
        raise InputError(f"--criterion {criterion} needs a derivative-free point estimator (sweep, brent, nlopt): "
                         f"{method} {AMPLITUDE_ONLY[method]}")

    if order is None and bounds is not None and len(tuple(bounds)) != 1:
        raise InputError(f"{len(tuple(bounds))} pair(s) of bounds for an order the data choose: give one pair "
                         "(for k), or the order too (--order 2 with two pairs, one per coefficient)")
    if order not in (None, 1, 2):
        raise InputError(f"order must be 1 or 2, got {order}")
    estimator = estimators.get(method, **options)
    search_start = time.perf_counter()
    if order is None:
        order_test = order_test or choose_order(prepared, bounds)
        order = min(order_test.order, estimator.max_order)     # and a status, below, when that is short
    else:
        order_test = None
    tau_ref = prepared.resampled.tau_ref_s
    if bounds is None:
        bounds = default_bounds(tau_ref, order)
    elif order_test is not None:      # one pair given, for k; k2's (if the data need it) from physics
        bounds = check_bounds(bounds, 1) + default_bounds(tau_ref, order)[1:]
    bounds = check_bounds(bounds, order)
    objective = prepared.objective(order, criterion)
    reuse = order_test is not None and method == "sweep" and not options and criterion == "amplitude"
    found = order_test.fits[order] if reuse else estimator.minimize(objective, bounds)  # the default search: made
    tested = sum(r.nfev for o, r in order_test.fits.items() if not (reuse and o == order)) if order_test else 0
    x = found.x
    final = objective.evaluate(x[0], x[1] if x.size > 1 else None)
    timings = dict(prepared.timings_s, search=time.perf_counter() - search_start)
    result = found.replace(
        nfev=found.nfev + tested + 1,  # the estimator's evaluations, the order test's others, the final report
        fun=-final.amplitude,
        coefficient=final.coefficient,
        coefficient2=final.coefficient2,
        bounds=bounds,
        peak_amplitude=final.amplitude,
        distance_m=found.distance_m if math.isfinite(found.distance_m) else final.distance_m,
        fwhm_m=final.fwhm_m,
        reference_fwhm_m=prepared.fiber.fwhm_m,
        fiber_range_m=prepared.fiber.range_m,
        uncompensated_distance_m=prepared.uncompensated_distance_m,
        uncompensated_fwhm_m=prepared.target.fwhm_m,
        timings_s=timings,
        clock=prepared.problem.clock,
        criterion=criterion,
        clock_test=prepared.clock_test.record() if prepared.clock_test is not None else {},
        order=order,
        order_test=order_test.record() if order_test is not None else {},
    )
    if math.isfinite(found.coefficient):  # the estimator reports its own (posterior) estimate
        result = result.replace(coefficient=found.coefficient, coefficient2=found.coefficient2)
    uncertainty = fisher_uncertainty(prepared.noise_model(), result.distance_m, final.amplitude, order=order)
    result = result.replace(noise_sigma=uncertainty.noise_sigma, snr_fiber=uncertainty.snr_fiber,
                            snr_target=uncertainty.snr_target)
    criterion_shift = 0.0
    if criterion != "amplitude":
        fields, spent = bootstrap_covariance(prepared, estimator, bounds, result.x, criterion, replicates)
        # the criterion's own bias: how far the amplitude criterion's distance is on the same data
        reference = prepared.objective(order)
        found_a = estimator.minimize(reference, bounds)
        d_a = reference.evaluate(found_a.x[0], found_a.x[1] if order == 2 else None).distance_m
        criterion_shift = abs(result.distance_m - d_a)
        result = result.replace(**fields, nfev=result.nfev + spent + reference.nfev,
                                note=_joined(result.note, f"uncertainty from {replicates} noise replicates"))
    if result.covariance is None:  # point estimators: the Fisher information at the optimum
        result = result.replace(covariance=uncertainty.covariance, covariance_names=uncertainty.names,
                                coefficient_std=uncertainty.std("coefficient"),
                                coefficient2_std=uncertainty.std("coefficient2") if order == 2 else math.nan,
                                distance_std_m=uncertainty.std("distance_m"))
    scale = prepared.distance_scale(result.coefficient)
    result = result.replace(distance_m=result.distance_m * scale, distance_std_m=result.distance_std_m * scale)
    result = result.replace(coefficient_std_stat=result.coefficient_std, coefficient2_std_stat=result.coefficient2_std)
    if order_test is not None and order == order_test.order:      # the order was the data's choice
        result = with_coefficient_spread(result, order_test.coefficient_spread(order))
        result = result.replace(open_covariance=order_test.open_covariance())
        distance, distance_std = order_test.averaged(result.distance_m, result.distance_std_m)
        result = result.replace(distance_m=distance, distance_std_m=distance_std,
                                intervals=_rescaled(result.intervals, "distance_m", result.distance_m,
                                                    result.distance_std_m, distance, distance_std))
    systematic = math.hypot(prepared.systematic_relative() * abs(result.distance_m), criterion_shift * scale)
    total = math.hypot(result.distance_std_m, systematic)
    result = result.replace(distance_std_stat_m=result.distance_std_m, distance_std_sys_m=systematic,
                            distance_std_m=total,
                            intervals=_rescaled(result.intervals, "distance_m", result.distance_m,
                                                result.distance_std_m, result.distance_m, total))
    primary = target_record(prepared, prepared.target, distance_m=result.distance_m,
                            distance_std_m=result.distance_std_m, fwhm_m=result.fwhm_m, amplitude=result.peak_amplitude)
    others = [measure_target(prepared, target, result) for target in prepared.targets[1:]]
    result = result.replace(targets=sorted([primary] + others, key=lambda t: t["range_m"]))
    if prepared.ambiguity and result.success:
        result = result.with_status(Status.AMBIGUOUS, prepared.ambiguity)
    doubt = clock_doubt(prepared)
    if result.success and doubt:
        result = result.with_status(Status.CLOCK, doubt)
    if order_test is not None and order < order_test.order and result.success:
        result = result.with_status(Status.ORDER, f"likelihood ratio {order_test.statistic:.1f} "
                                                  f"> {order_test.threshold:g}")
    return flat_check(result)


def bootstrap_covariance(prepared: Prepared, estimator, bounds, x, criterion: str,
                         replicates: int = BOOTSTRAP_REPLICATES, seed: int = 0) -> dict:
    """Covariance of ``(k, [k2], distance)`` of a search over noise replicates (a parametric bootstrap).

    Each replicate is the capture with white noise of its own level added to
    its raw measurement channel (:meth:`Prepared.replicate`), searched the same way (one coefficient:
    within :data:`BOOTSTRAP_REACH_RESOLUTIONS` of the data's optimum ``x``);
    their spread is the estimate's sampling spread. Returns the fields of a
    result (covariance, its names and the stds) and the evaluations spent.
    """
    order = len(x)
    if replicates < 4:
        raise InputError(f"need at least 4 noise replicates for an uncertainty, got {replicates}")
    rng = np.random.default_rng(seed)
    sigma = prepared.raw_noise_sigma()
    if order == 1:      # the replicates' optimum lies in the data's basin: search near it
        (lo, hi), = bounds
        reach = BOOTSTRAP_REACH_RESOLUTIONS * prepared.problem.coefficient_resolution(1)
        bounds = [(max(lo, x[0] - reach), min(hi, x[0] + reach))]
    rows, spent = [], 0
    for _ in range(replicates):
        twin = prepared.replicate(rng, sigma)
        objective = twin.objective(order, criterion)
        found = estimator.minimize(objective, bounds)
        e = objective.evaluate(found.x[0], found.x[1] if order == 2 else None)
        rows.append([*found.x[:order], e.distance_m])
        spent += objective.nfev
    covariance = np.atleast_2d(np.cov(np.array(rows), rowvar=False))
    names = ("coefficient",) + (("coefficient2",) if order == 2 else ()) + ("distance_m",)
    std = np.sqrt(np.diag(covariance))
    return dict(covariance=covariance, covariance_names=names, coefficient_std=float(std[0]),
                coefficient2_std=float(std[1]) if order == 2 else math.nan, distance_std_m=float(std[-1])), spent


def _joined(*notes: str) -> str:
    return "; ".join(n for n in notes if n)


def clock_doubt(prepared: Prepared) -> str:
    """Why the prepared synthetic clock is wrong for this capture (its end face is no tone), or empty."""
    test = prepared.clock_test
    if prepared.problem.clock != "synthetic" or test is None or test.clock != "end-face":
        return ""
    return (f"statistic {test.statistic:.3g} > {test.threshold:.4g}, the end face's start frequency moves the "
            f"distance by {test.shift_m * 1e6:.3g} um")


def with_coefficient_spread(result: CalibrationResult, spread: np.ndarray) -> CalibrationResult:
    """``result`` with the coefficients' stds and intervals widened by ``spread`` (the diagonal of
    :meth:`OrderTest.coefficient_spread`); ``coefficient_std_stat`` (and ``coefficient2_std_stat``) and the
    covariance keep the model's own.

    The spread says what ``k`` and ``k2`` are known to as numbers. A distance
    measured with them (:func:`calib.distance.measure_target`) does not carry it through the chosen
    model's slopes: a ``beta3`` the test missed moves the coefficients along the ``k``-``k2`` ridge, which
    those slopes do not follow. Where one coefficient was chosen it carries the ``open_covariance``
    (:meth:`OrderTest.open_covariance`) through the two-coefficient slopes; the calibrating capture's own
    distance carries the choice by its average over both models (:meth:`OrderTest.averaged`)."""
    order = spread.shape[0]
    names = ("coefficient", "coefficient2")[:order]
    stds = np.array([result.coefficient_std, result.coefficient2_std][:order])
    new = np.sqrt(stds ** 2 + np.diag(spread))
    intervals = result.intervals
    for name, std, wider, center in zip(names, stds, new, (result.coefficient, result.coefficient2)):
        intervals = _rescaled(intervals, name, center, std, center, wider)
    fields = dict(zip(("coefficient_std", "coefficient2_std"), map(float, new)))
    return result.replace(**fields, intervals=intervals,
                          coefficient_std_sys=float(math.sqrt(max(new[0] ** 2 - stds[0] ** 2, 0.0))))


def _rescaled(intervals: dict, name: str, center: float, std: float, new_center: float, new_std: float) -> dict:
    """Credible intervals of ``name`` moved from ``center`` to ``new_center`` and widened by ``new_std / std``."""
    if name not in intervals or not std > 0:
        return intervals
    factor = new_std / std
    moved = {level: [new_center + (v - center) * factor for v in bounds] for level, bounds in intervals[name].items()}
    return dict(intervals, **{name: moved})


def flat_check(result: CalibrationResult) -> CalibrationResult:
    """A coefficient the data cannot place inside the bounds is a flat objective, whatever the search said."""
    (lo, hi), *_ = result.bounds
    if math.isfinite(result.coefficient_std) and result.coefficient_std > 0.5 * (hi - lo) \
            and result.status is not Status.FLAT:
        return result.with_status(Status.FLAT)
    return result


def check_bounds(bounds, order: int) -> tuple[tuple[float, float], ...]:
    """``bounds`` as ``order`` pairs of finite floats ``lo < hi``; :class:`InputError` saying what is wrong."""
    try:
        bounds = tuple((float(lo), float(hi)) for lo, hi in bounds)
    except (TypeError, ValueError):
        raise InputError("bounds must be pairs (lo, hi) of numbers, one per coefficient") from None
    if len(bounds) != order:
        raise InputError(f"{len(bounds)} pair(s) of bounds for {order} coefficient(s)")
    for lo, hi in bounds:
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise InputError(f"bounds ({lo:g}, {hi:g}) do not bracket anything: need finite lo < hi")
    return bounds
