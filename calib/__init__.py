"""fmcw-calib: dispersion-compensation calibration for dual-interferometer FMCW lidar.

Data flow, one module per stage::

    capture -> reference (stage-1 resampling) -> spectrum -> peaks -> separation
            -> compensation (modulated clock) -> objective -> estimators -> calibration -> distance

>>> import calib
>>> capture = calib.simulate(calib.preset("paper-table1"))       # doctest: +SKIP
>>> result = calib.calibrate(capture)                             # doctest: +SKIP
>>> result.coefficient, result.distance_m                         # doctest: +SKIP

``import calib`` loads what a file-to-distance calibration needs; the rest of
the package (batches, joint and multi-sweep calibration, calibration files,
the service's client, the version read from the installed metadata) is imported the first time it is named
(``calib.batch``, ``from calib import Calibration``): a fresh process that calibrates one capture does not
pay for it.
"""

import importlib
import importlib.util

from .calibration import Prepared, calibrate, prepare
from .capture import Capture
from .errors import InputError, JobFailed, ServiceError
from .formats import load_capture, save_capture
from .jaxtools import float64
from .objective import Evaluation, Objective
from .physics import default_bounds
from .resample import resample
from .result import CalibrationResult, Status
from .scene import Scene, load_scene, preset
from .simulate import simulate   # eager: the submodule of the same name would shadow a lazy function

LAZY = {
    "batch": "batches", "Calibration": "calfile", "Client": "client", "calibrate_joint": "joint",
    "calibrate_record": "sweeps", "calibrate_sweeps": "sweeps", "find_sweeps": "sweeps",
}
"""Names of the package imported from their module when first named (``Client``: no httpx for ``import calib``).
None may be the name of its own module: importing ``calib.X`` sets the package's attribute ``X`` to the module."""

__all__ = [
    "Calibration", "CalibrationResult", "Capture", "Client", "Evaluation", "InputError", "JobFailed", "Objective",
    "Prepared", "Scene", "ServiceError", "Status", "__version__", "batch", "calibrate", "calibrate_joint",
    "calibrate_record", "calibrate_sweeps", "default_bounds", "find_sweeps", "float64", "load_capture", "load_scene",
    "prepare", "preset", "resample", "save_capture", "simulate",
]


def _installed_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("fmcw-calib")
    except PackageNotFoundError:  # pragma: no cover - running from a source tree
        return "0+unknown"


def __getattr__(name: str):
    """A name of :data:`LAZY`, ``__version__``, or a submodule (``calib.scene``), imported when first named
    and kept."""
    if name in LAZY:
        value = getattr(importlib.import_module(f".{LAZY[name]}", __name__), name)
    elif name == "__version__":
        value = _installed_version()
    elif not name.startswith("__") and importlib.util.find_spec(f"{__name__}.{name}") is not None:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module 'calib' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
