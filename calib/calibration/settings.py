"""The settings of a calibration, built and checked once, before any work starts.

Every entry point (the command line, :func:`calib.calibrate`, batches and the service) turns its options into
a :class:`Settings`: the preparation's (:class:`calib.pipeline.preparation.PrepareSettings`), the search's
(:class:`SearchSettings`: the strategy with its options, the bounds, the order, the criterion) and the
record's (which sweeps). A name that no stage takes, or a value it refuses, fails here with the message a
user can act on; the stages then read typed fields, not ``**kwargs`` split by lists of names.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, cast

from calib.core.errors import InputError, check_choice
from calib.pipeline.objective import CRITERIA
from calib.pipeline.preparation import PrepareSettings

if TYPE_CHECKING:
    from estimators import Estimator

Bounds = tuple[tuple[float, float], ...]
"""One ``(lo, hi)`` pair per coefficient."""

AMPLITUDE_ONLY = {"optimistix": "follows the amplitude's gradient (the FWHM's has none through JAX here)",
                  "emcee": "samples the likelihood, whose criterion is the amplitude"}
"""Methods whose criterion is the amplitude by construction."""

PREPARE_FIELDS = tuple(f.name for f in dataclasses.fields(PrepareSettings))
RECORD_FIELDS = ("sweeps", "sweep_index")
JOINT_FIELDS = ("order", "bounds")
"""What a joint calibration takes besides the preparation's options: it has no strategy of its own."""


def check_bounds(bounds: Any, order: int) -> Bounds:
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


def check_search(bounds: Any, order: int | None) -> Bounds | None:
    """The bounds of a search of ``order`` coefficients (``None``: the data choose, and the bounds are ``k``'s),
    checked; the order checked too."""
    if order is None and bounds is not None and len(tuple(bounds)) != 1:
        raise InputError(f"{len(tuple(bounds))} pair(s) of bounds for an order the data choose: give one pair "
                         "(for k), or the order too (--order 2 with two pairs, one per coefficient)")
    if order not in (None, 1, 2):
        raise InputError(f"order must be 1 or 2, got {order}")
    return None if bounds is None else check_bounds(bounds, order or 1)


@dataclass(frozen=True)
class SearchSettings:
    """How a prepared capture is searched.

    Attributes
    ----------
    estimator : Estimator
        The strategy, holding its own settings (:mod:`estimators`).
    given : tuple of (str, object)
        The strategy's options as they were given by name (what a calibration file keeps as its ``settings``);
        empty when the strategy was given as an object with its defaults.
    bounds : tuple of (float, float), optional
        Per coefficient; ``None``: from physics (:func:`calib.core.physics.default_bounds`). With the order from
        the data, one pair, for ``k``.
    order : {1, 2}, optional
        Number of coefficients; ``None``: the data choose (:func:`calib.calibration.order.choose_order`).
    criterion : {"amplitude", "fwhm"}
        What a coefficient is judged by.
    fiber : str, optional
        The reference fibre's type, a name of the fibre table (:data:`calib.core.fibres.FIBRES`): its datasheet
        tolerances become priors on ``k`` and ``k2`` (:func:`calib.calibration.order.choose_order`).
    """

    estimator: Estimator
    given: tuple[tuple[str, Any], ...] = ()
    bounds: Bounds | None = None
    order: int | None = None
    criterion: str = "amplitude"
    fiber: str | None = None

    @classmethod
    def build(cls, method: str | Estimator = "sweep", *, bounds: Any = None, order: int | None = None,
              criterion: str = "amplitude", fiber: str | None = None, **options: Any) -> SearchSettings:
        """The search of ``method`` (a name of :data:`estimators.METHODS` with its ``options``, or an estimator
        object), checked: unknown methods, options, criteria, orders, fibres and malformed bounds are refused."""
        import estimators
        from calib.core.fibres import fibre

        if isinstance(method, str):
            estimator = estimators.get(method, **options)
            given = tuple(options.items())
        elif isinstance(method, estimators.Estimator):
            if options:
                raise InputError(f"options {sorted(options)} go with a method's name; an estimator object holds "
                                 f"its own settings (give {type(method).__name__}(...) with them)")
            estimator, given = method, tuple(estimators.options_of(method).items())
        else:
            raise InputError(f"method must be a name ({', '.join(estimators.METHODS)}) or an estimator object, "
                             f"got {type(method).__name__}")
        check_choice(criterion, CRITERIA, "criterion")
        if criterion != "amplitude" and estimator.name in AMPLITUDE_ONLY:
            raise InputError(f"--criterion {criterion} needs a derivative-free point estimator (sweep, brent, "
                             f"nlopt): {estimator.name} {AMPLITUDE_ONLY[estimator.name]}")
        if fiber is not None and not isinstance(fiber, str):
            raise InputError(f"fiber must be a fibre's name, got {type(fiber).__name__}")
        if fiber is not None and order is not None:
            raise InputError(f"--fiber {fiber} sets the second coefficient's prior, which a forced --order "
                             f"{order} overrides: give one of them")
        return cls(estimator=estimator, given=given, bounds=check_search(bounds, order), order=order,
                   criterion=criterion, fiber=None if fiber is None else fibre(fiber).name)

    @property
    def method(self) -> str:
        """The strategy's name (``--method``)."""
        return self.estimator.name

    def options(self) -> dict[str, Any]:
        """The strategy's options as given (a calibration file's ``settings``)."""
        return dict(self.given)

    @property
    def is_default_sweep(self) -> bool:
        """The default search (the dense sweep, no option given, the amplitude): the order test's own fit
        is its answer."""
        return self.method == "sweep" and not self.given and self.criterion == "amplitude" \
            and self.estimator == type(self.estimator)()


@dataclass(frozen=True)
class Settings:
    """Everything a calibration of a capture or a record takes besides the data.

    Attributes
    ----------
    search : SearchSettings
    prepare : calib.pipeline.preparation.PrepareSettings
    sweeps : "auto" or int
        The sweeps of a record to calibrate: all (``"auto"``, found from the reference) or the first N (``1``:
        the record is one sweep, without looking).
    sweep_index : int, optional
        One sweep of the record alone.
    wavelength_m : float, optional
        The laser's wavelength (m): a triangle record's Doppler term then gives the target's velocity in m/s
        (:func:`calib.calibration.records.motion_fit`); without it, the Doppler shift in Hz. A capture's own
        ``wavelength_m`` serves where this is ``None`` (:meth:`wavelength_of`).
    target_velocity_m_per_s, target_velocity_std_m_per_s : float
        What is known from outside of the target's velocity (m/s, positive receding) during the capture, and its
        standard uncertainty: a single sweep's (or a sawtooth's) distance is corrected by ``nu0 / mu`` times it
        and its coefficient by the chirp it puts on the sweep, the std joins the budget
        (:func:`calib.calibration.single.with_motion`); a triangle's fitted velocity takes it as a prior. Either
        nonzero needs the wavelength.
    """

    search: SearchSettings
    prepare: PrepareSettings = field(default_factory=PrepareSettings)
    sweeps: str | int = "auto"
    sweep_index: int | None = None
    wavelength_m: float | None = None
    target_velocity_m_per_s: float = 0.0
    target_velocity_std_m_per_s: float = 0.0

    @classmethod
    def build(cls, method: str | Estimator = "sweep", *, record: bool = True, **options: Any) -> Settings:
        """The settings of ``options`` (:func:`calib.calibrate`'s keyword names), split by the fields of the
        stage each belongs to and checked; ``record``: the sweeps' options are taken too
        (:func:`calib.calibration.records.calibrate_record`)."""
        chosen = {"sweeps": _sweeps(options.pop("sweeps", "auto")), "sweep_index": options.pop("sweep_index", None),
                  } if record else {}
        chosen.update(wavelength_m=_wavelength(options.pop("wavelength_m", None)),
                      target_velocity_m_per_s=finite_number(options.pop("target_velocity_m_per_s", None),
                                                            "--target-velocity", "m/s"),
                      target_velocity_std_m_per_s=finite_number(options.pop("target_velocity_std_m_per_s", None),
                                                                "--target-velocity-std", "m/s", positive=True))
        prepare = {name: options.pop(name) for name in PREPARE_FIELDS if name in options}
        search = SearchSettings.build(method, **options)
        return cls(search=search, prepare=PrepareSettings(**prepare), **chosen)

    @classmethod
    def joint(cls, **options: Any) -> Settings:
        """The settings of a joint calibration: the preparation's options, ``order`` and ``bounds`` (the search
        is the joint likelihood's own)."""
        allowed = set(JOINT_FIELDS) | set(PREPARE_FIELDS)
        unknown = sorted(set(options) - allowed)
        if unknown:
            raise InputError(f"a joint calibration takes no option {', '.join(unknown)} (it takes "
                             f"{', '.join(sorted(allowed))})")
        return cls.build("sweep", record=False, **options)

    @classmethod
    def from_record(cls, options: Mapping[str, Any], *, joint: bool = False) -> Settings:
        """The settings of a JSON object of :func:`calib.calibrate`'s keyword names, with ``method`` among them
        (a service job's), checked as :meth:`build` checks them."""
        if not isinstance(options, Mapping):
            raise InputError(f"options must be a JSON object, got {type(options).__name__}")
        options = dict(options)
        method = options.pop("method", "sweep")
        return cls.joint(**options) if joint else cls.build(method, **options)

    @property
    def moving(self) -> bool:
        """Whether a target velocity (or its std) was given."""
        return bool(self.target_velocity_m_per_s or self.target_velocity_std_m_per_s)

    def wavelength_of(self, capture: Any) -> float | None:
        """The laser's wavelength for ``capture`` (:func:`laser_wavelength`)."""
        return laser_wavelength(self.wavelength_m, capture, self.moving)

    def with_prepare(self, **changes: Any) -> Settings:
        """These settings with the preparation's ``changes``."""
        return dataclasses.replace(self, prepare=dataclasses.replace(self.prepare, **changes))


def laser_wavelength(given: float | None, capture: Any, needed: bool = False) -> float | None:
    """The laser's wavelength for ``capture``: the one ``given``, else the capture's own ``wavelength_m``; both
    and different is refused, as a file and an option that disagree are (:func:`calib.io.formats.load_capture`);
    none where it is ``needed`` (a target velocity given) is refused too."""
    from calib.core.capture import wavelength as checked

    own = getattr(capture, "wavelength_m", None)
    given = None if given is None else checked(given)
    if given is not None and own is not None and not math.isclose(given, own, rel_tol=1e-9):
        raise InputError(f"the capture gives wavelength_m = {own!r} but --wavelength says {given!r}; drop "
                         "--wavelength or fix the file")
    wavelength = given if given is not None else own
    if wavelength is None and needed:
        raise InputError("--target-velocity and --target-velocity-std need the laser's wavelength (the Doppler "
                         "shift is 2 v / lambda): give --wavelength M, or wavelength_m in the capture")
    return wavelength


def _wavelength(value: Any) -> float | None:
    """A laser wavelength in metres (:func:`calib.core.capture.wavelength`), or ``None``."""
    from calib.core.capture import wavelength

    return None if value is None else wavelength(value)


def finite_number(value: Any, flag: str, unit: str, *, positive: bool = False) -> float:
    """A finite number (``positive``: >= 0) for ``flag`` (``None``: 0, not given), or :class:`InputError` saying
    what it takes (a bool or a text is no number here)."""
    if value is None:
        return 0.0
    if isinstance(value, (bool, str, bytes)):
        raise InputError(f"{flag} takes a number in {unit}, not {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{flag} takes a number in {unit}, not {value!r}") from None
    if not math.isfinite(number) or (positive and number < 0):
        raise InputError(f"{flag} must be a finite number{' >= 0' if positive else ''} ({unit}), got {value!r}")
    return number


def _sweeps(value: Any) -> str | int:
    """``"auto"`` or a whole number of sweeps."""
    if value == "auto":
        return value
    try:
        return int(value)
    except (TypeError, ValueError):
        raise InputError(f"--sweeps takes 'auto' or a number of sweeps, not {value!r}") from None


def split_bounds(values: Sequence[float] | None) -> list[tuple[float, float]] | None:
    """``LO HI [LO2 HI2]`` (the command line's ``--bounds``) as pairs."""
    if values is None:
        return None
    values = list(values)
    if len(values) not in (2, 4):
        raise InputError(f"--bounds takes 2 numbers (LO HI) or 4 with --order 2, got {len(values)}")
    return [cast("tuple[float, float]", tuple(values[i:i + 2])) for i in range(0, len(values), 2)]


__all__ = ["AMPLITUDE_ONLY", "Bounds", "SearchSettings", "Settings", "check_bounds", "check_search", "split_bounds"]
