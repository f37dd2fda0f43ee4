"""The compensation: modulated clock and resampling of the air signal (docs/model.md, section 4, steps 5-6).

Modulated clock ``psi_k(n) = psi_0(n) * (1 - k*n [+ k2*n**2])`` with

* ``"end-face"`` (the paper): ``psi_0 = phase_fib(n) - phase_fib(0)``, the
  measured end-face phase; it carries every error the end face shares with
  the target (residual sweep nonlinearity, reference drift);
* ``"synthetic"`` (the paper's Discussion: "a single frequency signal can be
  directly constructed ... to replace it"): the fitted end-face tone
  ``exp(2j*pi*f_fib*n)`` replaces the measured end face, in the phase operation
  and as the clock ``psi_0 = pi * a * n`` of any density ``a`` (default the end
  face's, ``a = 2 f_fib``; a denser clock keeps a target far beyond the end
  face unaliased). No end-face noise enters but through ``f_fib``: in white
  noise it reaches the joint-model bound (:mod:`calib.pipeline.uncertainty`), while the
  end-face clock also cancels errors the end face shares with the target
  (residual sweep nonlinearity, drift of the reference).

The air signal is resampled where ``psi_k`` crosses equal steps: at the right
``k`` it becomes a pure tone ``exp(i*kappa*psi)`` with ``kappa = tau_air/tau_clk``,
so ``R_air = kappa * R_clk`` (``R_clk = R_fib`` for the end-face clock).

The paper reads the air signal at every ``pi`` of ``psi``; its spectrum near
the target only depends on the band the air signal occupies. We read it on
``Q`` equal steps spanning exactly ``[0, psi_k(N-1)]`` (``Q`` a few times the
band, not ``N``) with trapezoid end weights: the same rectangular window in
``psi``, a continuous function of ``k`` (no sample entering or leaving the
record), and a few thousand points per evaluation. Tests compare it with the
paper's literal every-``pi`` resampling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from calib.core.errors import InputError, check_choice
from calib.core.jaxtools import pytree
from calib.dsp.fourier import fast_length
from calib.dsp.resample import resample
from calib.dsp.spectrum import check_window
from calib.dsp.spectrum import window as window_weights

from .separation import Separated

if TYPE_CHECKING:
    from calib.core.jaxtools import Array

CLOCKS = ("end-face", "synthetic")
OUTPUT_OVERSAMPLE = 2.5
"""Output samples per bin of the air signal's band (2 would be Nyquist)."""
SEARCH_HALF_WIDTH_BINS = 24.0
"""Half width of the band searched for the compensated peak (bins of the record)."""


@pytree
@dataclass(frozen=True)
class AirProblem:
    """Everything one evaluation of the compensated spectrum needs (arrays numpy or JAX).

    Attributes
    ----------
    air : array (complex)
        ``z_air`` at baseband on the coarse grid (valid points only).
    carrier : float
        Carrier of ``z_air`` (cycles per reference-resampled sample).
    spacing : float
        Grid step (reference-resampled samples).
    clock_base : array
        ``psi_0`` on the grid (rad), ``clock_base[0] == 0``.
    clock_end : float
        ``psi_0(N - 1)`` (rad).
    last : float
        ``N - 1``.
    kappa0 : float
        Demodulation frequency of the output (rad of air phase per rad of ``psi``).
    range_per_radian_m : float
        ``R_clk``: an output tone ``exp(i*kappa*psi)`` is at ``R_air = kappa * R_clk``.
    weights : array
        Trapezoid end weights times the spectral window, ``count`` values.
    count : int
        Output samples ``Q``.
    clock : str
        ``"end-face"`` or ``"synthetic"``.
    window : str
        Spectral window over the compensated record.
    search_bins : float
        Half width (bins of the output) of the band the compensated peak is searched in
        (:data:`SEARCH_HALF_WIDTH_BINS`; wider where a coefficient far from the fibre's moves the peak further:
        a moving target's chirp, :func:`calib.calibration.joint.joint_search`).
    """

    air: Array
    carrier: float
    spacing: float
    clock_base: Array
    clock_end: float
    last: float
    kappa0: float
    range_per_radian_m: float
    weights: Array
    count: int
    clock: str
    window: str = "rectangular"
    search_bins: float = SEARCH_HALF_WIDTH_BINS

    STATIC = ("count", "clock", "window", "search_bins")

    def as_xp(self, xp: ModuleType) -> AirProblem:
        """The same problem with its arrays in namespace ``xp``."""
        arrays = {f.name: xp.asarray(getattr(self, f.name)) for f in fields(self)
                  if isinstance(getattr(self, f.name), np.ndarray)}
        return replace(self, **arrays)

    def parts(self) -> dict:
        """The numbers that vary between captures (arrays and scalars), for ``vmap``."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name not in self.STATIC}

    def with_parts(self, parts: dict) -> AirProblem:
        """The same problem with ``parts`` (names of :meth:`parts`) replaced: a batch's stacked numbers, or one
        capture's under ``vmap``."""
        return replace(self, **parts)

    def with_count(self, count: int) -> AirProblem:
        """The same problem read on ``count`` output samples (captures batched together need one count)."""
        return replace(self, count=int(count), weights=output_weights(int(count), self.window))

    def coefficient_resolution(self, order: int = 1) -> float:
        """Change of ``k`` (order 1) or ``k2`` (order 2) that leaves 1 rad of residual phase over the record.

        The air phase is ``2*pi*carrier*n*(1 - k*n + k2*n**2)``; a coefficient
        error ``dk`` leaves ``2*pi*carrier*dk*N**2`` of quadratic phase. The
        objective's peak in ``k`` is a few of these wide: grids step by half of it.
        """
        scale = 2 * math.pi * abs(self.carrier) * (self.last + 1) ** (order + 1)
        return 1.0 / scale


def air_problem(separated: Separated, *, fiber_frequency: float, range_per_cycle_m: float,
                clock: str = "synthetic", density: float | None = None, window: str = "rectangular",
                count: int | None = None, step: int = 1, search_bins: float = SEARCH_HALF_WIDTH_BINS) -> AirProblem:
    """Set up the compensation of one capture.

    Parameters
    ----------
    separated : Separated
    fiber_frequency : float
        True (sub-bin) end-face frequency ``f_fib`` (cycles per sample): the synthetic clock's tone. The
        end-face clock's scale is the end face's own frequency at ``n = 0``
        (:meth:`calib.pipeline.separation.Separated.fiber_start_frequency`), which differs when the end face is chirped.
    range_per_cycle_m : float
        ``c * tau_ref / step`` (m): range of one cycle per sample.
    clock : {"end-face", "synthetic"}
    density : float, optional
        Synthetic clock density ``a`` (half cycles per reference half cycle); default ``2 f_fib``.
    window : str
        Spectral window over the compensated record.
    count : int, optional
        Output samples; default 2.5 times the air signal's bandwidth, which
        leaves it unaliased (the end-face clock's air band is both bands wide,
        the synthetic clock's only the target's).
    step : int
        Reference half cycles per sample of ``separated`` (and of the
        frequencies and range above: :attr:`calib.pipeline.reference.ReferenceResampled.step`).
        The problem is set in half cycles: its grid, carrier and ``n``, so
        that ``k`` is the paper's coefficient (per half cycle) whatever the step.
    """
    check_choice(clock, CLOCKS, "clock")
    check_window(window)
    valid = separated.valid_points
    positions = separated.positions[:valid] * step
    last = float((separated.size - 1) * step)
    if clock == "end-face":
        base = separated.fiber_phase[:valid]
        end = float(separated.fiber_phase_at(separated.size - 1))
        density = 2 * separated.fiber_start_frequency() / step     # the scale at n = 0, where tau_ref is known
        air, carrier = separated.air[:valid], separated.air_carrier / step
    else:
        density = 2 * fiber_frequency / step if density is None else float(density)
        if not density > 0:
            raise InputError(f"synthetic clock density must be positive, got {density}")
        base = math.pi * density * positions
        end = math.pi * density * last
        # the phase operation with the fitted tone is a shift of the target band by -f_fib
        air, carrier = separated.target.values[:valid], (separated.target.carrier - fiber_frequency) / step
    if not np.all(np.diff(base) > 0):
        raise InputError("the end-face phase is not monotone: the end-face peak is too weak or too noisy "
                         "to clock on; try --clock synthetic")
    if count is None:
        half_band = separated.half_widths_bins[1] + (separated.half_widths_bins[0] if clock == "end-face" else 0.0)
        count = fast_length(int(math.ceil(OUTPUT_OVERSAMPLE * 2 * (half_band + 2))))
    count = int(count)
    return AirProblem(
        air=air, carrier=carrier, spacing=separated.spacing * step,
        clock_base=base, clock_end=end, last=last,
        kappa0=2 * carrier / density,
        range_per_radian_m=density * range_per_cycle_m * step / 2,
        weights=output_weights(count, window), count=count, clock=clock, window=window,
        search_bins=float(search_bins),
    )


def output_weights(count: int, window: str) -> np.ndarray:
    """Weights of the ``count`` compensated samples: trapezoid ends (the record spans exactly ``[0, psi_k(N-1)]``)
    times the spectral window."""
    weights = np.ones(count)
    weights[[0, -1]] = 0.5
    shape = window_weights(window, count)
    return weights if shape is None else weights * shape


def stack_problems(problems: list[AirProblem]) -> AirProblem:
    """Several captures' problems as one whose arrays and numbers gain a leading batch axis (for ``vmap``).

    They need the same ``count``, clock and window. Shorter grids are padded at the
    end: the clock continues its last slope (it stays monotone) and the air
    signal repeats its last value; neither is read, since every crossing lies
    before ``n = N - 1``.
    """
    if len({(p.count, p.clock, p.window) for p in problems}) != 1:
        raise InputError("captures batched together need the same output count, clock and window")
    size = max(p.air.shape[0] for p in problems)
    stacked: dict = {}
    for name in problems[0].parts():
        values = []
        for p in problems:
            value = getattr(p, name)
            if name in ("air", "clock_base") and value.shape[0] < size:
                extra = size - value.shape[0]
                if name == "air":
                    value = np.concatenate([value, np.full(extra, value[-1])])
                else:
                    slope = value[-1] - value[-2]
                    value = np.concatenate([value, value[-1] + slope * np.arange(1, extra + 1)])
            values.append(value)
        stacked[name] = np.stack([np.asarray(v) for v in values])
    return problems[0].with_parts(stacked)


def modulated_clock(problem: AirProblem, k: Array, k2: Array = 0.0, *, xp: ModuleType = np) -> tuple[Array, Array]:
    """``psi_k`` on the grid and its value at ``n = N - 1``."""
    n = xp.arange(problem.clock_base.shape[0]) * problem.spacing
    factor = 1.0 - k * n + k2 * n * n
    end = problem.clock_end * (1.0 - k * problem.last + k2 * problem.last**2)
    return problem.clock_base * factor, end


def compensate(problem: AirProblem, k: Array, k2: Array = 0.0, *, xp: ModuleType = np) -> tuple[Array, Array]:
    """Resample the air signal on the modulated clock: ``Q`` equal steps over ``[0, psi_k(N-1)]``.

    Returns
    -------
    output : array (complex)
        ``z_air`` at the crossings, demodulated by ``exp(-i*kappa0*psi)``.
    step : float
        Clock phase per output sample (rad).
    """
    psi, end = modulated_clock(problem, k, k2, xp=xp)
    step = end / (problem.count - 1)
    out = resample(problem.air, psi, step, count=problem.count, kind="cubic", xp=xp)
    n = out.positions * problem.spacing
    psi_q = step * xp.arange(problem.count)
    output = out.values * xp.exp(1j * (2 * math.pi * problem.carrier * n - problem.kappa0 * psi_q))
    return output, step
