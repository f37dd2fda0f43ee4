"""fmcw-calib: dispersion-compensation calibration for dual-interferometer FMCW lidar.

Data flow, one package per concern, each importing only those below it (docs/architecture.md)::

    core -> dsp, io, sim -> pipeline (reference -> spectrum -> peaks -> separation -> compensation
         -> objective -> distance) -> estimators -> calibration -> report, service -> cli

>>> import calib
>>> capture = calib.simulate(calib.preset("paper-table1"))       # doctest: +SKIP
>>> result = calib.calibrate(capture)                             # doctest: +SKIP
>>> result.coefficient, result.distance_m                         # doctest: +SKIP

``import calib`` loads what a file-to-distance calibration needs; the rest of
the package (the simulator and its scenes, batches, joint and multi-sweep calibration, calibration files,
the service's client, the version read from the installed metadata) is imported the first time it is named
(``calib.batch``, ``from calib import Calibration``): a fresh process that calibrates one capture does not
pay for it.
"""

import importlib
import importlib.util
from typing import Any

from .calibration.settings import Settings
from .calibration.single import calibrate
from .core.capture import Capture
from .core.errors import InputError, JobFailed, ServiceError
from .core.jaxtools import float64
from .core.physics import default_bounds
from .core.result import CalibrationResult, Status
from .dsp.resample import resample
from .io.formats import load_capture, save_capture
from .pipeline.objective import Evaluation, Objective
from .pipeline.preparation import Prepared, prepare

LAZY = {
    "batch": "calibration.batches", "Calibration": "calibration.calfile", "Client": "service.client",
    "calibrate_joint": "calibration.joint", "calibrate_record": "calibration.records",
    "calibrate_sweeps": "calibration.records", "find_sweeps": "pipeline.sweeps",
    "Scene": "sim.scene", "load_scene": "sim.scene", "preset": "sim.scene", "simulate": "sim.simulate",
}
"""Names of the package imported from their module when first named (``Client``: no httpx for ``import calib``)."""

__all__ = [
    "Calibration", "CalibrationResult", "Capture", "Client", "Evaluation", "InputError", "JobFailed", "Objective",
    "Prepared", "Scene", "ServiceError", "Settings", "Status", "__version__", "batch", "calibrate", "calibrate_joint",
    "calibrate_record", "calibrate_sweeps", "default_bounds", "find_sweeps", "float64", "load_capture", "load_scene",
    "prepare", "preset", "resample", "save_capture", "simulate",
]


def __getattr__(name: str) -> Any:
    """A name of :data:`LAZY`, ``__version__``, or a subpackage (``calib.pipeline``), imported when first named
    and kept."""
    if name in LAZY:
        value = getattr(importlib.import_module(f".{LAZY[name]}", __name__), name)
    elif name == "__version__":
        from .core.version import installed_version

        value = installed_version()
    elif not name.startswith("__") and importlib.util.find_spec(f"{__name__}.{name}") is not None:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module 'calib' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    """The package's names: what it holds already and every name of :data:`__all__` (the lazy ones too)."""
    return sorted(set(globals()) | set(__all__))
