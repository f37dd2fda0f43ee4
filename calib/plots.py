"""Pictures of a calibration (matplotlib, the ``[plot]`` extra, imported when first drawn).

Every function takes ``ax=`` (or ``fig=``) and returns it; every figure says
what it shows, with units on its axes.
"""

from __future__ import annotations

import numpy as np
import scipy.fft

from .errors import InputError


def pyplot():
    """``matplotlib.pyplot`` on a non-interactive backend, or :class:`InputError` naming the ``[plot]`` extra."""
    try:
        import matplotlib

        if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "ps", "cairo"):
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError("plots need matplotlib: pip install 'fmcw-calib[plot]'") from None
    return plt


def _axes(ax):
    if ax is None:
        plt = pyplot()
        _, ax = plt.subplots(figsize=(8, 4.5))
    return ax


def plot_spectrum(prepared, *, ax=None, points: int = 6000):
    """The distance spectrum after reference resampling, every detected peak marked."""
    from .spectrum import amplitude_spectrum, fft_workers

    ax = _axes(ax)
    y = prepared.resampled.samples
    size = y.size
    amplitude = amplitude_spectrum(scipy.fft.rfft(y, workers=fft_workers()), size)
    block = max(1, amplitude.size // points)
    shown = amplitude[: block * (amplitude.size // block)].reshape(-1, block).max(axis=1)
    ranges = (np.arange(shown.size) * block + block / 2) / size * prepared.range_per_cycle_m
    ax.semilogy(ranges, np.maximum(shown, 1e-12), lw=0.7, color="0.3", label="spectrum (block maxima)")
    fiber_range = prepared.fiber.range_m
    for i, peak in enumerate(prepared.peaks):
        r = peak.frequency * prepared.range_per_cycle_m
        kind = "end face" if abs(r - fiber_range) < 1e-3 else ("target" if r > fiber_range else "fibre / leakage")
        colour = {"end face": "tab:blue", "target": "tab:red", "fibre / leakage": "tab:gray"}[kind]
        ax.plot(r, peak.amplitude, "v", color=colour, ms=8)
        ax.annotate(f"{kind}\n{r:.4f} m", (r, peak.amplitude), textcoords="offset points",
                    xytext=(0, 10 + 22 * (i % 2)), ha="center", fontsize=7, color=colour)
    top = max(p.amplitude for p in prepared.peaks)
    ax.set_ylim(max(1e-12, float(np.percentile(shown, 1))) / 3, top * 30)
    ax.set_xlabel("range on the reference-resampled axis (m)")
    ax.set_ylabel("amplitude (measurement units)")
    ax.set_title("Distance spectrum after reference resampling")
    ax.set_xlim(0, max(p.frequency for p in prepared.peaks) * prepared.range_per_cycle_m * 1.15)
    return ax


def plot_peaks(prepared, result, *, ax=None, reach_bins: float = 6.0):
    """End-face and target peaks before and after compensation, overlaid on the air-distance axis."""
    from .dtft import evaluate, local_spectrum
    from .objective import SPECTRUM_REACH_BINS, air_range, compensated_spectrum
    from .peaks import PEAK_REACH_BINS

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
    ax.set_xlabel(f"air distance relative to {centre:.6f} m (um)")
    ax.set_ylabel("amplitude (measurement units)")
    ax.set_title(f"Target peak before and after compensation (k = {result.coefficient:.5e})\n"
                 f"FWHM {result.uncompensated_fwhm_m * um:.1f} um -> {result.fwhm_m * um:.1f} um; "
                 f"end face {result.reference_fwhm_m * um:.1f} um")
    ax.legend(fontsize=8)
    return ax


def plot_objective(prepared, result, *, ax=None, points: int = 121, paper_points: int = 5):
    """Compensated peak amplitude (and FWHM) against the coefficient, the optimum and the paper's sweep marked."""
    ax = _axes(ax)
    objective = prepared.objective(result.order)
    (lo, hi), *_ = result.bounds or ((result.coefficient * 0.3, result.coefficient * 3),)
    span = max(20 * objective.problem.coefficient_resolution(), 10 * (result.coefficient_std or 0))
    ks = np.linspace(max(lo, result.coefficient - span), min(hi, result.coefficient + span), points)
    rows = [objective.evaluate(k, result.coefficient2) for k in ks]
    ax.plot(ks, [e.amplitude for e in rows], color="tab:red", label="peak amplitude")
    paper = np.linspace(lo, hi, paper_points)
    scores = [objective.evaluate(k, result.coefficient2).amplitude for k in paper]
    ax.plot(paper, scores, "s", color="k", mfc="none", label=f"the paper's {paper_points}-point sweep")
    ax.axvline(result.coefficient, color="tab:red", ls=":", label=f"optimum {result.coefficient:.5e}")
    ax.set_xlabel("modulation coefficient k (1/sample)")
    ax.set_ylabel("compensated peak amplitude (measurement units)")
    ax.set_title("Objective: the compensated target peak against the coefficient")
    twin = ax.twinx()
    twin.plot(ks, [e.fwhm_m * 1e6 for e in rows], color="tab:blue", lw=0.8, ls="--")
    twin.set_ylabel("compensated FWHM (um, dashed)", color="tab:blue")
    ax.legend(fontsize=8, loc="lower center")
    return ax


def plot_corner(result, *, fig=None, bins: int = 40):
    """Corner plot of the posterior samples (coefficient(s), distance), 68 % and 95 % intervals marked."""
    if result.samples is None:
        raise InputError("no posterior samples: the corner plot needs --method emcee")
    plt = pyplot()
    samples = np.asarray(result.samples)
    names = list(result.covariance_names) or [f"x{i}" for i in range(samples.shape[1])]
    units = {"coefficient": "k (1/sample)", "coefficient2": "k2 (1/sample^2)", "distance_m": "distance (um, rel.)"}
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


def plot_repeat(records, *, ax=None):
    """Distances of repeated captures before and after compensation, relative to their means."""
    ax = _axes(ax)
    before = np.array([r["uncompensated_distance_m"] for r in records])
    after = np.array([r["distance_m"] for r in records])
    index = np.arange(1, len(records) + 1)
    um = 1e6
    ax.plot(index, (before - before.mean()) * um, "o-", color="tab:blue",
            label=f"before: std {before.std(ddof=1) * um:.2f} um" if len(records) > 1 else "before")
    ax.plot(index, (after - after.mean()) * um, "s-", color="tab:red",
            label=f"after: std {after.std(ddof=1) * um:.2f} um" if len(records) > 1 else "after")
    ax.set_xlabel("capture (number, in order)")
    ax.set_ylabel("distance minus its mean (um)")
    ax.set_title(f"Repeatability over {len(records)} captures, before and after compensation")
    ax.legend(fontsize=8)
    return ax
