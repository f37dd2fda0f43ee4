"""Reference fibres labs use, with the dispersion their datasheets and standards give (docs/model.md, section 9).

Each entry is at its operating wavelength: the dispersion ``D`` (ps/nm/km) and the dispersion slope ``S``
(ps/nm^2/km) with their tolerances, converted to ``beta2 = -D lambda**2 / (2 pi c)`` and ``beta3 =
(lambda**2 / (2 pi c))**2 (S + 2 D / lambda)``. The tolerances are half-ranges read as standard uncertainties
of a uniform distribution (``/ sqrt(3)``) where the source gives a range. What the table gives the search is a
prior on the second coefficient (:func:`calib.calibration.order.coefficient2_prior`): the fibre named, or with
none named, every fibre of the table with equal odds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from calib.core.errors import InputError
from calib.core.physics import C_M_PER_S

PS_PER_NM_KM = 1e-12 / (1e-9 * 1e3)
"""ps/nm/km in s/m^2."""
PS_PER_NM2_KM = 1e-12 / (1e-18 * 1e3)
"""ps/nm^2/km in s/m^3."""


@dataclass(frozen=True)
class Fibre:
    """One fibre type: its dispersion and slope at ``wavelength_m``, with half-ranges, and where they are from."""

    name: str
    description: str
    wavelength_m: float
    dispersion: float          # D, ps/nm/km
    dispersion_range: float    # half-range of D, ps/nm/km
    slope: float               # S, ps/nm^2/km
    slope_range: float         # half-range of S, ps/nm^2/km
    source: str

    def _scale(self) -> float:
        return self.wavelength_m**2 / (2 * math.pi * C_M_PER_S)

    @property
    def beta2_s2_per_m(self) -> float:
        """``-D lambda**2 / (2 pi c)``."""
        return -self.dispersion * PS_PER_NM_KM * self._scale()

    @property
    def beta2_std_s2_per_m(self) -> float:
        """The standard uncertainty of ``beta2``: the half-range of ``D`` over ``sqrt(3)``."""
        return self.dispersion_range / math.sqrt(3) * PS_PER_NM_KM * self._scale()

    @property
    def beta3_s3_per_m(self) -> float:
        """``(lambda**2 / (2 pi c))**2 (S + 2 D / lambda)``."""
        return self._scale() ** 2 * (self.slope * PS_PER_NM2_KM + 2 * self.dispersion * PS_PER_NM_KM
                                     / self.wavelength_m)

    @property
    def beta3_std_s3_per_m(self) -> float:
        """The standard uncertainty of ``beta3`` from the half-ranges of ``S`` and ``D`` (uniform, independent)."""
        s = self.slope_range * PS_PER_NM2_KM
        d = 2 * self.dispersion_range * PS_PER_NM_KM / self.wavelength_m
        return self._scale() ** 2 * math.hypot(s, d) / math.sqrt(3)


FIBRES: dict[str, Fibre] = {f.name: f for f in (
    Fibre("G.652", "standard single-mode fibre (SMF-28 class), 1550 nm", 1550e-9, 17.0, 1.0, 0.058, 0.01,
          "ITU-T G.652 (D 13.3-18.6 ps/nm/km at 1550 nm); Corning SMF-28 Ultra datasheet (D <= 18.0 at 1550 nm, "
          "zero-dispersion slope <= 0.092, ~0.058 at 1550 nm)"),
    Fibre("G.655", "non-zero dispersion-shifted fibre (LEAF class), 1550 nm", 1550e-9, 4.0, 2.0, 0.07, 0.03,
          "ITU-T G.655 (D 1-10 ps/nm/km over 1530-1565 nm); Corning LEAF datasheet (D 2.0-6.0 at 1530-1565 nm, "
          "slope ~0.06-0.1)"),
    Fibre("DCF", "dispersion-compensating fibre, 1550 nm", 1550e-9, -150.0, 60.0, -0.5, 0.4,
          "OFS and Corning DCF modules: D -90 to -250 ps/nm/km at 1550 nm, relative dispersion slope 0.0025-0.004 "
          "/nm (S -0.1 to -0.9)"),
    Fibre("PM1550", "polarisation-maintaining PANDA fibre, 1550 nm", 1550e-9, 17.5, 1.5, 0.06, 0.02,
          "Nufern PM1550-XP and Fujikura SM15-PS-U25D datasheets (D ~16-19 ps/nm/km at 1550 nm)"),
    Fibre("HI1060", "single-mode fibre for 1060 nm (HI 1060 class), 1060 nm", 1060e-9, -38.0, 4.0, 0.25, 0.05,
          "Corning HI 1060 FLEX: normal dispersion at 1060 nm, D ~ -35 to -40 ps/nm/km"),
    Fibre("G.652-1310", "standard single-mode fibre at 1310 nm (its zero-dispersion wavelength)", 1310e-9, 0.0,
          1.5, 0.088, 0.004, "ITU-T G.652 (zero-dispersion wavelength 1300-1324 nm, slope <= 0.092 ps/nm^2/km)"),
)}


def fibre(name: str) -> Fibre:
    """The table's entry ``name`` (case-insensitive), or an error naming the table's fibres."""
    found = {k.lower(): v for k, v in FIBRES.items()}.get(name.lower())
    if found is None:
        raise InputError(f"unknown fibre {name!r}: the table holds {', '.join(FIBRES)} (calib.core.fibres)")
    return found
