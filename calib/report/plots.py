"""Pictures of a calibration (matplotlib, the ``[plot]`` extra, imported when first drawn).

Every function takes ``ax=`` (or ``fig=``) and returns it; every figure says
what it shows, with units on its axes.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from calib.core.errors import InputError

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from calib.core.result import CalibrationResult
    from calib.pipeline.preparation import Prepared


def pyplot() -> ModuleType:
    """``matplotlib.pyplot`` on a non-interactive backend, or :class:`InputError` naming the ``[plot]`` extra."""
    try:
        import matplotlib

        if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "ps", "cairo"):
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("plots need matplotlib: pip install 'fmcw-calib[plot]'") from None
    return plt


def _axes(ax: Axes | None) -> Axes:
    if ax is None:
        plt = pyplot()
        _, ax = plt.subplots(figsize=(8, 4.5))
    return ax


def plot_spectrum(prepared: Prepared, *, ax: Axes | None = None, points: int = 6000) -> Axes:
    """The distance spectrum after reference resampling, every detected peak marked."""
    from calib.dsp.fourier import rfft
    from calib.dsp.spectrum import amplitude_spectrum

    ax = _axes(ax)
    y = prepared.resampled.samples
    size = y.size
    amplitude = amplitude_spectrum(rfft(y), size)
    block = max(1, amplitude.size // points)
    shown = amplitude[: block * (amplitude.size // block)].reshape(-1, block).max(axis=1)
    ranges = (np.arange(shown.size) * block + block / 2) / size * prepared.range_per_cycle_m
    ax.semilogy(ranges, np.maximum(shown, 1e-12), lw=0.7, color="0.3", label="spectrum (block maxima)")
    fiber_range = prepared.fiber.range_m
    right = max(p.frequency for p in prepared.peaks) * prepared.range_per_cycle_m * 1.15
    peaks = sorted(prepared.peaks, key=lambda p: p.frequency)
    levels = label_levels([p.frequency * prepared.range_per_cycle_m / right for p in peaks])
    for peak, level in zip(peaks, levels):
        r = peak.frequency * prepared.range_per_cycle_m
        kind = "end face" if abs(r - fiber_range) < 1e-3 else ("target" if r > fiber_range else "fibre / leakage")
        colour = {"end face": "tab:blue", "target": "tab:red", "fibre / leakage": "tab:gray"}[kind]
        ax.plot(r, peak.amplitude, "v", color=colour, ms=8)
        x = r / right
        ax.annotate(f"{kind}\n{r:.4f} m", (r, peak.amplitude), textcoords="offset points",
                    xytext=(0, 10 + 24 * level), ha="left" if x < 0.06 else ("right" if x > 0.94 else "center"),
                    fontsize=7, color=colour,
                    arrowprops=dict(arrowstyle="-", color=colour, lw=0.5) if level else None)
    top = max(p.amplitude for p in prepared.peaks)
    ax.set_ylim(max(1e-12, float(np.percentile(shown, 1))) / 3, top * 10 ** (1.5 + 0.5 * max(levels)))
    ax.set_xlabel("range on the reference-resampled axis (m)")
    ax.set_ylabel("amplitude (measurement units)")
    ax.set_title("Distance spectrum after reference resampling")
    ax.set_xlim(0, right)
    return ax


def label_levels(positions: Iterable[float], *, gap: float = 0.13) -> list[int]:
    """A stacking level per label at ``positions`` (sorted, fractions of the axis width): each takes the lowest
    level whose last label is at least ``gap`` to its left, so no two labels of one level overlap."""
    last: list[float] = []
    levels = []
    for x in positions:
        level = next((i for i, prev in enumerate(last) if x - prev >= gap), len(last))
        if level == len(last):
            last.append(x)
        else:
            last[level] = x
        levels.append(level)
    return levels


def plot_peaks(prepared: Prepared, result: CalibrationResult, *, ax: Axes | None = None,
               reach_bins: float = 6.0) -> Axes:
    """End-face and target peaks before and after compensation, overlaid on the air-distance axis."""
    from calib.dsp.dtft import evaluate, local_spectrum
    from calib.pipeline.objective import SPECTRUM_REACH_BINS, air_range, compensated_spectrum
    from calib.pipeline.peaks import PEAK_REACH_BINS

    ax = _axes(ax)
    y = prepared.resampled.samples
    size = y.size
    per_cycle = prepared.range_per_cycle_m
    offsets = np.linspace(-reach_bins, reach_bins, 601) / size
    um = 1e6
    centre = result.distance_m
    spec = local_spectrum(y, prepared.target.frequency, PEAK_REACH_BINS / size)
    before = np.abs(evaluate(spec, prepared.target.frequency + offsets))
    before_axis = (prepared.target.frequency + offsets) * per_cycle - prepared.fiber.range_m
    ax.plot((before_axis - centre) * um, before, color="tab:orange", label="target, before compensation")
    fib = local_spectrum(y, prepared.fiber.frequency, PEAK_REACH_BINS / size)
    face = np.abs(evaluate(fib, prepared.fiber.frequency + offsets))
    ax.plot(offsets * per_cycle * um, face, color="tab:blue", ls="--",
            label="end face (shifted onto the target)")
    problem = prepared.problem
    _, comp, step = compensated_spectrum(problem, result.coefficient, result.coefficient2)
    nu = np.linspace(-SPECTRUM_REACH_BINS, SPECTRUM_REACH_BINS, 2001) / problem.count
    after_axis = air_range(problem, nu, step)
    keep = np.abs(after_axis - centre) < reach_bins * per_cycle / size
    ax.plot((after_axis[keep] - centre) * um, np.abs(evaluate(comp, nu[keep])), color="tab:red",
            label="target, after compensation")
    ax.set_xlabel(f"air distance relative to {centre:.6f} m (µm)")
    ax.set_ylabel("amplitude (measurement units)")
    ax.set_title(f"Target peak before and after compensation (k = {result.coefficient:.5e})\n"
                 f"FWHM {result.uncompensated_fwhm_m * um:.1f} µm -> {result.fwhm_m * um:.1f} µm; "
                 f"end face {result.reference_fwhm_m * um:.1f} µm")
    ax.legend(fontsize=8)
    return ax


def plot_objective(prepared: Prepared, result: CalibrationResult, *, ax: Axes | None = None, points: int = 401,
                   zoom_points: int = 121, paper_points: int = 5) -> Axes:
    """Compensated peak amplitude against the coefficient over the whole search bounds (the dense sweep's own
    grid where the result has one), an inset zoomed on the optimum with the FWHM, and the paper's sweep."""
    ax = _axes(ax)
    objective = prepared.objective(result.order)
    (lo, hi), *_ = result.bounds or ((result.coefficient * 0.3, result.coefficient * 3),)
    grid = None if result.grid is None else np.asarray(result.grid, dtype=float)
    if grid is not None and grid.ndim == 1 and grid.size >= 21 and result.criterion == "amplitude":
        ks, amplitude = grid, np.asarray(result.scores, dtype=float)
    else:
        ks = np.linspace(lo, hi, points)
        amplitude = np.array([objective.evaluate(k, result.coefficient2).amplitude for k in ks])
    ax.plot(ks, amplitude, color="tab:red", lw=0.8, label="peak amplitude")
    paper = np.linspace(lo, hi, paper_points)
    scores = [objective.evaluate(k, result.coefficient2).amplitude for k in paper]
    ax.plot(paper, scores, "s", color="k", mfc="none", label=f"the paper's {paper_points}-point sweep")
    ax.axvline(result.coefficient, color="tab:red", ls=":", label=f"optimum {result.coefficient:.5e}")
    ax.set_xlim(lo, hi)
    ax.set_xlabel("modulation coefficient k (1/sample)")
    ax.set_ylabel("compensated peak amplitude (measurement units)")
    ax.set_title("Objective over the search bounds: the compensated target peak against the coefficient")
    ax.legend(fontsize=8, loc="upper left")
    span = max(20 * objective.problem.coefficient_resolution(), 10 * (result.coefficient_std or 0))
    near = np.linspace(max(lo, result.coefficient - span), min(hi, result.coefficient + span), zoom_points)
    rows = [objective.evaluate(k, result.coefficient2) for k in near]
    # matplotlib documents bounds as a list [x0, y0, width, height]; its stub accepts only a tuple
    inset = ax.inset_axes([0.62, 0.42, 0.36, 0.5])  # type: ignore[arg-type]
    inset.plot(near, [e.amplitude for e in rows], color="tab:red")
    inset.axvline(result.coefficient, color="tab:red", ls=":")
    inset.set_title("near the optimum", fontsize=8)
    inset.tick_params(labelsize=6)
    inset.xaxis.get_offset_text().set_fontsize(6)
    twin = inset.twinx()
    twin.patch.set_visible(False)
    twin.plot(near, [e.fwhm_m * 1e6 for e in rows], color="tab:blue", lw=0.8, ls="--")
    twin.set_ylabel("FWHM (µm, dashed)", color="tab:blue", fontsize=7)
    twin.tick_params(labelsize=6)
    return ax


def plot_corner(result: CalibrationResult, *, fig: Figure | None = None, bins: int = 40) -> Figure:
    """Corner plot of the posterior samples (coefficient(s), distance), 68 % and 95 % intervals marked."""
    if result.samples is None:
        raise InputError("no posterior samples: the corner plot needs --method emcee")
    plt = pyplot()
    samples = np.asarray(result.samples)
    names = list(result.covariance_names) or [f"x{i}" for i in range(samples.shape[1])]
    units = {"coefficient": "k (1/sample)", "coefficient2": "k2 (1/sample^2)", "distance_m": "distance (µm, rel.)"}
    data = samples.copy()
    if "distance_m" in names:
        j = names.index("distance_m")
        data[:, j] = (samples[:, j] - np.median(samples[:, j])) * 1e6
    dim = data.shape[1]
    if fig is None:
        fig = plt.figure(figsize=(3 * dim, 3 * dim))
    axes = fig.subplots(dim, dim, squeeze=False)
    for i in range(dim):
        for j in range(dim):
            ax = axes[i, j]
            if j > i:
                ax.axis("off")
            elif i == j:
                ax.hist(data[:, i], bins=bins, color="tab:blue", histtype="step")
                for q, style in (([16, 84], "--"), ([2.5, 97.5], ":")):
                    for v in np.percentile(data[:, i], q):
                        ax.axvline(v, color="k", ls=style, lw=0.8)
                ax.set_yticks([])
            else:
                ax.hist2d(data[:, j], data[:, i], bins=bins, cmap="Blues")
            if i == dim - 1:
                ax.set_xlabel(units.get(names[j], names[j]))
            if j == 0 and i > 0:
                ax.set_ylabel(units.get(names[i], names[i]))
    fig.suptitle(f"Posterior (emcee): {result.chain.get('effective_samples', 0):.0f} effective samples; "
                 "dashed: 68 % interval, dotted: 95 %")
    return fig


def plot_repeat(records: Sequence[Mapping[str, Any]], *, ax: Axes | None = None) -> Axes:
    """Distances of repeated captures before and after compensation, relative to their means; one tick per
    capture, named by its file."""
    from pathlib import Path

    ax = _axes(ax)
    before = np.array([r["uncompensated_distance_m"] for r in records])
    after = np.array([r["distance_m"] for r in records])
    index = np.arange(1, len(records) + 1)
    um = 1e6
    ax.plot(index, (before - before.mean()) * um, "o-", color="tab:blue",
            label=f"before: std {before.std(ddof=1) * um:.3f} µm" if len(records) > 1 else "before")
    ax.plot(index, (after - after.mean()) * um, "s-", color="tab:red",
            label=f"after: std {after.std(ddof=1) * um:.3f} µm" if len(records) > 1 else "after")
    ax.set_xticks(index)
    names = [Path(str(r.get("capture", i))).name for i, r in zip(index, records)]
    ax.set_xticklabels([f"{i}\n{n}" for i, n in zip(index, names)], fontsize=7,
                       rotation=30 if len(records) > 6 else 0)
    ax.set_xlabel("capture (in order)")
    ax.set_ylabel("distance minus its mean (µm)")
    ax.set_title(f"Repeatability over {len(records)} captures, before and after compensation")
    ax.legend(fontsize=8)
    return ax
