"""The constants and closed-form relations every stage cites: one place for each formula.

Conventions (docs/model.md): ranges are one-way, ``R = f * c * tau_ref`` on the
reference-resampled axis; after reference resampling the air path carries
the phase ``pi r n (1 - k n + k2 n**2)``.
"""

from __future__ import annotations

import math
from typing import Any

C_M_PER_S = 299_792_458.0
"""Speed of light in vacuum (m/s); air is treated as vacuum."""

NOMINAL_VG_M_PER_S = 2.0437e8
"""Group velocity of standard single-mode fibre at 1550 nm (m/s): the default of a simulated reference and the
velocity the default search bounds assume."""

MAX_BETA2_S2_PER_M = 300e-27
"""Default search range: |beta2| up to 300 ps^2/km: standard fibre is ~22, dispersion-compensating
fibre up to ~250 (D = -200 ps/nm/km at 1550 nm)."""

MAX_BETA3_S3_PER_M = 1e-38
"""Default range of the second coefficient: |beta3| up to 10 ps^3/km (SMF-28: ~0.1)."""

RECTANGULAR_FWHM_BINS = 1.2067
"""FWHM of the rectangular-window amplitude spectrum of a tone, in bins."""


def coefficient(beta2_s2_per_m: float, vg_m_per_s: float, tau_ref_s: float, *, sign: float = 1.0) -> float:
    """Modulation coefficient ``k = +/- pi * beta2 * vg / (2 * tau_ref)`` (1/sample).

    Inverting the reference phase ``Phi_ref(dw) = pi n`` to first order in
    ``beta2``; ``sign`` is +1 for an up-sweep, -1 for a down-sweep.
    """
    return sign * math.pi * beta2_s2_per_m * vg_m_per_s / (2 * tau_ref_s)


def coefficient2(beta2_s2_per_m: float, beta3_s3_per_m: float, vg_m_per_s: float, tau_ref_s: float) -> float:
    """Second coefficient of ``1 - k n + k2 n**2``: ``k2 = 2 k**2 - pi**2 vg beta3 / (6 tau_ref**2)`` (1/sample**2).

    Inverting ``Phi_ref(dw) = +/- pi n`` to second order; the same for either
    sweep direction.
    """
    k = coefficient(beta2_s2_per_m, vg_m_per_s, tau_ref_s)
    return 2 * k * k + coefficient2_offset(beta3_s3_per_m, vg_m_per_s, tau_ref_s)


def coefficient2_offset(beta3_s3_per_m: float, vg_m_per_s: float, tau_ref_s: float) -> float:
    """``k2 - 2 k**2``: what ``beta3`` adds to the second coefficient, ``-pi**2 vg beta3 / (6 tau_ref**2)``
    (:func:`coefficient2`)."""
    return -math.pi**2 * vg_m_per_s * beta3_s3_per_m / (6 * tau_ref_s**2)


def tied_coefficient2(k: Any) -> Any:
    """The second coefficient ``beta2`` alone gives, ``2 k**2`` (:func:`coefficient2` without ``beta3``).

    A one-coefficient model is ``1 - k n + 2 k**2 n**2``: exact for a fibre
    without third-order dispersion, so that a second free coefficient is
    needed only for ``beta3``. (With ``1 - k n`` alone, the best ``k`` would sit
    ``1.5 N 2 k**2`` off the fibre's.)
    Works on numbers and on traced JAX values.
    """
    return 2 * k * k


def max_range_m(tau_ref_s: float) -> float:
    """Unambiguous range ``c * tau_ref / 2`` of the reference-resampled spectrum (m)."""
    return C_M_PER_S * tau_ref_s / 2


def default_bounds(tau_ref_s: float, order: int = 1) -> tuple[tuple[float, float], ...]:
    """Search bounds from physics: ``|k| <= pi * beta2_max * vg / (2 tau_ref)`` (|beta2| <= 300 ps^2/km), both signs.

    The sign of ``k`` follows the sweep direction, so both are searched. The
    second coefficient is bounded by :func:`coefficient2` at the largest
    ``|beta2|`` with ``|beta3|`` up to 10 ps^3/km, the sign that makes both of
    its terms add.
    """
    k_max = coefficient(MAX_BETA2_S2_PER_M, NOMINAL_VG_M_PER_S, tau_ref_s)
    bounds: tuple[tuple[float, float], ...] = ((-k_max, k_max),)
    if order == 2:
        k2_max = coefficient2(MAX_BETA2_S2_PER_M, -MAX_BETA3_S3_PER_M, NOMINAL_VG_M_PER_S, tau_ref_s)
        bounds += ((-k2_max, k2_max),)
    return bounds


def with_chirp(k: float, k2: float, chirp: float, order: int) -> tuple[float, float]:
    """A capture's own ``(k, k2)`` with a moving target's chirp: the range's change during a sweep adds
    ``A dnu**2`` to the air phase, and ``dnu`` is ``n (1 - k n + ...)``, so the chirp ``c`` goes into ``k``
    and ``2 k c`` into ``k2`` (:attr:`calib.calibration.joint.JointSearch.chirp`); one coefficient's ``k2``
    stays tied."""
    moved = k + chirp
    return moved, (k2 + 2 * k * chirp if order == 2 else tied_coefficient2(moved))


def without_chirp(k: float, k2: float, chirp: float, order: int) -> tuple[float, float]:
    """The inverse of :func:`with_chirp`: the fibre's own ``(k, k2)`` under a capture's observed ones."""
    fibre = k - chirp
    return fibre, (k2 - 2 * fibre * chirp if order == 2 else tied_coefficient2(fibre))


def motion_chirp(velocity_m_per_s: float, speed_hz_per_s: float, tau_ref_s: float, range_m: float) -> float:
    """The offset a target moving at ``v`` (positive: receding) puts on a sweep's ``k`` (:func:`with_chirp`):
    ``-v / (2 mu tau_ref R)``, ``mu`` the sweep's speed (Hz/s, rising) and ``R`` its apparent range (docs/model.md,
    section 8: the range's change ``v t`` during the sweep is ``v dnu / mu`` of range in the optical frequency,
    a phase ``2 pi (2 v / (c mu)) dnu**2 / 2`` whose ``dnu**2`` the clock's ``k`` term also makes)."""
    return -velocity_m_per_s / (2.0 * speed_hz_per_s * tau_ref_s * range_m)
