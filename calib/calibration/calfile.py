"""Calibrate once, then apply: a calibration is an object and a versioned JSON file.

``Calibration.from_result`` keeps what a later measurement needs (the
coefficient(s) with their uncertainty, ``tau_ref``, the clock and window)
and what an engineer needs to trust it (method and settings, the input
file's name and sha256, package versions, UTC time, the distance range the
calibrating capture covered). :meth:`Calibration.apply` measures a new
capture with the stored coefficient: no search.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import math
import os
import platform
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, cast

import numpy as np

from calib.core.capture import Capture
from calib.core.errors import InputError
from calib.core.fileio import write_json
from calib.core.physics import max_range_m
from calib.core.result import CalibrationResult, Status, own_stds
from calib.io.layout import Layout
from calib.pipeline.distance import measure_target
from calib.pipeline.preparation import clock_doubt, prepare

if TYPE_CHECKING:
    from calib.pipeline.preparation import Prepared

    from .settings import Settings

SCHEMA = "fmcw-calib.calibration"
SCHEMA_VERSION = 1
TAU_REF_TOLERANCE = 1e-6


class Calibrated(Protocol):
    """What :meth:`Calibration.from_result` reads of a result: a capture's
    (:class:`calib.core.result.CalibrationResult`) or a record's of sweeps
    (:class:`calib.calibration.records.SweepsResult`)."""

    @property
    def success(self) -> bool:
        """Whether the calibration succeeded (only a successful one is kept)."""

    @property
    def status(self) -> Status:
        """Why the search stopped."""

    @property
    def message(self) -> str:
        """The status's message."""

    @property
    def method(self) -> str:
        """The strategy that found it."""

    @property
    def clock(self) -> str:
        """The clock it was found on."""

    @property
    def order(self) -> int:
        """The number of coefficients."""

    @property
    def coefficient(self) -> float:
        """``k``."""

    @property
    def coefficient_std(self) -> float:
        """Its std."""

    @property
    def coefficient_std_stat(self) -> float:
        """Its std from the noise alone, given the order."""

    @property
    def coefficient2(self) -> float:
        """``k2``."""

    @property
    def coefficient2_std(self) -> float:
        """Its std."""

    @property
    def distance_m(self) -> float:
        """The calibrating capture's distance."""

    @property
    def distance_std_m(self) -> float:
        """Its std."""

    @property
    def fwhm_m(self) -> float:
        """The compensated target peak's FWHM."""

    @property
    def reference_fwhm_m(self) -> float:
        """The end face's FWHM."""

    @property
    def fiber_range_m(self) -> float:
        """The end face's range."""

    @property
    def targets(self) -> Sequence[Mapping[str, Any]]:
        """Every target's record (may be empty)."""

    def coefficient_covariance_matrix(self) -> np.ndarray:
        """The covariance of the ``order`` coefficients."""


@dataclass(frozen=True)
class Calibration:
    """A calibrated modulation coefficient and where it came from.

    Attributes
    ----------
    coefficient, coefficient_std : float
        ``k`` and its one-sigma uncertainty (1/sample).
    coefficient_std_stat : float
        The part of it from the calibrating capture's noise, given the number of coefficients (NaN in files
        written before it was kept): what a measurement with it carries (with ``coefficient_covariance``;
        :func:`calib.pipeline.distance.measure_target`). ``coefficient_std`` adds what the data's choice of that
        number leaves open (:meth:`calib.calibration.order.OrderTest.coefficient_spread`).
    coefficient2, coefficient2_std : float
        ``k2`` (``2 k**2`` and NaN for a first-order calibration).
    coefficient_covariance : list of list of float, optional
        Covariance of ``(k, k2)``, order 2 (the two are strongly correlated).
    open_covariance : list of list of float, optional
        Order 1 chosen by the data: the covariance of ``(k, k2)`` in the two-coefficient model around it,
        what a measurement with it carries (:meth:`calib.calibration.order.OrderTest.open_covariance`).
    order : int
    reference_delay_s : float
        ``tau_ref`` of the instrument it belongs to (a capture with another
        reference is refused).
    reference_delay_std_s : float
        Its standard uncertainty, as given when calibrating (a systematic part of every distance).
    channel_skew_s : float
        The measurement channel's known lag behind the reference (s) taken out when calibrating; every capture
        measured with this calibration has it taken out too (the instrument's, like ``tau_ref``).
    peak_map : list of dict
        The calibrating capture's reflections with their roles (``range_m``, ``role``, ``level_db``): the
        instrument's peak map, which a new calibration of it matches first (``--peak-map``;
        :meth:`peak_map_pairs`).
    clock, window : str
    density : float or None
        Synthetic clock density, if one was asked for.
    method : str
    settings : dict
        Estimator options.
    source : dict
        Calibrating capture: file name, sha256, samples, fs.
    calibration_target : dict
        What the calibration measured on it (distance, FWHM, ...).
    validity : dict
        Air distances the calibrating capture covered, end-face range,
        unambiguous range.
    versions : dict
    created_utc : str
    input_layout : dict
        How the calibrating capture was read (:meth:`calib.io.layout.Layout.record`: the mapping options that
        differ from the defaults); ``calib measure`` reads new files of the same layout with it.
    input_options : dict
        Scalars the capture file lacked and the options supplied (``fs``, ``reference_delay_s``, scales).
    fiber : dict
        With ``--fiber``: the reference fibre named, its priors on ``|k|`` and ``k2 - 2 k**2`` and how the
        calibrating capture stood against them (:func:`calib.calibration.order.fibre_test`); the stored
        coefficients and covariance are those within the priors, which every measurement with them carries.
    """

    coefficient: float
    coefficient_std: float
    reference_delay_s: float
    coefficient2: float = 0.0
    coefficient2_std: float = math.nan
    coefficient_covariance: list[list[float]] | None = None
    coefficient_std_stat: float = math.nan
    open_covariance: list[list[float]] | None = None
    reference_delay_std_s: float = 0.0
    channel_skew_s: float = 0.0
    peak_map: list[dict[str, Any]] = field(default_factory=list)
    order: int = 1
    clock: str = "synthetic"
    window: str = "rectangular"
    density: float | None = None
    method: str = ""
    settings: dict[str, Any] = field(default_factory=dict)
    source: dict[str, Any] = field(default_factory=dict)
    calibration_target: dict[str, Any] = field(default_factory=dict)
    validity: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)
    created_utc: str = ""
    input_layout: dict[str, Any] = field(default_factory=dict)
    input_options: dict[str, float] = field(default_factory=dict)
    fiber: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_result(cls, result: Calibrated, capture: Capture, *, source: str | Path | None = None,
                    settings: dict[str, Any] | None = None, window: str = "rectangular",
                    density: float | None = None, reference_delay_std_s: float = 0.0,
                    channel_skew_s: float = 0.0, input_layout: dict[str, Any] | None = None,
                    input_options: dict[str, float] | None = None) -> Calibration:
        """The calibration ``result`` found on ``capture`` (read from ``source``, if a file)."""
        if not result.success:
            raise InputError(f"the calibration did not succeed ({result.status.name.lower()}: {result.message}); "
                             "nothing to save")
        distances = [t["distance_m"] for t in result.targets] or [result.distance_m]
        src: dict[str, Any] = {"samples": capture.n_samples, "fs": capture.fs}
        if source is not None:
            path = Path(source)
            src.update(file=path.name, path=str(path.resolve()), sha256=sha256(path))
        return cls(
            coefficient=result.coefficient, coefficient_std=result.coefficient_std,
            coefficient_std_stat=result.coefficient_std_stat,
            open_covariance=_listed(getattr(result, "open_covariance", None)),
            coefficient2=result.coefficient2, coefficient2_std=result.coefficient2_std, order=result.order,
            coefficient_covariance=result.coefficient_covariance_matrix().tolist() if result.order == 2 else None,
            reference_delay_s=capture.reference_delay_s, reference_delay_std_s=reference_delay_std_s,
            channel_skew_s=channel_skew_s, clock=result.clock,
            peak_map=[{k: p[k] for k in ("range_m", "role", "level_db") if k in p}
                      for p in getattr(result, "peaks", []) if "range_m" in p], window=window, density=density,
            method=result.method, settings=dict(settings or {}), source=src,
            calibration_target={"distance_m": result.distance_m, "distance_std_m": result.distance_std_m,
                                "fwhm_m": result.fwhm_m, "reference_fwhm_m": result.reference_fwhm_m,
                                "fiber_range_m": result.fiber_range_m, "status": result.status.name.lower()},
            validity={"air_distance_m": [min(distances), max(distances)], "fiber_range_m": result.fiber_range_m,
                      "max_range_m": max_range_m(capture.reference_delay_s)},
            versions=package_versions(),
            created_utc=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            input_layout=dict(input_layout or {}), input_options=dict(input_options or {}),
            fiber=dict(getattr(result, "fiber", None) or {}),
        )

    @classmethod
    def made(cls, result: Calibrated, capture: Capture, settings: Settings, *,
             source: str | Path | None = None, layout: Layout | None = None,
             scalars: Mapping[str, float] | None = None) -> Calibration:
        """What ``calib calibrate --save`` writes (and a service calibration keeps): :meth:`from_result` of
        ``result``, with the ``settings`` it was found with and how its capture was read (``layout``, and the
        ``scalars`` the file lacked)."""
        prepare = settings.prepare
        return cls.from_result(result, capture, source=source, settings=settings.search.options(),
                               window=prepare.window, density=prepare.density,
                               reference_delay_std_s=prepare.reference_delay_std_s,
                               channel_skew_s=prepare.channel_skew_s, input_layout=(layout or Layout()).record(),
                               input_options=dict(scalars or {}))

    def reading(self, given: dict[str, Any] | None = None,
                options: dict[str, float] | None = None) -> tuple[Layout, dict[str, float], dict[str, str]]:
        """How to read a capture of this calibration's layout: its stored mapping with the mapping options
        ``given`` on top (defaults included), its stored scalars under the ``options`` given; and where each
        stored scalar came from (for the message when a file disagrees)."""
        options = dict(options or {})
        layout = Layout.from_record(self.input_layout).merged(dict(given or {}))
        stored = {k: v for k, v in self.input_options.items() if k not in options}
        origins = {k: f"the calibration file's input_options ({k} = {v!r})" for k, v in stored.items()}
        return layout, {**stored, **options}, origins

    def peak_map_pairs(self) -> tuple[tuple[float, str], ...]:
        """The peak map as ``(range m, role)`` pairs, what :class:`calib.pipeline.preparation.PrepareSettings`
        takes."""
        return tuple((float(p["range_m"]), str(p["role"])) for p in self.peak_map if "range_m" in p and "role" in p)

    def coefficient_covariance_matrix(self) -> np.ndarray:
        """Covariance of the ``order`` coefficients (the stored matrix, or the stds alone)."""
        if self.coefficient_covariance is not None:
            return np.asarray(self.coefficient_covariance, dtype=float)
        return np.diag(own_stds(self, self.order)) ** 2

    def to_dict(self) -> dict[str, Any]:
        """The record a calibration file holds: the schema, its version and every field."""
        return {"schema": SCHEMA, "schema_version": SCHEMA_VERSION, **asdict(self)}

    def save(self, path: str | Path) -> Path:
        """Write the record (JSON, atomically)."""
        return write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Calibration:
        """The calibration in the file ``path`` (:meth:`save`'s); :class:`InputError` if it holds none."""
        path = Path(path)
        if not path.exists():
            raise InputError(f"{path}: no such calibration file")
        try:
            data = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise InputError(f"{path}: not a calibration file (not JSON)") from None
        return cls.from_record(data, origin=str(path))

    @classmethod
    def from_record(cls, data: Any, *, origin: str = "the calibration record") -> Calibration:
        """The calibration a :meth:`to_dict` record (parsed JSON) holds; ``origin`` names it in messages."""
        if not isinstance(data, dict) or data.get("schema") != SCHEMA:
            raise InputError(f"{origin}: not a calibration file (schema {data.get('schema')!r} is not {SCHEMA!r})"
                             if isinstance(data, dict) else f"{origin}: not a calibration file")
        if data.get("schema_version") != SCHEMA_VERSION:
            raise InputError(f"{origin}: calibration schema version {data.get('schema_version')!r}; this "
                             f"fmcw-calib reads version {SCHEMA_VERSION}")
        known = set(cls.__dataclass_fields__)
        try:
            return cls(**cast("dict[str, Any]", {k: (math.nan if v is None and k.endswith(("_std", "_std_stat")) else v)
                                                 for k, v in data.items() if k in known}))
        except TypeError as exc:
            raise InputError(f"{origin}: incomplete calibration record ({exc})") from None

    def apply(self, capture: Capture, *, fiber_range_m: float | None = None,
              target_range_m: float | None = None, prepared: Prepared | None = None,
              wavelength_m: float | None = None, target_velocity_m_per_s: float = 0.0,
              target_velocity_std_m_per_s: float = 0.0) -> CalibrationResult:
        """Measure ``capture`` with this calibration's coefficient(s): no search.

        The end face is looked for where the calibrating capture had it (its
        range, unless ``fiber_range_m`` says otherwise): the instrument's own
        fibre does not move between captures. ``prepared``: ``capture`` already
        prepared with this calibration's clock and window (the capture it was
        made on, in ``calib report``), used as it is. The result carries the
        primary target's GUM budget (:func:`calib.pipeline.distance.measure_target`)
        and what the capture says of a moving target, with a velocity given
        (``target_velocity_m_per_s``, its std; the laser's ``wavelength_m``, or
        the capture's) taken out of the distance
        (:func:`calib.calibration.single.with_motion`; the coefficient is the
        calibration's).
        """
        from calib.core.budget import budget
        from calib.core.budget import combined as combined_std

        from .settings import finite_number, laser_wavelength
        from .single import sweep_chirp, with_motion

        target_velocity_m_per_s = finite_number(target_velocity_m_per_s, "--target-velocity", "m/s")
        target_velocity_std_m_per_s = finite_number(target_velocity_std_m_per_s, "--target-velocity-std", "m/s",
                                                    positive=True)
        moving = bool(target_velocity_m_per_s or target_velocity_std_m_per_s)
        wavelength = laser_wavelength(wavelength_m, capture, moving)
        if fiber_range_m is None:
            fiber_range_m = self.calibration_target.get("fiber_range_m")
        if abs(capture.reference_delay_s / self.reference_delay_s - 1) > TAU_REF_TOLERANCE:
            raise InputError(f"the capture's reference delay ({capture.reference_delay_s:.9g} s) is not the "
                             f"calibration's ({self.reference_delay_s:.9g} s): the coefficient belongs to another "
                             "reference interferometer")
        start = time.perf_counter()
        if prepared is None or prepared.problem.clock != self.clock or prepared.window != self.window \
                or prepared.resampled.skew_s != self.channel_skew_s:
            prepared = prepare(capture, window=self.window, clock=self.clock, density=self.density,
                               fiber_range_m=fiber_range_m, target_range_m=target_range_m,
                               reference_delay_std_s=self.reference_delay_std_s,
                               channel_skew_s=self.channel_skew_s)
        observed, chirp_sensitivity, per_v = self, 0.0, 0.0
        if moving and wavelength is not None:
            # the velocity given is the primary target's: its range's change chirps the sweep as k does
            # (single.with_motion), so it is measured at the calibration's coefficients with that chirp
            per_v = sweep_chirp(prepared, self.coefficient, self.coefficient2, self.order,
                                prepared.uncompensated_distance_m)[2]
            per_v = per_v if math.isfinite(per_v) else 0.0    # with_motion says the velocity could not be taken out
            observed = self.chirped(target_velocity_m_per_s * per_v)
        rows: list = []
        targets = [measure_target(prepared, target, observed if i == 0 else self,
                                  budget_rows=rows if i == 0 else None) for i, target in enumerate(prepared.targets)]
        primary = targets[0]                  # the primary target comes first
        if per_v and target_velocity_std_m_per_s:    # what the velocity's std does through the chirp: measured
            du = min(target_velocity_std_m_per_s, 1e-7)       # within the chirp's linear response
            twin = measure_target(prepared, prepared.targets[0],
                                  self.chirped((target_velocity_m_per_s + du) * per_v))
            chirp_sensitivity = (twin["distance_m"] - primary["distance_m"]) / du
        stat = combined_std(rows[:3])         # its noise, the floor and the coefficients (measure_target's first rows)
        lo, hi = self.validity.get("air_distance_m", [-math.inf, math.inf])
        inside = all(lo - 0.1 * max(hi, 1e-3) <= t["distance_m"] <= hi + 0.1 * max(hi, 1e-3) for t in targets)
        note = "measured with a stored calibration" if inside else (
            f"measured with a stored calibration, outside the distance range it was made on ({lo:.4g}-{hi:.4g} m)")
        doubt = clock_doubt(prepared)        # a stored synthetic clock on an end face that has become chirped
        status = Status.AMBIGUOUS if prepared.ambiguity else Status.CLOCK if doubt else Status.CONVERGED
        note = prepared.ambiguity or doubt or note
        result = CalibrationResult(
            x=np.array([self.coefficient] + ([self.coefficient2] if self.order == 2 else [])),
            fun=-primary["amplitude"],
            status=status, note=note, nfev=len(targets), nit=0,
            method="calibration", coefficient=self.coefficient, coefficient2=self.coefficient2,
            coefficient_std=self.coefficient_std, coefficient2_std=self.coefficient2_std,
            peak_amplitude=primary["amplitude"], distance_m=primary["distance_m"],
            distance_std_m=primary["distance_std_m"], fwhm_m=primary["fwhm_m"], distance_std_stat_m=stat,
            distance_std_sys_m=math.sqrt(max(primary["distance_std_m"] ** 2 - stat ** 2, 0.0)),
            uncertainty_budget=budget(rows), reference_fwhm_m=prepared.fiber.fwhm_m,
            fiber_range_m=prepared.fiber.range_m,
            uncompensated_distance_m=prepared.uncompensated_distance_m, uncompensated_fwhm_m=prepared.target.fwhm_m,
            elapsed_s=time.perf_counter() - start, timings_s=dict(prepared.timings_s), clock=self.clock,
            clock_test=prepared.clock_test.record() if prepared.clock_test is not None else {},
            order=self.order, noise_sigma=prepared.noise_sigma, targets=sorted(targets, key=lambda t: t["range_m"]),
            fiber=dict(self.fiber), warnings=list(self.fiber.get("warnings", [])))
        return with_motion(result, prepared, wavelength, target_velocity_m_per_s, target_velocity_std_m_per_s,
                           calibrating=False, chirp_sensitivity_s=chirp_sensitivity)

    def chirped(self, chirp: float) -> Calibration:
        """This calibration's coefficients as a capture of a moving target sees them: with the chirp its range's
        change puts on the sweep (:func:`calib.core.physics.with_chirp`), the rest the same."""
        from calib.core.physics import with_chirp

        k, k2 = with_chirp(self.coefficient, self.coefficient2, chirp, self.order)
        return replace(self, coefficient=k, coefficient2=k2 if self.order == 2 else self.coefficient2)


def sha256(path: str | Path, chunk: int = 1 << 22) -> str:
    """The hex sha256 of the file ``path``, read ``chunk`` bytes at a time."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def package_versions() -> dict[str, str]:
    """The versions of Python and of the installed packages a calibration depends on (those found)."""
    out = {"python": platform.python_version()}
    for name in ("fmcw-calib", "numpy", "scipy", "jax", "optimistix", "nlopt", "emcee"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            continue
    return out


def _listed(matrix: np.ndarray | None) -> list[list[float]] | None:
    return None if matrix is None else np.asarray(matrix, dtype=float).tolist()

