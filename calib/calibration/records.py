"""Records of several sweeps: a calibration of each, and one coefficient over all.

The sweeps are found by :func:`calib.pipeline.sweeps.find_sweeps`. Every sweep is resampled on its own
stretch of the one reference phase and calibrated as a capture of its own. They share the fibre, so their
coefficients are one: in the frame of the first sweep (``n`` reference half
cycles from its start, where ``reference_delay_s`` is given) the air phase is
``pi r n (1 - k n + k2 n**2)``, and a sweep that starts at ``n = N`` of that
frame, in the same direction or reversed (``d = +1, -1``), carries in its own
frame (``m`` half cycles from its start)::

    q   = 1 - 2 k N + 3 k2 N**2          (its start's delay is tau_ref / q)
    k'  = d (k - 3 k2 N) / q,   k2' = k2 / q,   r' = r q

(the cubic phase expanded about ``N``: exact within the model). A triangle's
turn is cut symmetrically about its turning point (where the raw reference
is even in time), so the reversed sweep starts where the one before it ended;
a sawtooth's sweeps start where the first did (``N = 0``, the laser's repeated
start frequency). The joint coefficient maximises the sum of the sweeps'
log-likelihoods (:func:`calib.calibration.joint.joint_search`); each sweep's
distance is its own at the mapped coefficient, divided by ``q``, with the
joint coefficient's covariance carried through both. All sweeps use the
first's clock; on the end-face clock the coefficient is the delay fibre's,
and ``q`` is corrected to the reference's by the ratio of the sweep's
end-face start frequency to the first's (:func:`_end_face_scales`). Sweeps whose distances
disagree beyond their uncertainties (a moving target, a sawtooth that does not
restart where it started) give a status that says so.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from calib.core.capture import Capture
from calib.core.errors import InputError
from calib.core.fileio import jsonable
from calib.core.result import Status
from calib.pipeline.sweeps import SweepLayout, find_sweeps, select, sweep_capture

from .settings import SearchSettings, Settings
from .single import motion_sensitivity

if TYPE_CHECKING:
    from calib.core.result import CalibrationResult
    from calib.pipeline.preparation import Prepared, PrepareSettings
    from estimators import Estimator

    from .joint import JointSearch

CONSISTENCY_P = 1e-3
"""Sweeps whose distances scatter more than chi-squared allows at this p-value disagree."""


@dataclass(frozen=True)
class SweepsResult:
    """The calibration of a record of sweeps: one coefficient (the first sweep's frame), a record per sweep,
    and the sweeps' combined distance."""

    layout: SweepLayout
    joint: Any
    sweeps: list[dict[str, Any]]
    distance_m: float
    distance_std_m: float
    chi2: float
    status: Status
    message: str
    elapsed_s: float
    clock: str = "synthetic"
    fiber_range_m: float = math.nan
    reference_fwhm_m: float = math.nan
    fwhm_m: float = math.nan
    covariance: np.ndarray | None = field(default=None, repr=False)
    method: str = "sweep"
    targets: tuple = ()
    motion: dict[str, Any] = field(default_factory=dict)
    uncertainty_budget: dict[str, Any] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """Whether the status is a successful one (the joint search converged and the sweeps agree)."""
        return self.status.success

    @property
    def order(self) -> int:
        """The number of shared coefficients."""
        return self.joint.order

    @property
    def coefficient2(self) -> float:
        """The shared ``k2`` (first sweep's frame)."""
        return self.joint.coefficient2

    @property
    def coefficient2_std(self) -> float:
        """Its std (NaN for one coefficient)."""
        return self.joint.coefficient2_std

    def coefficient_covariance_matrix(self) -> np.ndarray:
        """Covariance of the shared coefficient(s): what a stored calibration keeps
        (:meth:`calib.Calibration.from_result` takes this result as it takes a single one)."""
        return np.asarray(self.covariance)

    @property
    def coefficient(self) -> float:
        """The shared ``k`` (first sweep's frame)."""
        return self.joint.coefficient

    @property
    def coefficient_std(self) -> float:
        """Its std, with what the sweeps' choice of order leaves open."""
        return self.joint.coefficient_std

    @property
    def coefficient_std_stat(self) -> float:
        """The joint model's own std of ``k``."""
        return self.joint.coefficient_std_stat

    def to_dict(self) -> dict[str, Any]:
        """The result as plain JSON values, with a record per sweep."""
        joint = self.joint
        return jsonable({
            "coefficient": joint.coefficient, "coefficient_std": joint.coefficient_std,
            "coefficient_std_stat": joint.coefficient_std_stat,
            "coefficient2": joint.coefficient2, "coefficient2_std": joint.coefficient2_std, "order": joint.order,
            "distance_m": self.distance_m, "distance_std_m": self.distance_std_m,
            "success": self.success, "status": self.status.name.lower(), "message": self.message,
            "sweep_count": len(self.layout), "shape": self.layout.shape, "sweeps_chi2": self.chi2,
            "method": self.method, "clock": self.clock, "fiber_range_m": self.fiber_range_m,
            "nfev": joint.nfev, "elapsed_s": self.elapsed_s, "sweeps": self.sweeps,
            "dropped": self.layout.dropped or None, "motion": self.motion or None,
            "uncertainty_budget": self.uncertainty_budget,
            **{k: self.motion.get(k) for k in ("velocity_m_per_s", "velocity_std_m_per_s", "distance_time_s")
               if k in self.motion}})

    def summary(self, header: str = "", truth: dict[str, Any] | None = None) -> str:
        """A few lines for a person: the layout, status, coefficient, combined distance and each sweep's; with
        ``truth`` (a simulation's), how far off the coefficient and distance are in sigmas."""
        um = 1e6
        lines = [header] if header else []
        lines += [f"{self.layout.describe()}",
                  f"status: {self.status.name.lower()} ({self.message})",
                  f"coefficient k = {self.coefficient:.6e} +- {self.coefficient_std:.2e} (first sweep's frame)",
                  f"distance = {self.distance_m:.9f} m +- {self.distance_std_m * um:.3f} um "
                  f"(over {len(self.sweeps)} sweeps, chi2 {self.chi2:.2f})"]
        if self.motion:
            lines.append(f"motion: {self.motion['note']}")
        for i, s in enumerate(self.sweeps):
            lines.append(f"  sweep {i} ({s['direction']}, {s['start_s']:.6g}-{s['stop_s']:.6g} s): k' "
                         f"{s['coefficient']:.6e}, distance {s['distance_m']:.9f} m +- "
                         f"{s['distance_std_m'] * um:.3f} um ({s['single_status']})")
        from calib.core.budget import budget_lines

        lines += budget_lines(self.uncertainty_budget)
        if truth:
            air = truth.get("target_air_ranges_m") or [math.nan]
            lines.append(f"truth: k = {truth['coefficient']:.6e} (off by "
                         f"{(self.coefficient - truth['coefficient']) / self.coefficient_std:+.2f} sigma), distance "
                         f"{air[0]:.9f} m (off by {(self.distance_m - air[0]) / self.distance_std_m:+.2f} sigma)")
        return "\n".join(lines)


def calibrate_sweeps(capture: Capture, *, layout: SweepLayout | None = None, settings: Settings | None = None,
                     **options: Any) -> SweepsResult:
    """One coefficient over the sweeps of ``capture`` (:func:`find_sweeps`), a distance each and combined.

    ``options`` (or ``settings``, :class:`calib.calibration.settings.Settings`): ``sweeps``, ``"auto"`` (all
    full sweeps) or how many of the first to use, or ``sweep_index``; ``order``; ``bounds``, for the first
    sweep's coefficient; and the preparation's (:class:`calib.pipeline.preparation.PrepareSettings`). The
    search is the default one (the joint likelihood's, from each sweep's own dense sweep). ``layout``: the
    sweeps, found already.
    """
    from .joint import FrameMap, OppositeSigns, joint_search
    from .single import given_settings

    settings = given_settings(settings, "sweep", options, lambda: Settings.build(**options))
    start = time.perf_counter()
    full = layout or find_sweeps(capture)
    check_default_search(full, settings.search)
    layout = select(full, settings.sweeps, settings.sweep_index)
    prepared, origin = prepare_sweeps(capture, full, layout, settings.prepare)
    both = len({s.direction for s in layout.spans}) > 1     # up and down: a moving target's chirp is told
    if both:        # that chirp moves each sweep's own compensated peak further from its band's centre
        from calib.pipeline.compensation import SEARCH_HALF_WIDTH_BINS

        from .joint import CHIRP_ROOM

        prepared = [p.with_search_bins(CHIRP_ROOM * SEARCH_HALF_WIDTH_BINS) for p in prepared]
    order = settings.search.order
    if order is None and any(s.direction < 0 for s in layout.spans):
        order = 2       # up and down sweeps differ by beta3's dispersion slope: k2 is free (module docstring)
    maps = [FrameMap(s.direction, s.frame_start) for s in layout.spans]
    try:
        search = joint_search(prepared, order=order, bounds=settings.search.bounds, maps=maps, chirp=both)
    except OppositeSigns as opposite:
        return disagreeing(capture, layout, prepared, opposite, time.perf_counter() - start)
    d, cov, spread, records, parts = sweep_distances(capture, layout, prepared, search, origin)
    # weighed with each sweep's leakage its own (a common error taken as known multiples of one would be solved
    # for and extrapolated, with negative weights where the sweeps' leakages differ); its variance with the
    # leakage fully correlated, which averaging does not reduce
    times, speeds, offsets = sweep_times(capture, layout, prepared, search.coefficients.coefficient,
                                         search.coefficients.coefficient2)
    wavelength = settings.wavelength_of(capture)
    prior = (settings.target_velocity_m_per_s, settings.target_velocity_std_m_per_s) if settings.moving else None
    motion = motion_fit(d, spread, cov, times, speeds, [s.direction for s in layout.spans], wavelength, offsets,
                        prior)
    if motion:      # up- and down-sweeps: the distance at an instant and the velocity (or Doppler shift)
        motion["tau_ref_s"] = prepared[0].resampled.tau_ref_s
        combined, combined_var, chi2 = motion["distance_m"], motion["distance_std_m"] ** 2, motion["chi2"]
    else:
        combined, combined_var, chi2 = combined_distance(d, spread, variance_cov=cov)
    tau_rel = prepared[0].reference_delay_std_relative      # one reference delay: all sweeps' distances scale
    combined_std = math.hypot(math.sqrt(combined_var), tau_rel * abs(combined))
    budget = record_budget(parts, np.array(motion["distance_weights"]) if motion else gls_estimator(
        spread, np.ones((d.size, 1)))[0], prepared[0].resampled.tau_ref_s, tau_rel, combined,
        prior, motion.get("prior_gain_s", 0.0) if motion else 0.0)
    for record in records:
        record["distance_std_m"] = math.hypot(record["distance_std_m"], tau_rel * abs(record["distance_m"]))
    status, message = sweeps_status(search, layout, d, records, chi2, motion)
    shared = search.coefficients
    own, stds = search.coefficient_stds()                  # with the spread the captures' choice of order adds
    k, k2, k_std = shared.coefficient, shared.coefficient2, float(stds[0])
    if prior is not None and search.chirp is None and wavelength is not None and motion \
            and math.isfinite(float(speeds[0])) and d[0] != 0:
        # sweeps one way, a velocity given: their shared k carries the chirp v puts on each (single.with_motion)
        from calib.core.physics import motion_chirp, without_chirp

        per_v = motion_chirp(1.0, float(speeds[0]), prepared[0].resampled.tau_ref_s, float(d[0]))
        k, k2 = without_chirp(k, k2, prior[0] * per_v, shared.order)
        k_std = math.hypot(k_std, abs(per_v) * prior[1])
        motion.update(coefficient_shift=k - shared.coefficient, chirp_per_velocity=per_v)
    joint = _Joint(coefficient=k, coefficient_std=k_std, coefficient2=k2,
                   coefficient2_std=float(stds[1]) if shared.order == 2 else math.nan, order=shared.order,
                   nfev=search.nfev, coefficient_std_stat=float(own[0]))
    first = prepared[0]
    if motion:
        motion["distance_std_m"] = combined_std
    else:
        motion = motion_sensitivity(speeds, wavelength, offsets)
    return SweepsResult(layout=layout, joint=joint, sweeps=records, distance_m=combined, distance_std_m=combined_std,
                        chi2=chi2, status=status, message=message, elapsed_s=time.perf_counter() - start, motion=motion,
                        clock=first.problem.clock, fiber_range_m=first.fiber.range_m,
                        reference_fwhm_m=first.fiber.fwhm_m, fwhm_m=records[0]["fwhm_m"],
                        covariance=shared.covariance, method=f"sweep, joint over {d.size} sweeps",
                        uncertainty_budget=budget)


def record_budget(parts: Mapping[str, np.ndarray], weights: np.ndarray, tau_ref_s: float, tau_relative: float,
                  distance_m: float, prior: tuple[float, float] | None = None, gain_s: float = 0.0) -> dict[str, Any]:
    """The GUM budget of a record's combined distance (:mod:`calib.core.budget`): the distance is linear in the
    sweeps' distances (``weights``: the GLS estimator's row, the velocity prior's gain taken in), so each cause
    of their covariance (``parts``, :func:`sweep_distances`) gives ``w' C_j w``; a velocity given adds its std
    through the prior's gain (``gain_s``, m per m/s), and ``tau_ref`` scales every sweep alike. Its combined
    uncertainty is the record's ``distance_std_m``."""
    from calib.core.budget import Contribution, budget

    rows = [Contribution(name, math.sqrt(max(float(weights @ part @ weights), 0.0)), kind="A" if "noise" in name
                         else "B") for name, part in parts.items()]
    if prior is not None:
        rows.append(Contribution("target velocity (--target-velocity-std)", prior[1], "m/s", gain_s))
    rows.append(Contribution("reference delay tau_ref (--reference-delay-std)", tau_relative * tau_ref_s, "s",
                             distance_m / tau_ref_s))
    return budget(rows)


def disagreeing(capture: Capture, layout: SweepLayout, prepared: Sequence[Prepared], opposite: Any,
                elapsed_s: float) -> SweepsResult:
    """The result of a record whose sweeps share no coefficient (their own coefficients, in the first sweep's
    frame, have opposite signs: :class:`calib.calibration.joint.OppositeSigns`): status ``sweeps``, each
    sweep's calibration alone, no combined distance. A target moving during the sweeps does this: its range's
    change chirps an up-sweep and a down-sweep oppositely (docs/model.md, section 7)."""
    records = [{**span.record(capture.fs), "coefficient": k, "distance_m": r.distance_m,
                "distance_std_m": r.distance_std_m, "fwhm_m": r.fwhm_m, "single_coefficient": r.coefficient,
                "single_coefficient_std": r.coefficient_std, "single_distance_m": r.distance_m,
                "single_distance_std_m": r.distance_std_m, "single_status": r.status.name.lower()}
               for span, r, k in zip(layout.spans, opposite.single, opposite.signed)]
    listed = ", ".join(f"{k:.4g}" for k in opposite.signed)
    message = (f"the sweeps' own coefficients have opposite signs in the first sweep's frame ({listed}): they share "
               "no coefficient. A target moving during the sweeps chirps up- and down-sweeps oppositely; so does "
               "a fibre that changed between them. Each sweep's calibration alone is listed")
    order = max(r.order for r in opposite.single)
    joint = _Joint(coefficient=math.nan, coefficient_std=math.nan, coefficient2=math.nan, coefficient2_std=math.nan,
                   order=order, nfev=sum(r.nfev for r in opposite.single))
    first = prepared[0]
    return SweepsResult(layout=layout, joint=joint, sweeps=records, distance_m=math.nan, distance_std_m=math.nan,
                        chi2=math.nan, status=Status.SWEEPS, message=message, elapsed_s=elapsed_s,
                        clock=first.problem.clock, fiber_range_m=first.fiber.range_m,
                        reference_fwhm_m=first.fiber.fwhm_m, fwhm_m=records[0]["fwhm_m"],
                        method=f"sweep, {len(records)} sweeps alone")


def prepare_sweeps(capture: Capture, full: SweepLayout, layout: SweepLayout,
                   settings: PrepareSettings) -> tuple[list[Prepared], Prepared | None]:
    """Each sweep of ``layout`` prepared on its stretch of the reference phase, all with the first's clock and
    step (one coefficient's meaning; the end-face start frequencies are compared); and the record's first sweep
    (the frame's), prepared, where the end-face clock needs it and ``layout`` left it out."""
    from calib.pipeline.preparation import prepare

    first = prepare(sweep_capture(capture, layout.spans[0]), settings, reference_clock=layout.spans[0].clock)
    same = replace(settings, clock=first.problem.clock, step=first.resampled.step)
    prepared = [first] + [prepare(sweep_capture(capture, s), same, reference_clock=s.clock)
                          for s in layout.spans[1:]]
    origin = None
    if first.problem.clock == "end-face" and layout.spans[0] is not full.spans[0]:
        origin = prepare(sweep_capture(capture, full.spans[0]), same, reference_clock=full.spans[0].clock)
    return prepared, origin


def sweep_distances(capture: Capture, layout: SweepLayout, prepared: Sequence[Prepared], search: JointSearch,
                    origin: Prepared | None) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]],
                                                      dict[str, np.ndarray]]:
    """Each sweep's distance in the first sweep's frame at the joint coefficient(s), their covariance (each
    one's own noise and systematic terms, the shared coefficients' through their slopes, the first sweep's
    end-face frequency and the window's leakage they share), the same with each sweep's leakage its own (for
    their consistency), a record per sweep (its times, direction, own coefficient and distance, and its calibration
    alone), and the covariance's parts by cause (they sum to it: the rows of the record's budget)."""
    shared = search.coefficients
    scales, common = _end_face_scales(prepared, origin)
    distances, gradients, conditional, leakage, records = [], [], [], [], []
    for i, (span, p, r) in enumerate(zip(layout.spans, prepared, search.single)):
        distance, gradient, variance, fwhm, leak = _sweep_distance(p, search, i, scales[i][:2])
        leakage.append(leak)
        distances.append(distance)
        gradients.append(gradient)
        conditional.append(variance)
        records.append({**span.record(capture.fs), "coefficient": search.own(i).coefficient,
                        "distance_m": distance, "fwhm_m": fwhm, "single_coefficient": r.coefficient,
                        "single_coefficient_std": r.coefficient_std, "single_distance_m": r.distance_m,
                        "single_distance_std_m": r.distance_std_m, "single_status": r.status.name.lower()})
    d = np.array(distances)
    g = np.array(gradients)
    shares = d * np.array([sc[2] for sc in scales])                # the first sweep's end-face frequency
    # the end face's sidelobes leak into every sweep's target band (one scene, one geometry), by an amount
    # that moves with where each sweep's record begins in the beats: for the combined distance's variance
    # taken as fully correlated, so that averaging sweeps does not average it away (8 sweeps of a sawtooth at
    # 40 dB: all 17-69 nm short, a 57 nm leakage each; as independent terms the mean was 3 sigma off), for
    # the weights and the sweeps' consistency as each one's own (its spread between sweeps is no disagreement)
    joint_cov = search.full_covariance if search.full_covariance is not None else shared.covariance
    base = np.diag(conditional) + g @ joint_cov @ g.T + common * np.outer(shares, shares)
    leaked = np.asarray(leakage)
    cov, spread = base + np.outer(leaked, leaked), base + np.diag(leaked**2)
    for record, var in zip(records, np.diag(cov)):
        record["distance_std_m"] = math.sqrt(var)
    parts = {"each sweep's own noise and systematic terms": np.diag(conditional),
             "the shared coefficients (joint fit)": g @ joint_cov @ g.T,
             "the first sweep's end-face frequency (shared)": common * np.outer(shares, shares),
             "window leakage of the other peaks (common to the sweeps)": np.outer(leaked, leaked)}
    return d, cov, spread, records, parts


def generalised_least_squares(d: np.ndarray, cov: np.ndarray, design: np.ndarray, *,
                              variance_cov: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """``d = design @ beta`` by generalised least squares with ``d``'s covariance ``cov``: ``beta``, its covariance
    (with ``variance_cov``: under that covariance instead, ``A V A'`` with ``A`` the estimator ``cov`` gives) and
    the residuals' chi-squared."""
    inv = np.linalg.inv(cov)
    x = np.atleast_2d(np.asarray(design, dtype=float).T).T
    estimator = gls_estimator(cov, x, inv)
    beta = estimator @ d
    var = estimator @ (cov if variance_cov is None else variance_cov) @ estimator.T
    residual = d - x @ beta
    return beta, var, float(residual @ inv @ residual)


def gls_estimator(cov: np.ndarray, design: np.ndarray, inverse: np.ndarray | None = None) -> np.ndarray:
    """The generalised least-squares estimator ``(X' C^-1 X)^-1 X' C^-1`` of ``design`` ``X`` under ``cov``
    ``C`` (``inverse``: ``C^-1``, where known): its rows are each coefficient's weights on the data."""
    inv = np.linalg.inv(cov) if inverse is None else inverse
    x = np.atleast_2d(np.asarray(design, dtype=float).T).T
    return np.linalg.solve(x.T @ inv @ x, x.T @ inv)


def combined_distance(d: np.ndarray, cov: np.ndarray, *,
                      variance_cov: np.ndarray | None = None) -> tuple[float, float, float]:
    """The generalised least-squares mean of the distances ``d`` with covariance ``cov``, its variance, and the
    distances' chi-squared about it; with ``variance_cov``, the same mean's variance under that covariance
    instead (``w' V w``, ``w`` the weights ``cov`` gives)."""
    beta, var, chi2 = generalised_least_squares(d, cov, np.ones((d.size, 1)), variance_cov=variance_cov)
    return float(beta[0]), float(var[0, 0]), chi2


def sweep_times(capture: Capture, layout: SweepLayout, prepared: Sequence[Prepared], k: float = 0.0,
                k2: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each sweep's instant (s, from the record's start), speed (Hz/s) and start's optical frequency above the
    first sweep's (Hz), as its distance sees them (:func:`calib.pipeline.reference.optical_sweep`, in the first
    sweep's frame, through the shared coefficients): the chirp a moving target's range puts on a sweep goes
    into its ``k``, as dispersion's does."""
    from calib.pipeline.reference import optical_sweep

    times, speeds, offsets = [], [], []
    for span, p in zip(layout.spans, prepared):
        start, speed, offset = optical_sweep(span.clock, capture.fs, p.resampled.tau_ref_s, k, k2,
                                             frame_start=span.frame_start, direction=span.direction)
        times.append(span.start / capture.fs + start)
        speeds.append(speed)
        offsets.append(offset)
    return np.array(times), np.array(speeds), np.array(offsets)


def motion_fit(d: np.ndarray, cov: np.ndarray, variance_cov: np.ndarray, times: np.ndarray, speeds: np.ndarray,
               directions: Sequence[int], wavelength_m: float | None,
               offsets: np.ndarray | None = None, prior: tuple[float, float] | None = None) -> dict[str, Any]:
    """A target moving at ``v`` in a record of up- and down-sweeps (a triangle): each sweep's distance is
    ``R(t_i) + s_i v nu_i / mu_i`` (docs/model.md, section 8), its range at its start ``t_i``
    (:func:`sweep_times`) plus the Doppler shift's range, of the sign of its direction ``s_i`` (relative to the
    first sweep, taken as rising in optical frequency: the reference's beat cannot tell) and ``nu_i / mu_i``
    seconds (~300 s at 1550 nm and 0.6 THz/s), ``nu_i`` the sweep's start's optical frequency: the wavelength's
    (the first sweep's start) plus ``offsets`` (:func:`sweep_times`). With ``wavelength_m``: the distance at the
    sweeps' mean instant and ``v``, by generalised least squares over the sweeps (``cov`` weighs,
    ``variance_cov`` gives their covariance), with their covariance; without it, the Doppler shift ``f_D = 2 v
    nu0 / c`` in Hz, the range's own change between sweeps left out (``mu / nu0`` of the Doppler term: ~0.3 %
    a second). Empty where every sweep runs one way: ``v`` is then not separable from the distance, whose
    sensitivity to it (``nu0 / mu``) the record says (:func:`motion_sensitivity`) -- unless ``prior``, a
    velocity and its std known from outside (:attr:`Settings.target_velocity_m_per_s`; with ``wavelength_m``),
    joins the fit (:func:`with_velocity_prior`): on a sawtooth the between-sweep change of the range and the
    prior then give both, on a triangle the prior narrows the Doppler's ``v``, and a fit ``v`` that disagrees
    with the prior at :data:`CONSISTENCY_P` is the status ``sweeps`` (:func:`sweeps_status`)."""
    from calib.core.physics import C_M_PER_S

    signs = np.asarray(directions, dtype=float)
    both = bool(np.any(signs > 0) and np.any(signs < 0))
    known = prior is not None and wavelength_m is not None
    if not (both or known) or not np.all(np.isfinite(speeds)):
        return {}
    t0 = float(np.mean(times))
    if wavelength_m is not None:
        nu = C_M_PER_S / wavelength_m + (np.zeros(d.size) if offsets is None else offsets)
        design = np.column_stack([np.ones(d.size), (times - t0) + signs * nu / speeds])
    else:
        design = np.column_stack([np.ones(d.size), signs * C_M_PER_S / (2 * speeds)])
    if both or (d.size > 1 and np.ptp(times) > 0):
        beta, var, chi2 = generalised_least_squares(d, cov, design, variance_cov=variance_cov)
        fitted = (float(beta[1]), math.sqrt(var[1, 1]))
        estimator = gls_estimator(cov, design)
        weights, gain = estimator[0], 0.0
        if known and prior is not None and var[1, 1] + prior[1] ** 2 > 0:
            gain = float(var[0, 1] / (var[1, 1] + prior[1] ** 2))
            weights = weights - gain * estimator[1]
            beta, var, z = with_velocity_prior(beta, var, *prior)
    else:       # one instant (one sweep of the record): the velocity is the one given, nothing fits it
        assert prior is not None
        x = design[:, 1]
        weights = gls_estimator(cov, np.ones(d.size))[0]
        gain = -float(weights @ x)
        moved = d - prior[0] * x
        level = float(weights @ moved)
        residual = moved - level
        chi2 = float(residual @ np.linalg.solve(cov, residual))
        beta = np.array([level, prior[0]])
        var = np.array([[float(weights @ variance_cov @ weights) + (gain * prior[1]) ** 2, gain * prior[1] ** 2],
                        [gain * prior[1] ** 2, prior[1] ** 2]])
        fitted, z = (math.nan, math.nan), 0.0
    out: dict[str, Any] = {"model": "R(t) + s v nu0 / mu", "distance_m": float(beta[0]),
                           "distance_std_m": math.sqrt(var[0, 0]), "distance_time_s": t0, "chi2": chi2,
                           "dof": d.size - 2, "sweep_times_s": times.tolist(), "sweep_speeds_hz_per_s": speeds.tolist(),
                           "sweep_distances_m": d.tolist(), "distance_weights": weights.tolist(),
                           "prior_gain_s": gain}
    if wavelength_m is not None:
        given = "" if prior is None else (
            f", the velocity given ({prior[0]:.4g} +- {prior[1]:.2g} m/s; one instant: nothing else gives it)"
            if math.isnan(fitted[0]) else
            f", with the velocity given ({prior[0]:.4g} +- {prior[1]:.2g} m/s; the sweeps' own {fitted[0]:.4g} +- "
            f"{fitted[1]:.2g} m/s)")
        out.update(velocity_m_per_s=float(beta[1]), velocity_std_m_per_s=math.sqrt(var[1, 1]),
                   distance_velocity_covariance=float(var[0, 1]), wavelength_m=wavelength_m,
                   velocity_fit_m_per_s=fitted[0], velocity_fit_std_m_per_s=fitted[1],
                   note=f"v = {beta[1]:.4g} +- {math.sqrt(var[1, 1]):.2g} m/s (positive: receding, the first sweep "
                        f"rising in frequency){given}; the distance at t = {t0:.4g} s")
        if prior is not None:
            out.update(velocity_given_m_per_s=prior[0], velocity_given_std_m_per_s=prior[1], velocity_prior_z=z,
                       separable=both)
    else:
        out.update(doppler_hz=float(beta[1]), doppler_std_hz=math.sqrt(var[1, 1]),
                   note=f"Doppler shift {beta[1]:.4g} +- {math.sqrt(var[1, 1]):.2g} Hz (give --wavelength for the "
                        f"velocity); the distance at t = {t0:.4g} s")
    return out


def with_velocity_prior(beta: np.ndarray, var: np.ndarray, velocity: float,
                        std: float) -> tuple[np.ndarray, np.ndarray, float]:
    """``(distance, v)`` estimated as ``beta`` with covariance ``var``, updated by a velocity known from outside
    as ``velocity +- std`` (a Gaussian measurement of ``v``: the Kalman update with ``H = (0, 1)``; ``std = 0``
    conditions on it): the updated pair, its covariance, and the z of the fit's ``v`` against the given one."""
    spread = var[1, 1] + std ** 2
    gain = var[:, 1] / spread
    z = (float(beta[1]) - velocity) / math.sqrt(spread) if spread > 0 else 0.0
    return beta + gain * (velocity - beta[1]), var - np.outer(gain, var[1, :]), z


def sweeps_status(search: JointSearch, layout: SweepLayout, d: np.ndarray, records: Sequence[Mapping[str, Any]],
                  chi2: float, motion: dict[str, Any] | None = None) -> tuple[Status, str]:
    """Converged unless the joint search or a sweep alone did not, or the sweeps disagree beyond chi-squared at
    :data:`CONSISTENCY_P` on the distance (``sweeps``) or the coefficient (``sweeps``, or ``order`` where
    up- and down-sweeps need the second coefficient); the message says which."""
    import scipy.stats

    from .joint import joint_status

    motion = motion or {}
    labels = [f"sweep {i}" for i in range(len(layout.spans))]
    dof = d.size - (2 if motion else 1)
    p_value = float(scipy.stats.chi2.sf(chi2, dof)) if dof > 0 else 1.0
    status, message = joint_status(search, labels)
    if status is Status.CONVERGED and p_value < CONSISTENCY_P:
        status = Status.SWEEPS
        message = (f"the sweeps' distances disagree (chi2 {chi2:.1f} over {dof} degrees of freedom, p "
                   f"{p_value:.2g}): " + ", ".join(f"{x:.9f} +- {s['distance_std_m'] * 1e6:.3f} um"
                                                  for x, s in zip(d, records)))
    disagree = _coefficient_spread(search, motion) if status is Status.CONVERGED else ""
    if disagree:
        reversed_sweeps = any(s.direction < 0 for s in layout.spans)
        status = Status.ORDER if search.coefficients.order == 1 and reversed_sweeps else Status.SWEEPS
        message = disagree + ("; up- and down-sweeps differ by third-order dispersion: use --order 2"
                              if status is Status.ORDER else "")
    elif status is Status.CONVERGED and _refuted(motion, "velocity_prior_z"):
        status = Status.SWEEPS
        message = (f"the sweeps' own velocity ({motion['velocity_fit_m_per_s']:.4g} +- "
                   f"{motion['velocity_fit_std_m_per_s']:.2g} m/s) and the one given "
                   f"({motion['velocity_given_m_per_s']:.4g} +- {motion['velocity_given_std_m_per_s']:.2g} m/s) "
                   f"disagree by {motion['velocity_prior_z']:.1f} sigma: the target does not move as given")
    elif status is Status.CONVERGED and _refuted(motion, "chirp_doppler_z"):
        status = Status.SWEEPS
        message = (f"the target's velocity from the Doppler shift ({motion['velocity_m_per_s']:.4g} m/s) and from "
                   f"the chirp its range's change puts on each sweep ({motion['velocity_from_chirp_m_per_s']:.4g} "
                   f"m/s) disagree by {motion['chirp_doppler_z']:.1f} sigma: the wavelength given is not the laser's, "
                   "or the target does not move steadily")
    elif status is Status.CONVERGED:
        message = f"one coefficient over {d.size} sweeps ({layout.shape})" + (
            f"; {motion['note']}" if motion else "")
    return status, message


def _refuted(motion: Mapping[str, Any], key: str) -> bool:
    """Whether the z statistic ``motion[key]`` (two values of the velocity against each other) lies beyond
    :data:`CONSISTENCY_P`, two-sided; ``False`` where it was not formed."""
    return key in motion and math.erfc(abs(motion[key]) / math.sqrt(2)) < CONSISTENCY_P


@dataclass(frozen=True)
class _Joint:
    coefficient: float
    coefficient_std: float
    coefficient2: float
    coefficient2_std: float
    order: int
    nfev: int
    coefficient_std_stat: float = math.nan


def _coefficient_spread(search: JointSearch, motion: dict[str, Any] | None = None) -> str:
    """Empty, or how the sweeps' own coefficients, carried to the first sweep's frame (with their covariance,
    through the inverse of each map's Jacobian), scatter about the joint ones beyond chi-squared at
    :data:`CONSISTENCY_P`. A moving target's chirp, where the joint search fitted it (:attr:`JointSearch.chirp`,
    up- and down-sweeps), is taken out of each sweep's own ``k`` first (one degree of freedom less); with
    ``motion`` (:func:`motion_fit`) the velocity it gives, ``-2 |mu| tau_ref R chirp`` (no wavelength needed),
    and, where the Doppler term gave one, their agreement, are written into it."""
    shared = search.coefficients
    order = shared.order
    joint = np.array([shared.coefficient, shared.coefficient2][:order])
    from calib.core.physics import motion_chirp, without_chirp

    rows = []
    for i, (m, r) in enumerate(zip(search.maps, search.single)):
        chirp = search.chirp_of(i)
        fibre = without_chirp(r.coefficient, r.coefficient2, chirp, order)  # the fibre's, as seen
        frame = np.array(m.shared(*fibre, order)[:order])
        inverse = np.linalg.inv(m.jacobian(*m.shared(*fibre, order), order))
        # without_chirp's own Jacobian: k2 - 2 (k - c) c moves with k by -2 c (at mm/s c is 15 k: not small)
        unchirp = np.array([[1.0, 0.0], [-2.0 * chirp, 1.0]])[:order, :order]
        carried = inverse @ unchirp
        rows.append((frame, carried @ r.coefficient_covariance_matrix() @ carried.T, float(m.direction)))
    if motion and search.chirp is not None:     # the velocity the chirp gives, and its agreement with the Doppler's
        # the chirp is the first sweep's k offset: its speed and its apparent range (Doppler's included)
        speed = float(motion["sweep_speeds_hz_per_s"][0])
        scale = 1.0 / motion_chirp(1.0, speed, motion["tau_ref_s"], motion["sweep_distances_m"][0])   # v a chirp
        motion.update(chirp=search.chirp, chirp_std=search.chirp_std, velocity_from_chirp_m_per_s=scale * search.chirp,
                      velocity_from_chirp_std_m_per_s=abs(scale) * search.chirp_std)
        if "velocity_fit_m_per_s" in motion:     # the Doppler's own v (before a velocity given joins it)
            gap = motion["velocity_fit_m_per_s"] - scale * search.chirp
            motion["chirp_doppler_z"] = gap / math.hypot(motion["velocity_fit_std_m_per_s"],
                                                         abs(scale) * search.chirp_std)
    chi2, frames = 0.0, []
    for frame, covariance, _ in rows:
        delta = frame - joint
        chi2 += float(delta @ np.linalg.solve(covariance, delta))
        frames.append((frame[0], math.sqrt(covariance[0, 0])))
    import scipy.stats

    dof = order * (len(frames) - 1) - (search.chirp is not None)
    if not dof or scipy.stats.chi2.sf(chi2, dof) >= CONSISTENCY_P:
        return ""
    return (f"the sweeps disagree on the coefficient (chi2 {chi2:.1f} over {dof} degrees of freedom): "
            + ", ".join(f"{k:.6e} +- {e:.1e}" for k, e in frames))


def _end_face_scales(prepared: Sequence[Prepared],
                     origin: Prepared | None = None) -> tuple[list[tuple[float, float, bool]], float]:
    """Per sweep, the end-face clock's correction of ``q``, its own relative variance and whether it shares
    the first sweep's; and that shared relative variance. ``(1, 0, False)`` and 0 on the synthetic clock.

    With the end-face clock the coefficient is the delay fibre's, not the
    reference's (the two differ when the fibres do), and ``q`` from it is the
    delay fibre's ratio of delays; the reference's, which a sweep's start
    delay is, differs from it by the ratio of the end face's frequencies on the
    reference axis at the sweep's start and at the first's (``d psi_f / dn``
    is ``pi tau_f / tau_ref`` there): each sweep's own end-face start
    frequency over the record's first sweep's (``origin``, prepared, when
    that one is not among ``prepared``; docs/model.md, section 8).
    """
    if prepared[0].problem.clock != "end-face":
        return [(1.0, 0.0, False)] * len(prepared), 0.0
    reference = (origin or prepared[0]).separated
    f0, s0 = reference.fiber_start_frequency(), reference.fiber_start_frequency_std()
    out = []
    for p in prepared:
        if p is (origin or prepared[0]):
            out.append((1.0, 0.0, False))
            continue
        f, s = p.separated.fiber_start_frequency(), p.separated.fiber_start_frequency_std()
        out.append((f / f0, (s / f) ** 2, True))
    return out, (s0 / f0) ** 2


def _sweep_distance(prepared: Prepared, search: JointSearch, i: int,
                    scale: tuple[float, float] = (1.0, 0.0)) -> tuple[float, np.ndarray, float, float, float]:
    """Sweep ``i``'s distance in the first sweep's frame (its own divided by ``q``, and by the end-face
    clock's correction ``scale = (ratio, its relative variance)``), its gradient against the shared
    coefficients, its variance given them (with its own systematic terms: the end-face clock's scale and
    where the sweep begins, :meth:`Prepared.own_relative`), its FWHM, and the std of the window's leakage
    into it (:meth:`Prepared.leakage_m`), which every sweep of one scene shares.

    The gradient has two parts: the own distance's slope against the own
    coefficients (through the map's Jacobian) and ``1 / q``'s.
    """
    from calib.pipeline.distance import distance_at

    shared = search.coefficients
    order = shared.order
    m = search.maps[i]
    own = search.own(i)
    e, conditional, slope = distance_at(prepared, prepared.targets[0], own)
    # a clock trimmed at the sweep's start: the fibre's coefficient scales it, not a moving target's chirp
    trim = prepared.distance_scale(m.own(shared.coefficient, shared.coefficient2)[0])
    q = m.q(shared.coefficient, shared.coefficient2)
    jac = search.own_jacobian(i)            # against (k, [k2], [the moving target's chirp])
    dq = m.q_gradient(shared.coefficient, order)
    if search.chirp is not None:
        dq = np.append(dq, 0.0)
    ratio, ratio_variance = scale
    factor = trim / (q * ratio)
    distance = e.distance_m * factor
    gradient = (slope @ jac) * factor - distance * dq / q
    own_scale = prepared.own_relative(own.coefficient)     # the end-face clock's scale, where the sweep begins
    variance = (conditional + prepared.bridge_m() ** 2) * factor**2 + (own_scale * distance) ** 2 \
        + ratio_variance * distance**2
    return distance, gradient, variance, e.fwhm_m, prepared.leakage_m() * abs(factor)


def calibrate_record(capture: Capture, method: str | Estimator = "sweep", *, settings: Settings | None = None,
                     **options: Any) -> CalibrationResult | SweepsResult:
    """:func:`calib.calibrate` of a record of one sweep; :func:`calibrate_sweeps` of several (or of one sweep
    of several, ``sweep_index``), whose result has the same keys and a record per sweep.

    ``method``, ``options`` (or ``settings``) as :func:`calib.calibrate`'s, and ``sweeps``: ``"auto"``
    (default) finds them; ``1`` takes the record for one sweep without looking (a single capture's
    calibration, as before).
    """
    from .single import calibrate, given_settings

    settings = given_settings(settings, method, options, lambda: Settings.build(method, **options))
    if settings.sweeps == 1 and settings.sweep_index is None:
        return calibrate(capture, settings=settings)
    layout = find_sweeps(capture)
    if layout.shape == "single" and settings.sweep_index in (None, 0):
        return calibrate(capture, settings=settings, reference_clock=layout.spans[0].clock)
    return calibrate_sweeps(capture, layout=layout, settings=settings)


def check_default_search(layout: SweepLayout, search: SearchSettings) -> None:
    """Refuse a search other than the default for the sweeps of a record (they are calibrated jointly)."""
    method, criterion = search.method, search.criterion
    if method != "sweep" or criterion != "amplitude" or search.given:
        chosen = ", ".join([f"--method {method}"] * (method != "sweep") + [f"--criterion {criterion}"] *
                           (criterion != "amplitude") + sorted(name for name, _ in search.given))
        raise InputError(f"{layout.describe()}: the sweeps of a record are calibrated jointly with the default "
                         f"search, without {chosen}; calibrate one sweep's capture with them (cut out with "
                         "calib.pipeline.sweeps.sweep_capture) or leave them out")
