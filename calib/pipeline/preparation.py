"""The one-off stages of a capture: capture -> reference resampling -> spectrum -> peaks -> separation.

:func:`prepare` runs them (docs/model.md, section 4, steps 1-4), tests the end face for a tone to choose the
modulated clock (:class:`ClockTest`) and sets up the compensation problem of the primary target: the
:class:`Prepared` capture that every search strategy's objective, the order test and a stored calibration's
measurement run on.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field, fields, replace
from typing import Any, cast

import numpy as np

from calib.core.capture import Capture
from calib.core.errors import InputError, check_choice
from calib.core.physics import default_bounds
from calib.core.result import html_table
from calib.dsp.bands import phase_fit
from calib.dsp.spectrum import check_window, distance_spectrum, sidelobe_envelope

from .compensation import CLOCKS, AirProblem, air_problem
from .fit import BIAS_PER_BIN
from .likelihood import PosteriorModel, joint_model, target_model
from .objective import Objective
from .peaks import PEAK_REACH_BINS, Peak, PeakFit, Reflection, identify_peaks, max_chirp_per_metre
from .reference import STEP_FILL, ClockPhase, ReferenceResampled, resample_measurement
from .separation import START_DEGREE, Separated, separate
from .uncertainty import MAX_SNR_PER_SAMPLE, NoiseModel, noise_power, noise_variance, raw_noise_sigma

CLOCK_THRESHOLD = 16.27
"""The end face is not a tone when its phase's terms beyond the line (degrees 2 to :data:`START_DEGREE`) are
nonzero at p < 0.001 (chi-squared with 3 degrees of freedom)..."""


CLOCK_DISTANCE_FLOOR = 2e-4
"""...and when taking the end face for a tone would move the distance by more than this fraction of the
resolution ``c tau_ref / N`` (the distance scale from its mean frequency instead of its start's): a shift
nobody can see is no reason to leave the synthetic clock. The order test's floor is the same
(:data:`calib.calibration.order.ORDER_DISTANCE_FLOOR`)."""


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
        """What a result reports of the test: the clock chosen, the statistic, its threshold and the shift."""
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
        ``P`` near it (mean squared normalised noise amplitude, :func:`calib.pipeline.uncertainty.noise_power`).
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
        (:attr:`calib.pipeline.reference.ReferenceResampled.range_per_cycle_m`): the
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
        Empty, or why the end face is not sure (:func:`calib.pipeline.peaks.choose_peaks`).
    peak_roles : tuple of dict
        Every peak with its role and the evidence (:func:`calib.pipeline.peaks.choose_peaks`).
    reference_delay_std_relative : float
        ``tau_ref``'s relative uncertainty, as given (every distance is proportional to it).
    channel_skew_std_s : float
        The standard uncertainty of the channels' skew, as given (:func:`calib.calibration.single.with_skew`).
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
    peak_roles: tuple[dict[str, Any], ...] = ()
    reference_delay_std_relative: float = 0.0
    half_width_bins: float | None = None
    capture: Capture | None = field(default=None, repr=False, compare=False)
    channel_skew_std_s: float = 0.0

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
        """The primary target's distance beyond the end face on the reference-resampled axis (no compensation)."""
        return self.target.range_m - self.fiber.range_m

    def objective(self, order: int = 1, criterion: str = "amplitude", *, offset: float = 0.0) -> Objective:
        """The search's objective on the primary target: ``order`` coefficients, judged by ``criterion``; one
        coefficient's tied ``k2`` is ``2 k**2 + offset`` (:attr:`Objective.offset`)."""
        return Objective(self.problem, order=order, posterior=self.posterior_model, criterion=criterion,
                         offset=offset)

    def posterior_model(self, order: int = 1) -> PosteriorModel:
        """The posterior model of the primary target on the prepared clock (:mod:`calib.pipeline.likelihood`)."""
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
                           density=self.density, window=self.window, step=self.resampled.step,
                           search_bins=self.problem.search_bins)

    def with_search_bins(self, bins: float) -> Prepared:
        """The same preparation with the compensated peak searched within ``bins`` of its band's centre (every
        problem made from it too): room for a coefficient far from the fibre's (a moving target's chirp)."""
        return replace(self, problem=replace(self.problem, search_bins=float(bins)))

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
        criterion's spread. ``sigma`` (raw units): default :meth:`raw_noise_sigma`.
        """
        if self.capture is None:
            raise InputError("replicates need the capture: prepare it with calib.prepare(capture)")
        sigma = self.raw_noise_sigma() if sigma is None else sigma
        raw = self.capture.measurement
        noisy = replace(self.capture, measurement=raw + sigma * rng.standard_normal(raw.size))
        resampled = resample_measurement(noisy, clock=self.resampled.clock, step=self.resampled.step,
                                         skew_s=self.resampled.skew_s)
        settings = PrepareSettings(window=self.window, clock=self.problem.clock, density=self.density,
                                   fiber_range_m=self.fiber.range_m, target_range_m=self.target.range_m,
                                   half_width_bins=self.half_width_bins,
                                   reference_delay_std_s=self.reference_delay_std_relative * self.resampled.tau_ref_s,
                                   channel_skew_s=self.resampled.skew_s)
        return prepare_resampled(resampled, settings)

    def raw_noise_sigma(self) -> float:
        """White noise of the raw measurement channel (its units), from the band above its fastest beat
        (:func:`calib.pipeline.uncertainty.raw_noise_sigma`), no less than a 50 dB target leaves
        (:data:`calib.pipeline.uncertainty.MAX_SNR_PER_SAMPLE`, as for the Fisher covariance).

        Raises
        ------
        InputError
            When the beats fill the raw band (nothing but noise nowhere to read it from).
        """
        capture = cast("Capture", self.capture)      # set by prepare() (replicate() says so where it is not)
        fs = capture.fs
        # a beat whose power lies below the method's floor cannot raise the noise read above that floor
        least = self.target.amplitude / math.sqrt(MAX_SNR_PER_SAMPLE)
        audible = [p.frequency for p in self.peaks if p.amplitude > least]
        fastest = 2 * max(audible or [p.frequency for p in self.peaks]) / self.resampled.step \
            * self.resampled.clock.band_hz[1] / fs
        sigma = raw_noise_sigma(capture.measurement, above=1.25 * fastest)
        if not math.isfinite(sigma):
            raise InputError(f"the measurement's beats reach {fastest * fs:.4g} Hz of the {fs / 2:.4g} Hz band: "
                             "no noise-only band in the raw channel to set the replicates' noise from; "
                             "use --criterion amplitude")
        scale = capture.measurement_scale
        floor = self.target.amplitude / scale / math.sqrt(2 * MAX_SNR_PER_SAMPLE)     # the method's own accuracy
        return max(sigma, floor)

    def systematic_relative(self, coefficient: float = 0.0) -> float:
        """The distance's systematic uncertainty as a fraction of it: ``tau_ref``'s, the end-face clock's
        scale beyond its polynomial (:meth:`calib.pipeline.separation.Separated.fiber_start_excess`), and at
        ``coefficient`` where the sweep's count begins (:meth:`start_relative`)."""
        return math.hypot(self.reference_delay_std_relative, self.own_relative(coefficient))

    def own_relative(self, coefficient: float = 0.0) -> float:
        """The part of :meth:`systematic_relative` that is this capture's own, not ``tau_ref``'s (which the
        sweeps of one record share): the end-face clock's scale and where the count begins."""
        return math.hypot(self.clock_scale_relative(), self.start_relative(coefficient))

    def clock_scale_relative(self) -> float:
        """The end-face clock's scale beyond its polynomial, a fraction of the distance
        (:meth:`calib.pipeline.separation.Separated.fiber_start_excess`); 0 on the synthetic clock."""
        return self.separated.fiber_start_excess() if self.problem.clock == "end-face" else 0.0

    def start_relative(self, coefficient: float) -> float:
        """The distance's relative std from where the clock's count of half cycles begins
        (:attr:`calib.pipeline.reference.ClockPhase.start_half_cycles_std`: the light's onset, where a record
        starts dark or a sawtooth's sweep after its fly-back): a count ``n_s`` scales the distance by
        ``1 / (1 - 2 k n_s)`` (:meth:`distance_scale`), so a half cycle's error moves it by ``2 k`` of itself
        (0.29 nm of 6.5 m at the test bench's coefficient)."""
        std = self.resampled.clock.start_half_cycles_std
        if not std:
            return 0.0
        return abs(2.0 * coefficient * std / (1.0 - 2.0 * coefficient * self.resampled.start_index))

    def interference(self, fit: PeakFit | None = None, window: str | None = None) -> float:
        """The relative amplitude at a target (the primary unless ``fit``) of every other peak's sidelobes in
        ``window`` (default: the capture's): ``sum_j A_j W(d_j) / A``, ``W`` the window's sidelobe envelope
        (:func:`calib.dsp.spectrum.sidelobe_envelope`) ``d_j`` bins away.

        It is the dynamic range the window physically leaves: nothing on a Hann window at a few thousand bins,
        but a rectangular window's sidelobes fall as ``1 / (pi d)`` only, so an end face 55 dB above a target
        6.5 m beyond it leaks a ~0.3 % interference into the target's band, which the compensated target's
        noise does not show (docs/model.md, section 8). The bands are cut from the rectangular spectrum, so
        the rectangular window's interference lies in the target's band whatever the objective's window
        (there, at the record's ends: a Hann window's weights ignore it)."""
        fit = fit or self.target
        if not fit.amplitude > 0:
            return math.inf
        size = self.resampled.size
        others = [p for p in self.peaks if abs(p.frequency - fit.frequency) * size > 2 * PEAK_REACH_BINS]
        distance = np.array([(p.frequency - fit.frequency) * size for p in others])
        amplitude = np.array([p.amplitude for p in others])
        return float(np.sum(amplitude * sidelobe_envelope(window or self.window, distance))) / fit.amplitude

    def leakage_m(self, fit: PeakFit | None = None) -> float:
        """The std of what the other peaks' sidelobes in the capture's window (:meth:`interference`) do to a
        target's distance: a coherent interference of relative amplitude ``a`` can move a peak by ``a`` bins
        of the resampled record (:data:`calib.pipeline.fit.BIAS_PER_BIN`), a bound taken as a uniform
        distribution within it (GUM 4.3.7: the bound over sqrt(3))."""
        interference = self.interference(fit)
        size = self.resampled.size
        return BIAS_PER_BIN * interference * self.range_per_cycle_m / size / math.sqrt(3)

    def bridge_m(self, fit: PeakFit | None = None) -> float:
        """The std of what the clock's bridged fades (:attr:`calib.pipeline.reference.ClockPhase.bridges`) do to
        a target's distance (the primary unless ``fit``). A clock error ``e`` (rad of the reference) is a
        phase error ``2 f e / step`` of a target at ``f`` cycles per resampled sample; over a bridge's samples
        ``n`` it moves the fitted frequency by ``sum (n - c) e_n / (2 pi sum (n - c)**2)`` (``c`` the record's
        centre). The interpolation's own error, smooth over the bridge, is bounded by its largest std taken
        all of one sign (``sum |n - c|``); the laser's frequency noise, which the clock there no longer follows
        (the fit's residual jitter), as each sample's own (``sqrt(sum (n - c)**2)``). Bridges add in
        quadrature."""
        clock = self.resampled.clock
        if not clock.bridges:
            return 0.0
        fit = fit or self.target
        size, step = self.resampled.size, self.resampled.step
        ratio = 2.0 * abs(fit.frequency) / step
        centre = 0.5 * (size - 1)
        spread = size * (size**2 - 1) / 12.0                     # sum (n - c)**2 over the record
        variance = 0.0
        for bridge in clock.bridges:
            ends = np.abs(clock.phase[[int(bridge["first"]), int(bridge["stop"]) - 1]] - clock.phase[0])
            n = np.arange(math.floor(ends[0] / (math.pi * step)), math.ceil(ends[1] / (math.pi * step)) + 1) - centre
            smooth = float(bridge["std_rad"]) * float(np.sum(np.abs(n)))
            jitter = float(bridge["jitter_rad"]) * math.sqrt(float(np.sum(n**2)))
            variance += (ratio / (2 * math.pi * spread)) ** 2 * (smooth**2 + jitter**2)
        return math.sqrt(variance) * self.range_per_cycle_m

    def distance_scale(self, coefficient: float) -> float:
        """Air range of the record's first sample to that of the sweep start: 1 unless the clock was trimmed.

        A trimmed record starts ``n_s`` half cycles late, where the linear air
        phase is ``r (1 - 2 k n_s)``: the factor is ``1 / (1 - 2 k n_s)``.
        """
        start = self.resampled.start_index
        return 1.0 / (1.0 - 2.0 * coefficient * start) if start else 1.0


@dataclass(frozen=True)
class PrepareSettings:
    """The options of the one-off stages (:func:`prepare`), checked when made.

    Attributes
    ----------
    window : str
        Spectral window of every distance spectrum (``rectangular``, as the paper).
    clock : {"auto", "synthetic", "end-face"}
        Modulated clock (:mod:`calib.pipeline.compensation`). ``auto`` (default): the
        synthetic clock when the end face is a tone, else the end-face clock
        (:func:`choose_clock`). ``synthetic``: the fitted end-face tone, the paper's Discussion, which in
        white measurement noise reaches the joint-model bound. ``end-face``: the paper's main method, the
        measured end-face phase; better when the reference is noisy and the measurement clean (it cancels
        the clock jitter the two share).
    density : float, optional
        Synthetic clock density (half cycles per sample).
    fiber_range_m, target_range_m : float, optional
        Hints: approximate ranges (m) of the end face and of the target on the
        reference-resampled axis (the target's includes the fibre).
    half_width_bins : float, optional
        Band-pass half width (bins); default from the peak spacing.
    reference_delay_std_s : float
        Standard uncertainty of ``reference_delay_s`` (s): a systematic part of every distance.
    step : int, optional
        Reference half cycles per resampled sample; default from the two channels
        (:func:`calib.pipeline.reference.measurement_step`: 1 unless the measurement's beats lie far below the
        resampled Nyquist frequency). The result does not depend on it beyond its noise.
    channel_skew_s : float
        A known lag of the measurement channel behind the reference (s), taken out before resampling
        (:func:`calib.pipeline.reference.resample_measurement`); 0 by default, as one capture cannot see it.
    channel_skew_std_s : float
        The standard uncertainty of that lag (s): a systematic part of every distance on a sweep whose speed
        changes, in the budget (:func:`calib.calibration.single.with_skew`).
    peak_map : tuple of (float, str)
        The instrument's reflections, ``(range m, role)``, from a stored calibration: its end face is matched
        first, unless ``fiber_range_m`` is given (:func:`calib.pipeline.peaks.match_peak_map`).
    """

    window: str = "rectangular"
    clock: str = "auto"
    density: float | None = None
    fiber_range_m: float | None = None
    target_range_m: float | None = None
    half_width_bins: float | None = None
    reference_delay_std_s: float = 0.0
    step: int | None = None
    channel_skew_s: float = 0.0
    channel_skew_std_s: float = 0.0
    peak_map: tuple[tuple[float, str], ...] = ()

    def __post_init__(self) -> None:
        try:
            pairs = tuple((float(r), str(role)) for r, role in self.peak_map)
        except (TypeError, ValueError):
            raise InputError("peak_map must be pairs (range m, role), as a calibration file's peak_map holds") from None
        object.__setattr__(self, "peak_map", pairs)
        check_window(self.window)
        if not math.isfinite(self.channel_skew_s):
            raise InputError(f"channel_skew_s must be finite (s), got {self.channel_skew_s}")
        for name in ("reference_delay_std_s", "channel_skew_std_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise InputError(f"{name} must be >= 0 (s), got {value}")
        check_choice(self.clock, ("auto",) + CLOCKS, "clock")
        for name, (low, high, unit) in PREPARE_RANGES.items():
            value = getattr(self, name)
            if value is None:
                continue
            whole = name == "step"
            kind = f"a whole number of {unit}" if whole else f"a number ({unit})"
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
                    or (whole and not float(value).is_integer()) or not (low <= value <= high):
                raise InputError(f"{name} must be {kind} from {low:g} to {high:g}, got {str(value)[:60]!r}")
            object.__setattr__(self, name, int(value) if whole else float(value))


PREPARE_RANGES = {"step": (1, 4096, "half cycles (of the reference, a resampled sample)"),
                  "density": (1e-3, 1e3, "half cycles a sample"),
                  "fiber_range_m": (1e-6, 1e5, "m"), "target_range_m": (1e-6, 1e5, "m"),
                  "half_width_bins": (0.5, 1e7, "bins")}
"""The physical ranges of :class:`PrepareSettings`' numeric options (inclusive): wider than any bench, narrow
enough that no option asks for unbounded work."""


PREPARE_OPTIONS = tuple(f.name for f in fields(PrepareSettings))
"""Options of :func:`prepare` (the rest of :func:`calib.calibrate`'s go to the search): the fields of
:class:`PrepareSettings`."""


def prepare(capture: Capture, settings: PrepareSettings | None = None, *, reference_clock: ClockPhase | None = None,
            **options: Any) -> Prepared:
    """Run the one-off stages on a capture.

    Parameters
    ----------
    capture : Capture
    settings : PrepareSettings, optional
        The options, made and checked already; or give them by name (``**options``: the fields of
        :class:`PrepareSettings`, ``window=``, ``clock=``, ...).
    reference_clock : ClockPhase, optional
        The reference phase, when already taken (:func:`calib.pipeline.sweeps.find_sweeps` takes every sweep's
        at once).
    """
    settings = prepare_settings(settings, options)
    start = time.perf_counter()
    resampled = resample_measurement(capture, clock=reference_clock, step=settings.step,
                                     skew_s=settings.channel_skew_s)
    elapsed = time.perf_counter() - start
    prepared = prepare_resampled(resampled, settings)
    if settings.step is None and resampled.step > 1 and aliased(prepared):
        # a beat the raw periodogram missed came back from beyond the step's Nyquist frequency: every half cycle
        start = time.perf_counter()
        resampled = resample_measurement(capture, clock=resampled.clock, step=1, skew_s=settings.channel_skew_s)
        elapsed += time.perf_counter() - start
        prepared = prepare_resampled(resampled, settings)
    return replace(prepared, timings_s={"reference_resampling": elapsed, **prepared.timings_s}, capture=capture)


def prepare_settings(settings: PrepareSettings | None, options: dict[str, Any]) -> PrepareSettings:
    """``settings``, or the :class:`PrepareSettings` of ``options`` by name (one or the other)."""
    if settings is not None:
        if options:
            raise InputError(f"give the preparation's settings or its options {sorted(options)}, not both")
        return settings
    unknown = sorted(set(options) - set(PREPARE_OPTIONS))
    if unknown:
        raise InputError(f"the preparation takes no option(s) {unknown}; it takes {list(PREPARE_OPTIONS)}")
    return PrepareSettings(**options)


ALIAS_GUARD = 1.5
"""A peak above this many times :data:`calib.pipeline.reference.STEP_FILL` (cycles per resampled sample) in a record
resampled at a step > 1 cannot be a beat the step was chosen for: it is one aliased from beyond."""


def aliased(prepared: Prepared) -> bool:
    """Whether ``prepared``'s spectrum holds a peak its step did not leave room for (:data:`ALIAS_GUARD`)."""
    return any(p.frequency > ALIAS_GUARD * STEP_FILL for p in prepared.peaks)


def prepare_resampled(resampled: ReferenceResampled, settings: PrepareSettings) -> Prepared:
    """The stages of :func:`prepare` after reference resampling, on a resampled record."""
    window, clock, half_width_bins = settings.window, settings.clock, settings.half_width_bins
    timings: dict[str, float] = {}
    start = time.perf_counter()
    y = resampled.samples
    y -= y.mean()   # a DC offset's sidelobes would reach every band: take it out (a real offset, not a peak)
    range_per_cycle = resampled.range_per_cycle_m
    spec = distance_spectrum(y, window)
    (_, k_max), = default_bounds(resampled.tau_ref_s)
    choice = identify_peaks(spec, range_per_cycle_m=range_per_cycle, fiber_range_m=settings.fiber_range_m,
                            target_range_m=settings.target_range_m, peak_map=settings.peak_map,
                            max_chirp_per_m=max_chirp_per_metre(k_max, spec.size, range_per_cycle, resampled.step),
                            samples_per_point=np.diff(resampled.positions), step=resampled.step)
    timings["spectrum"] = time.perf_counter() - start

    start = time.perf_counter()
    fiber = choice.fiber.fit
    neighbours = [p.bin for p in choice.peaks]
    tone = (fiber.frequency, fiber.phasor) if np.isfinite(fiber.phasor) else None
    separate_bands = functools.partial(separate, spec.spectrum, spec.n_fft, spec.size, choice.fiber.peak.bin,
                                       neighbours_bins=neighbours, half_width_bins=half_width_bins, fiber_tone=tone)
    noise_near = functools.partial(noise_power, spec.noise_amplitude, size=spec.size, n_fft=spec.n_fft,
                                   exclude_bins=neighbours)

    def target(reflection: Reflection) -> Target:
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
                          clock=clock, density=settings.density, window=window, step=resampled.step)
    noise_fiber = noise_near(center_bin=choice.fiber.peak.bin, half_width_bins=max(primary.separated.half_widths_bins))
    timings["separation"] = time.perf_counter() - start
    return Prepared(resampled=resampled, n_fft=spec.n_fft, peaks=choice.peaks, fiber=fiber,
                    targets=(primary, *others), problem=problem, range_per_cycle_m=range_per_cycle, window=window,
                    noise_fiber=noise_fiber, timings_s=timings, density=settings.density, clock_test=clock_test,
                    ambiguity=choice.ambiguity, peak_roles=choice.roles, half_width_bins=half_width_bins,
                    reference_delay_std_relative=settings.reference_delay_std_s / resampled.tau_ref_s,
                    channel_skew_std_s=settings.channel_skew_std_s)


def clock_doubt(prepared: Prepared) -> str:
    """Why the prepared synthetic clock is wrong for this capture (its end face is no tone), or empty."""
    test = prepared.clock_test
    if prepared.problem.clock != "synthetic" or test is None or test.clock != "end-face":
        return ""
    return (f"statistic {test.statistic:.3g} > {test.threshold:.4g}, the end face's start frequency moves the "
            f"distance by {test.shift_m * 1e6:.3g} um")
