"""One result type for every search strategy (scipy's ``OptimizeResult`` names, then the domain)."""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable, Sequence
from dataclasses import Field, dataclass, field, fields, replace
from typing import TYPE_CHECKING, Any, Protocol, SupportsFloat, cast

import numpy as np

from .fileio import jsonable

if TYPE_CHECKING:
    import numpy.typing as npt

UM = 1e6


class Status(enum.Enum):
    """Why a search stopped; the value is the message a user reads."""

    CONVERGED = "converged"
    GRID = "best point of the grid"
    EDGE = "optimum at the edge of the search bounds: widen the bounds"
    FLAT = "objective flat over the bounds: no peak variation to find the coefficient from"
    MAX_EVALUATIONS = "maximum number of evaluations reached"
    ROUNDOFF = "nlopt stopped at its round-off limit: the best point found is returned"
    CHAIN_SHORT = "chain too short: fewer than 50 autocorrelation times; run more steps"
    AMBIGUOUS = "the end face or the target is ambiguous: the note lists the candidates and the option that settles it"
    CLOCK = ("the end face is not a tone after reference resampling (a drifting reference, a delay fibre unlike "
             "the reference): the synthetic clock assumes one and is biased here; use --clock auto or end-face")
    ORDER = ("the data need a second coefficient (third-order dispersion) that this method does not search: "
             "use --method sweep, nlopt or optimistix, or --order 1 to force one")
    MISFIT = ("the compensated target is not the tone the model predicts (a moving target, a mode hop, a second "
              "reflection unresolved from the target): the note says what remains; the distance is not to be trusted")
    SWEEPS = ("the record's sweeps disagree beyond their uncertainties (a moving target, a reference drifting "
              "between sweeps, or sweeps that do not start where the first did): the note lists each sweep's "
              "distance; calibrate one with --sweep-index")
    FAILED = "the search failed"

    @property
    def success(self) -> bool:
        """Whether the search found a usable coefficient: converged, the best grid point, or nlopt's round-off limit."""
        return self in (Status.CONVERGED, Status.GRID, Status.ROUNDOFF)


@dataclass(frozen=True, repr=False)
class CalibrationResult:
    """Outcome of a calibration (or of one estimator's search, which fills the first block).

    Attributes
    ----------
    x : numpy.ndarray
        Best coefficients ``[k]`` or ``[k, k2]``.
    fun : float
        Objective at ``x``: minus the compensated peak amplitude.
    status : Status
        Why the search stopped; :attr:`success` and :attr:`message` follow from it.
    note : str
        What the strategy adds to the status's message (e.g. nlopt's return code).
    nfev : int
        Objective evaluations (the final report included).
    njev : int
        Gradient evaluations (gradient-based strategies; 0 for the others).
    nit : int
        Iterations of the strategy (grid points for a sweep).
    method : str
    grid, scores : numpy.ndarray or None
        Coefficients a sweep evaluated and their peak amplitudes.
    coefficient : float
        ``k`` (1/sample); docs/model.md, section 3.
    coefficient2 : float
        ``k2`` (1/sample**2); for a first-order calibration the one ``beta2`` alone gives, ``2 k**2``
        (:func:`calib.core.physics.tied_coefficient2`).
    bounds : tuple
        Search bounds, one ``(lo, hi)`` per coefficient.
    peak_amplitude : float
        Compensated target peak amplitude (units of the measurement channel).
    distance_m : float
        Compensated air range of the target beyond the fibre end face (m). When the data chose the
        order, averaged over both models with their Akaike weights, and ``distance_std_m`` with it
        (:meth:`calib.calibration.order.OrderTest.averaged`); each model's own is in ``order_test``.
    fwhm_m : float
        FWHM of the compensated target peak (m).
    reference_fwhm_m : float
        FWHM of the end-face peak, which dispersion does not broaden (m).
    fiber_range_m : float
        Range of the fibre end face on the reference-resampled axis (m).
    uncompensated_distance_m : float
        Target minus end face on the reference-resampled axis (m).
    uncompensated_fwhm_m : float
        Target FWHM on the reference-resampled axis (m).
    elapsed_s : float
        Wall time from capture to distance (s).
    coefficient_std, coefficient2_std, distance_std_m : float
        One-sigma uncertainties: the posterior's for emcee, the Fisher
        information of the joint model at the optimum for the point
        estimators (:mod:`calib.pipeline.uncertainty`). The distance's includes what
        the coefficient's uncertainty and the end face's do to it, and its
        systematic part: ``distance_std_m**2 = distance_std_stat_m**2 + distance_std_sys_m**2``.
        When the data chose the order, the coefficients' include what that
        choice leaves open (:meth:`calib.calibration.order.OrderTest.coefficient_spread`).
    coefficient_std_stat, coefficient2_std_stat : float
        The chosen model's own uncertainty of the coefficients (Fisher or posterior), conditional on that
        model (with a target velocity given, its std's share through the chirp it takes out:
        :func:`calib.calibration.single.with_motion`): what two calibrations of one instrument that chose the
        same order differ by
        (:func:`calib.service.history.drift`), a fibre's ``beta3`` being common to both.
    coefficient_std_sys : float
        The part of ``coefficient_std`` the choice of order adds:
        ``coefficient_std**2 = coefficient_std_stat**2 + coefficient_std_sys**2``.
    open_covariance : numpy.ndarray or None
        Where the data chose one coefficient: the covariance of ``(k, k2)`` in the two-coefficient model
        around this fit (:meth:`calib.calibration.order.OrderTest.open_covariance`), what a distance measured with
        it carries.
    criterion : str
        What the coefficient was judged by: ``amplitude`` (the paper's peak
        variation) or ``fwhm`` (uncertainty from noise replicates).
    distance_std_stat_m : float
        The white-noise part (and the choice of order: :meth:`calib.calibration.order.OrderTest.averaged`).
    distance_std_sys_m : float
        What the noise does not cover: ``tau_ref``'s own uncertainty (``distance ~ tau_ref``), the
        end-face clock's scale beyond its polynomial (:meth:`calib.pipeline.separation.Separated.fiber_start_excess`),
        and with ``criterion="fwhm"`` that criterion's departure from the amplitude criterion's distance.
    covariance : numpy.ndarray or None
        Covariance of ``covariance_names`` (coefficients, then distance).
    intervals : dict
        Credible intervals (posterior quantiles) ``{"68": [lo, hi], "95": [lo, hi]}``
        per quantity, emcee only.
    chain : dict
        Chain summary (walkers, steps, burn-in, thinning, autocorrelation
        times, effective samples, acceptance), emcee only.
    samples : numpy.ndarray or None
        Thinned posterior samples of the coefficients and distance (not in JSON).
    clock, order : str, int
    clock_test : dict
        With ``clock="auto"``: the end face's test for a tone, the clock ``chosen``
        (:func:`calib.pipeline.preparation.choose_clock`).
    peaks : list of dict
        Every peak of the distance spectrum with its role (fibre, end face, target, ghost) and the evidence,
        and last the assignment's posterior probability (:func:`calib.pipeline.peaks.choose_peaks`).
    fit_test : dict
        Whether the compensated target is explained by the model (:func:`calib.pipeline.fit.fit_test`).
    reference_hops : list of dict
        The laser's mode hops found in the reference phase (:func:`calib.pipeline.reference.phase_steps`); the
        record was calibrated on its part before the first.
    reference_bridges : list of dict
        Fades of the reference beat too deep for its phase to be followed, interpolated across
        (:func:`calib.pipeline.reference.bridge_phase`): where, the interpolation's std, the probability of a
        wrong turn; what they cost the distance is in its systematic part.
    reference_extent : dict
        Where the clock runs in the record (:meth:`calib.pipeline.reference.ClockPhase.extent`): ``start_s``,
        ``stop_s``, ``record_s``, ``kept_fraction``. Only that stretch is calibrated on.
    fiber : dict
        With ``fiber`` named: its priors on ``|k|`` and ``delta = k2 - 2 k**2``, each with the capture's value, its
        ``z`` and ``p_value`` and whether it was ``used`` (:func:`calib.calibration.order.fibre_test`).
    warnings : list of str
        What a user should know that leaves the status a success: a coefficient outside its fibre's prior.
    motion : dict
        What the capture says of a moving target (:func:`calib.calibration.single.with_motion`): a single sweep
        cannot tell a velocity from the distance, which it moves by ``sensitivity_s`` (``nu0 / mu``, with a
        wavelength) times it, or ``sensitivity_m_per_hz`` per Hz of Doppler shift; with a velocity given, what it
        moved the distance (``distance_shift_m``) and the coefficient (``coefficient_shift``) by.
    uncertainty_budget : dict
        The distance's GUM budget (:func:`calib.core.budget.budget`): each contribution with its input's
        standard uncertainty, sensitivity coefficient and share; ``combined_m`` (``distance_std_m``),
        ``dof_effective`` and ``expanded_m`` at ``coverage_factor`` 2.
    order_test : dict
        When the order came from the data: the likelihood-ratio ``statistic``, its ``threshold`` and
        ``p_value``, the order ``chosen`` and each order's fit (:func:`calib.calibration.order.choose_order`).
    noise_sigma : float
        Noise per reference-resampled sample, from the spectrum away from the peaks.
    snr_fiber, snr_target : float
        Per-sample SNR ``A**2 / (2 sigma**2)`` of the end face and the compensated target.
    targets : list of dict
        Every target beyond the end face, nearest first: ``range_m`` (on the
        reference-resampled axis), ``distance_m`` and ``distance_std_m`` (air
        range, compensated with the one calibrated coefficient), ``fwhm_m``,
        ``amplitude``, ``uncompensated_distance_m``. The primary target (the
        one calibrated on) is among them.
    """

    x: np.ndarray
    fun: float
    status: Status
    nfev: int
    nit: int
    method: str
    note: str = ""
    njev: int = 0
    grid: np.ndarray | None = None
    scores: np.ndarray | None = None
    coefficient: float = math.nan
    coefficient2: float = 0.0
    bounds: tuple = ()
    peak_amplitude: float = math.nan
    distance_m: float = math.nan
    fwhm_m: float = math.nan
    reference_fwhm_m: float = math.nan
    fiber_range_m: float = math.nan
    uncompensated_distance_m: float = math.nan
    uncompensated_fwhm_m: float = math.nan
    elapsed_s: float = math.nan
    timings_s: dict[str, float] = field(default_factory=dict)
    coefficient_std: float = math.nan
    coefficient2_std: float = math.nan
    coefficient_std_stat: float = math.nan
    coefficient2_std_stat: float = math.nan
    coefficient_std_sys: float = 0.0
    open_covariance: np.ndarray | None = None
    distance_std_m: float = math.nan
    distance_std_stat_m: float = math.nan
    criterion: str = "amplitude"
    distance_std_sys_m: float = 0.0
    covariance: np.ndarray | None = None
    covariance_names: tuple[str, ...] = ()
    intervals: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    chain: dict[str, Any] = field(default_factory=dict)
    samples: np.ndarray | None = None
    clock: str = ""
    order: int = 1
    noise_sigma: float = math.nan
    snr_fiber: float = math.nan
    snr_target: float = math.nan
    targets: list[dict[str, float]] = field(default_factory=list)
    order_test: dict[str, Any] = field(default_factory=dict)
    clock_test: dict[str, Any] = field(default_factory=dict)
    peaks: list[dict[str, Any]] = field(default_factory=list)
    fit_test: dict[str, Any] = field(default_factory=dict)
    reference_hops: list[dict[str, Any]] = field(default_factory=list)
    reference_bridges: list[dict[str, Any]] = field(default_factory=list)
    reference_extent: dict[str, float] = field(default_factory=dict)
    fiber: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    motion: dict[str, Any] = field(default_factory=dict)
    uncertainty_budget: dict[str, Any] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """Whether the status is a success (:attr:`Status.success`)."""
        return self.status.success

    @property
    def message(self) -> str:
        """The status's message, and the strategy's note in parentheses."""
        return f"{self.status.value} ({self.note})" if self.note else self.status.value

    def replace(self, **changes: Any) -> CalibrationResult:
        """A copy with the given fields changed (:func:`dataclasses.replace`)."""
        return replace(self, **changes)

    def coefficient_covariance_matrix(self) -> np.ndarray:
        """The model's own covariance of the ``order`` coefficients (from :attr:`covariance`, or the stds
        alone): what a distance measured with them carries (:func:`calib.pipeline.distance.measure_target`)."""
        if self.covariance is not None:
            return np.asarray(self.covariance)[: self.order, : self.order]
        return np.diag(own_stds(self, self.order)) ** 2

    def with_status(self, status: Status, note: str = "") -> CalibrationResult:
        """The same result with another status; the old note went with the old status."""
        return replace(self, status=status, note=note)

    def to_dict(self, *, arrays: bool = False) -> dict[str, Any]:
        """JSON-ready dict: numpy scalars cast, NaN as ``None``, ``status`` as its name."""
        out: dict[str, Any] = {}
        for f in fields(self):
            if f.name in ("grid", "scores", "samples") and not arrays:
                continue
            out[f.name] = getattr(self, f.name)
        out.update(success=self.success, status=self.status.name.lower(), message=self.message)
        return jsonable(out)

    def summary(self, title: str = "", *, truth: dict[str, Any] | None = None) -> str:
        """The text ``calib calibrate`` prints: the coefficient, the end face, the target before and after
        compensation (beside a scene's truth, if given), the time."""
        result = self
        criterion = ", FWHM criterion" if result.criterion == "fwhm" else ""
        lines = [title] if title else []
        lines += [f"method       {result.method}, {result.clock} clock{criterion}: {result.message} "
                        f"({result.nfev} evaluations, {result.elapsed_s:.2f} s)"]
        k_line = f"coefficient  k = {result.coefficient:.6e} ± {result.coefficient_std:.2e}"
        if truth is not None:
            k_line += (f"   (scene: {truth['coefficient']:.6e}, "
                       f"{100 * (result.coefficient / truth['coefficient'] - 1):+.3f} %)")
        lines.append(k_line)
        if result.order == 2:
            lines.append(f"             k2 = {result.coefficient2:.6e} ± {result.coefficient2_std:.2e}")
        test = result.order_test
        if test:
            evidence = test.get("evidence")
            if evidence:
                lines.append(f"order        {result.order}: probability of two coefficients "
                             f"{evidence['probability']['2']:.3g} by the evidence (fibres' prior on beta3); "
                             f"likelihood ratio {test['statistic']:.1f}, p = {test['p_value']:.2g}")
            else:
                lines.append(f"order        {result.order}: likelihood ratio of two coefficients against one "
                             f"{test['statistic']:.1f} ({'>' if test['chosen'] == 2 else '<='} {test['threshold']:g}, "
                             f"p = {test['p_value']:.2g})")
        if result.fiber:
            rows = [f"{label} {result.fiber[key]['z']:+.2f} sigma"
                    + ("" if result.fiber[key]["used"] else " (not used)")
                    for key, label in (("k", "|k|"), ("delta", "k2 - 2k^2"))]
            lines.append(f"fibre        {result.fiber['name']}'s datasheet priors: {', '.join(rows)} from them")
        lines += [f"warning      {w}" for w in result.warnings]
        if result.motion.get("given"):
            lines.append(f"motion       {result.motion['note']}")
        extent = result.reference_extent
        if extent:
            lines.append(f"clock        {extent['start_s']:.4g}-{extent['stop_s']:.4g} s of the record's "
                         f"{extent['record_s']:.4g} s ({100 * extent['kept_fraction']:.0f} %)"
                         + (f", {len(result.reference_bridges)} fade(s) bridged" if result.reference_bridges else "")
                         + (f", cut before a mode hop at {result.reference_hops[0]['time_s']:.4g} s"
                            if result.reference_hops else ""))
        lines.append(f"end face     range {result.fiber_range_m:.6f} m, FWHM {result.reference_fwhm_m * UM:.2f} um")
        header = f"{'':22}{'before':>14}{'after':>14}"
        if truth is not None:
            header += f"{'scene':>14}"
        lines.append(header)
        distance = f"{'target distance (m)':22}{result.uncompensated_distance_m:14.7f}{result.distance_m:14.7f}"
        fwhm = f"{'target FWHM (um)':22}{result.uncompensated_fwhm_m * UM:14.2f}{result.fwhm_m * UM:14.2f}"
        ranges = (truth.get("target_air_ranges_m") or [math.nan]) if truth is not None else None
        if truth is not None:
            distance += f"{cast(list[float], ranges)[0]:14.7f}"
            fwhm += f"{truth['rectangular_fwhm_m'] * UM:14.2f}"
        lines += [distance, fwhm, f"{'distance std (um)':22}{'':14}{result.distance_std_m * UM:14.3f}"]
        if len(result.targets) > 1:
            lines.append("all targets (one coefficient): " + "; ".join(
                f"{t['distance_m']:.7f} ± {t['distance_std_m'] * UM:.3f} um (at {t['range_m']:.4f} m)"
                for t in result.targets))
        if truth is not None:
            nearest = cast(list[float], ranges)[0]
            lines.append(f"{'distance error (um)':22}{(result.uncompensated_distance_m - nearest) * UM:14.3f}"
                         f"{(result.distance_m - nearest) * UM:14.3f}")
        from calib.core.budget import budget_lines

        lines += budget_lines(result.uncertainty_budget)
        timings = ", ".join(f"{k} {v:.3f}" for k, v in result.timings_s.items())
        lines.append(f"elapsed      {result.elapsed_s:.3f} s ({timings})")
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        """A small table for notebooks: the coefficient and distance with their stds, the FWHM before and after,
        the status, the method and the time."""
        um = 1e6
        rows = [("coefficient k", f"{self.coefficient:.6e} ± {self.coefficient_std:.2e}")]
        if self.order == 2:
            rows.append(("k2", f"{self.coefficient2:.6e} ± {self.coefficient2_std:.2e}"))
        rows += [("distance", f"{self.distance_m:.7f} m ± {self.distance_std_m * um:.3f} µm"),
                 ("FWHM before / after", f"{self.uncompensated_fwhm_m * um:.2f} / {self.fwhm_m * um:.2f} µm"),
                 ("status", f"{self.status.name.lower()}: {self.message}"),
                 ("method", f"{self.method}, {self.clock} clock, order {self.order}"),
                 ("time", f"{self.elapsed_s:.3f} s, {self.nfev} evaluations")]
        return html_table(rows, "CalibrationResult")

    def __repr__(self) -> str:
        """scipy's ``OptimizeResult`` listing: one aligned line per set field, arrays and records summarised."""
        rows = [("success", repr(self.success)), ("status", self.status.name.lower()), ("message", self.message)]
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name not in ("status", "note") and not _unset(f, value):
                rows.append((f.name, _summary(value)))
        width = max(len(name) for name, _ in rows)
        return "\n".join(f"{name:>{width}}: {text}" for name, text in rows)


def _unset(f: Field[Any], value: Any) -> bool:
    """True when a field still holds its default (NaN included) or an empty container."""
    if value is None or (isinstance(value, (dict, list, tuple, str)) and not value):
        return True
    if isinstance(value, float) and isinstance(f.default, float) and math.isnan(value) and math.isnan(f.default):
        return True
    return isinstance(value, (int, float, str)) and type(value) is type(f.default) and value == f.default


def _summary(value: Any, *, digits: int | None = None) -> str:
    """One short line for a value of the listing: floats in full (a distance to the nanometre), ``digits``
    significant digits inside records, arrays beyond four values and records beyond four keys summarised."""
    if isinstance(value, np.ndarray):
        if value.ndim == 1 and value.size <= 4:
            return "[" + ", ".join(_summary(float(v)) for v in value) + "]"
        return f"<array {value.dtype} {value.shape}>"
    if isinstance(value, float):
        return repr(value) if digits is None else f"{value:.{digits}g}"
    if isinstance(value, dict):
        keys = list(value)
        shown = ", ".join(f"{k}: {_summary(value[k], digits=4)}" if isinstance(value[k], (float, int)) else str(k)
                          for k in keys[:4])
        return "{" + shown + (f", ... ({len(keys)} keys)" if len(keys) > 4 else "") + "}"
    if isinstance(value, list):
        return f"[{len(value)} {'item' if len(value) == 1 else 'items'}]"
    if isinstance(value, tuple):
        return "(" + ", ".join(_summary(v, digits=digits) for v in value) + ("," if len(value) == 1 else "") + ")"
    return repr(value)


def html_table(rows: Iterable[Sequence[Any]], caption: str = "", header: Sequence[str] | None = None) -> str:
    """``<table>`` of rows, escaped: (name, value) rows, each name a row heading (the notebooks'
    ``_repr_html_``, the report's provenance), or with ``header`` a table of plain cells under it (the
    report's captures)."""
    import html

    left = " style='text-align:left'"

    def row(cells: Sequence[Any]) -> str:
        cells = [html.escape(str(c)) for c in cells]
        if header is None:
            return f"<tr><th{left}>{cells[0]}</th>" + "".join(f"<td{left}>{c}</td>" for c in cells[1:]) + "</tr>"
        return "<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>"

    title = f"<caption{left}><b>{html.escape(caption)}</b></caption>" if caption else ""
    head = "" if header is None else "<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in header) + "</tr>"
    return f"<table>{title}{head}{''.join(row(r) for r in rows)}</table>"


def search_result(*, x: npt.ArrayLike, fun: SupportsFloat, status: Status, nfev: int, nit: int, method: str,
                  note: str = "", **extra: Any) -> CalibrationResult:
    """An estimator's result: the search block filled, the domain fields left for :func:`calib.calibrate`."""
    x = np.atleast_1d(np.asarray(x, dtype=float))
    return CalibrationResult(x=x, fun=float(fun), status=status, note=note, nfev=int(nfev), nit=int(nit),
                             method=method, **extra)


class _HasStds(Protocol):
    """What :func:`own_stds` reads: a :class:`CalibrationResult` or a :class:`calib.Calibration`."""

    @property
    def coefficient_std(self) -> float: ...

    @property
    def coefficient2_std(self) -> float: ...


def own_stds(record: _HasStds, order: int) -> list[float]:
    """The model's own stds of ``order`` coefficients of a result or a calibration (``coefficient_std_stat``,
    ``coefficient2_std_stat``), the whole stds where those are not known."""
    pairs = ((record.coefficient_std, getattr(record, "coefficient_std_stat", math.nan)),
             (record.coefficient2_std, getattr(record, "coefficient2_std_stat", math.nan)))
    return [own if math.isfinite(own) else whole for whole, own in pairs[:order]]

