"""``calib report``: one self-contained HTML page of a calibration (figures embedded as PNG data URIs).

The page opens with its provenance (the tool's version, the UTC time, each
input file with its sha256, the settings), then the result, a table of every
capture (with several: each measured with the calibration of the first) and
the figures. It references no other file: it can be mailed or archived alone.
"""

from __future__ import annotations

import base64
import datetime
import html
import io
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from calib.core.fileio import dumps, write_text
from calib.core.result import UM, html_table

from .plots import plot_corner, plot_objective, plot_peaks, plot_repeat, plot_spectrum, pyplot

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from calib.core.result import CalibrationResult
    from calib.pipeline.preparation import Prepared

FIGURE_DPI = 110


def _data_uri(fig: Figure) -> str:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=FIGURE_DPI, bbox_inches="tight")
    return "data:image/png;base64," + base64.b64encode(buffer.getvalue()).decode("ascii")


def certificate(result: CalibrationResult, *, instrument: str = "", inputs: Sequence[tuple[str, str]] = (),
                date: str = "") -> str:
    """The distance's uncertainty budget as the table a calibration certificate carries (JCGM 100:2008, section 7):
    the measurand, the instrument, the inputs with their sha256 and the date; each contribution's standard
    uncertainty, sensitivity coefficient, contribution, share, type and degrees of freedom; the combined and
    expanded uncertainties. Empty where the result has no budget."""
    record = result.uncertainty_budget
    if not record:
        return ""
    head = [("measurand", "distance of the target beyond the fibre end face (air range, m)"),
            ("instrument", instrument or "not named (calib report --instrument NAME)"), ("date (UTC)", date)]
    head += [(f"input {i + 1}", f"{Path(name).name}  sha256 {digest}") for i, (name, digest) in enumerate(inputs)]
    head += [("result", f"d = {result.distance_m:.9f} m, U = {record['expanded_m'] * UM:.3f} µm "
                        f"(k = {record['coverage_factor']:g}, about 95 %)")]
    rows = [(r["name"], f"{r['standard_uncertainty']:.4g} {r['unit']}",
             f"{r['sensitivity']:.4g} {r['sensitivity_unit']}", f"{r['u_m'] * 1e9:.2f}", f"{100 * r['share']:.1f} %",
             r["type"], "∞" if r["dof"] is None else f"{r['dof']:g}") for r in record["contributions"]]
    dof = record["dof_effective"]
    rows += [("combined standard uncertainty u_c", "", "", f"{record['combined_m'] * 1e9:.2f}", "100 %", "",
              "∞" if dof is None else f"{dof:.3g}"),
             (f"expanded uncertainty U = {record['coverage_factor']:g} u_c", "", "",
              f"{record['expanded_m'] * 1e9:.2f}", "", "", "")]
    return ("<h2>Uncertainty budget (JCGM 100:2008)</h2>" + html_table(head)
            + html_table(rows, header=["input quantity", "u(x_i)", "c_i", "u_i (nm)", "share", "type",
                                       "degrees of freedom"]))


def report_path(output: str | os.PathLike) -> Path:
    """The page's path: ``output`` itself when it names an ``.html`` file, else ``output/index.html``."""
    out = Path(output)
    return out if out.suffix.lower() in (".html", ".htm") else out / "index.html"


def write_report(output: str | os.PathLike, prepared: Prepared, result: CalibrationResult, *,
                 repeats: Sequence[Mapping[str, Any]] = (), inputs: Sequence[tuple[str, str]] = (),
                 settings: Mapping[str, Any] | None = None, title: str = "", version: str = "",
                 instrument: str = "") -> Path:
    """Write the page to :func:`report_path` ``(output)``; returns its path.

    ``inputs``: ``(file name, sha256)`` of each capture; ``repeats``: the rows
    of :func:`calib.calibration.workflows.repeat_rows` (one per capture); ``settings``:
    the options the calibration ran with; ``instrument``: its name on the certificate's uncertainty table
    (:func:`certificate`).
    """
    plt = pyplot()
    figures = []

    def figure(caption: str, draw: Callable[[Figure], object], size: tuple[float, float] = (9, 4.8)) -> None:
        fig = plt.figure(figsize=size)
        draw(fig)
        figures.append((_data_uri(fig), caption))
        plt.close(fig)

    figure("Distance spectrum after reference resampling, every detected peak marked.",
           lambda fig: plot_spectrum(prepared, ax=fig.add_subplot()))
    figure("The target peak before and after compensation, and the end face for comparison.",
           lambda fig: plot_peaks(prepared, result, ax=fig.add_subplot()))
    figure("Compensated peak amplitude (and FWHM) against the coefficient over the whole search bounds; the "
           "inset zooms on the optimum. The paper's 5-point sweep is marked.",
           lambda fig: plot_objective(prepared, result, ax=fig.add_subplot()), size=(9, 5.4))
    if result.samples is not None:
        dim = result.samples.shape[1]
        figure("Posterior of the coefficient(s) and the distance (emcee).",
               lambda fig: plot_corner(result, fig=fig), size=(3.2 * dim, 3.2 * dim))
    if len(repeats) > 1:
        figure("Repeated captures: distances before and after compensation.",
               lambda fig: plot_repeat(list(repeats), ax=fig.add_subplot()))

    now = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    provenance = [("tool", f"fmcw-calib {version}"), ("created (UTC)", now)]
    provenance += [(f"input {i + 1}", f"{name}  sha256 {digest}") for i, (name, digest) in enumerate(inputs)]
    provenance += [("settings", ", ".join(f"{k}={v}" for k, v in (settings or {}).items()) or "defaults")]
    rows = [
        ("status", f"{result.status.name.lower()}: {result.message}"),
        ("method", f"{result.method}, {result.clock} clock, order {result.order}, {result.criterion} criterion"),
        ("coefficient k", f"{result.coefficient:.6e} ± {result.coefficient_std:.2e}"),
        ("target distance", f"{result.distance_m:.7f} m ± {result.distance_std_m * UM:.3f} µm "
                            f"(white noise {result.distance_std_stat_m * UM:.3f} µm, "
                            f"systematic {result.distance_std_sys_m * UM:.3f} µm)"),
        ("before compensation", f"{result.uncompensated_distance_m:.7f} m, "
                                f"FWHM {result.uncompensated_fwhm_m * UM:.2f} µm"),
        ("after compensation", f"FWHM {result.fwhm_m * UM:.2f} µm (end face {result.reference_fwhm_m * UM:.2f} µm)"),
        ("end face", f"{result.fiber_range_m:.6f} m"),
        ("evaluations, time", f"{result.nfev}, {result.elapsed_s:.2f} s"),
    ]
    if result.order == 2:
        rows.insert(3, ("k2", f"{result.coefficient2:.6e} ± {result.coefficient2_std:.2e}"))
    if len(result.targets) > 1:
        rows.append(("all targets", "; ".join(f"{t['distance_m']:.7f} m ± {t['distance_std_m'] * UM:.3f} µm"
                                              for t in result.targets)))
    captures = ""
    if repeats:
        names = [name for name, _ in inputs] or [r["capture"] for r in repeats]
        table = [(i + 1, Path(name).name, f"{r['uncompensated_distance_m']:.7f}", f"{r['distance_m']:.7f}",
                  f"{r['distance_std_m'] * UM:.3f}") for i, (name, r) in enumerate(zip(names, repeats))]
        captures = ("<h2>Captures</h2><p>Each measured with the coefficient calibrated on the first.</p>"
                    + html_table(table, header=["#", "file", "before (m)", "after (m)", "std (µm)"]))
    images = "\n".join(f'<figure><img src="{uri}" alt="{html.escape(caption)}"><figcaption>{html.escape(caption)}'
                       f"</figcaption></figure>" for uri, caption in figures)
    record = html.escape(dumps(result.to_dict(), indent=1))
    page = f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>fmcw-calib report: {html.escape(title)}</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:auto}} th{{text-align:left;padding-right:1em}}
td{{padding-right:1em}} img{{max-width:100%}} pre{{background:#f4f4f4;padding:1em;overflow:auto;font-size:80%}}
.provenance{{color:#444;font-size:90%}}</style></head>
<body><h1>Calibration report</h1><p>{html.escape(title)}</p>
<div class="provenance">{html_table(provenance)}</div>
<h2>Result</h2>{html_table(rows)}
{certificate(result, instrument=instrument, inputs=inputs, date=now)}
{captures}
{images}
<h2>Record</h2><pre>{record}</pre></body></html>
"""
    path = report_path(output)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_text(path, page)
