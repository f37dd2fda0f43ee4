"""``calib report``: the figures of one calibration as PNG files and one HTML page."""

from __future__ import annotations

import html
from pathlib import Path

from .fileio import atomic_path, dumps, write_text
from .plots import plot_corner, plot_objective, plot_peaks, plot_repeat, plot_spectrum, pyplot


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    return path


def write_report(directory, prepared, result, *, repeats=(), title: str = "") -> Path:
    """PNG figures and ``index.html`` in ``directory``; returns the page's path."""
    plt = pyplot()
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    figures = []

    def figure(name, caption, draw, size=(9, 4.8)):
        fig = plt.figure(figsize=size)
        draw(fig)
        _save(fig, out / name)
        plt.close(fig)
        figures.append((name, caption))

    figure("spectrum.png", "Distance spectrum after reference resampling, every detected peak marked.",
           lambda fig: plot_spectrum(prepared, ax=fig.add_subplot()))
    figure("peaks.png", "The target peak before and after compensation, and the end face for comparison.",
           lambda fig: plot_peaks(prepared, result, ax=fig.add_subplot()))
    figure("objective.png", "Compensated peak amplitude (and FWHM) against the coefficient; the optimum and "
           "the paper's 5-point sweep marked.", lambda fig: plot_objective(prepared, result, ax=fig.add_subplot()))
    if result.samples is not None:
        dim = result.samples.shape[1]
        figure("posterior.png", "Posterior of the coefficient(s) and the distance (emcee).",
               lambda fig: plot_corner(result, fig=fig), size=(3.2 * dim, 3.2 * dim))
    if repeats:
        figure("repeat.png", "Repeated captures: distances before and after compensation.",
               lambda fig: plot_repeat(list(repeats), ax=fig.add_subplot()))

    um = 1e6
    rows = [
        ("method", f"{result.method} — {result.message}"),
        ("coefficient k", f"{result.coefficient:.6e} ± {result.coefficient_std:.2e}"),
        ("target distance", f"{result.distance_m:.7f} m ± {result.distance_std_m * um:.3f} um"),
        ("before compensation", f"{result.uncompensated_distance_m:.7f} m, FWHM {result.uncompensated_fwhm_m * um:.2f} um"),
        ("after compensation", f"FWHM {result.fwhm_m * um:.2f} um (end face {result.reference_fwhm_m * um:.2f} um)"),
        ("end face", f"{result.fiber_range_m:.6f} m"),
        ("evaluations", f"{result.nfev}"),
    ]
    if len(result.targets) > 1:
        rows.append(("all targets", "; ".join(f"{t['distance_m']:.7f} m ± {t['distance_std_m'] * um:.3f} um"
                                              for t in result.targets)))
    table = "\n".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)
    images = "\n".join(f'<figure><img src="{name}" alt="{html.escape(caption)}"><figcaption>{html.escape(caption)}'
                       f"</figcaption></figure>" for name, caption in figures)
    record = html.escape(dumps(result.to_dict(), indent=1))
    page = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>fmcw-calib report: {html.escape(title)}</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:auto}} th{{text-align:left;padding-right:1em}}
img{{max-width:100%}} pre{{background:#f4f4f4;padding:1em;overflow:auto;font-size:80%}}</style></head>
<body><h1>Calibration report</h1><p>{html.escape(title)}</p>
<table>{table}</table>
{images}
<h2>Record</h2><pre>{record}</pre></body></html>
"""
    return write_text(out / "index.html", page)
