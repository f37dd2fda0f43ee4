"""Text the command line prints: a calibration, a comparison of strategies, measurement and repeat tables.

Every function returns a string (one line or a block); printing is the
caller's. JSON output is :func:`calib.fileio.dumps` of the same records.
"""

from __future__ import annotations

import math

from .result import CalibrationResult

UM = 1e6


def calibration_text(result: CalibrationResult, *, title: str, truth: dict | None = None) -> str:
    """The coefficient, the end face, the target before and after compensation (beside a scene's truth, if given)."""
    criterion = ", FWHM criterion" if result.criterion == "fwhm" else ""
    lines = [title, f"method       {result.method}, {result.clock} clock{criterion}: {result.message} "
                    f"({result.nfev} evaluations, {result.elapsed_s:.2f} s)"]
    k_line = f"coefficient  k = {result.coefficient:.6e} ± {result.coefficient_std:.2e}"
    if truth is not None:
        k_line += (f"   (scene: {truth['coefficient']:.6e}, "
                   f"{100 * (result.coefficient / truth['coefficient'] - 1):+.3f} %)")
    lines.append(k_line)
    if result.order == 2:
        lines.append(f"             k2 = {result.coefficient2:.6e} ± {result.coefficient2_std:.2e}")
    test = result.order_test
    if test:
        lines.append(f"order        {result.order}: likelihood ratio of two coefficients against one "
                     f"{test['statistic']:.1f} ({'>' if test['chosen'] == 2 else '<='} {test['threshold']:g}, "
                     f"p = {test['p_value']:.2g})")
    lines.append(f"end face     range {result.fiber_range_m:.6f} m, FWHM {result.reference_fwhm_m * UM:.2f} um")
    header = f"{'':22}{'before':>14}{'after':>14}"
    if truth is not None:
        header += f"{'scene':>14}"
    lines.append(header)
    distance = f"{'target distance (m)':22}{result.uncompensated_distance_m:14.7f}{result.distance_m:14.7f}"
    fwhm = f"{'target FWHM (um)':22}{result.uncompensated_fwhm_m * UM:14.2f}{result.fwhm_m * UM:14.2f}"
    ranges = (truth.get("target_air_ranges_m") or [math.nan]) if truth is not None else None
    if truth is not None:
        distance += f"{ranges[0]:14.7f}"
        fwhm += f"{truth['rectangular_fwhm_m'] * UM:14.2f}"
    lines += [distance, fwhm, f"{'distance std (um)':22}{'':14}{result.distance_std_m * UM:14.3f}"]
    if len(result.targets) > 1:
        lines.append("all targets (one coefficient): " + "; ".join(
            f"{t['distance_m']:.7f} ± {t['distance_std_m'] * UM:.3f} um (at {t['range_m']:.4f} m)"
            for t in result.targets))
    if truth is not None:
        lines.append(f"{'distance error (um)':22}{(result.uncompensated_distance_m - ranges[0]) * UM:14.3f}"
                     f"{(result.distance_m - ranges[0]) * UM:14.3f}")
    timings = ", ".join(f"{k} {v:.3f}" for k, v in result.timings_s.items())
    lines.append(f"elapsed      {result.elapsed_s:.3f} s ({timings})")
    return "\n".join(lines)


def timings_text(result: CalibrationResult) -> str:
    """One log line: each stage's time, the evaluations and the status."""
    return ("stages: " + ", ".join(f"{k} {v:.3f} s" for k, v in result.timings_s.items())
            + f"; {result.nfev} evaluations; {result.status.name.lower()}")


COMPARE_HEADER = (f"{'method':30}{'coefficient':>26}{'distance (m)':>30}{'FWHM (um)':>11}{'nfev':>8}{'time (s)':>10}"
                  "  status")


def compare_row(label: str, result: CalibrationResult) -> str:
    """One strategy of ``calib compare``: coefficient and distance with their std, FWHM, evaluations, time, status."""
    k = f"{result.coefficient:.5e} ± {result.coefficient_std:.1e}"
    d = f"{result.distance_m:.7f} ± {result.distance_std_m:.1e}"
    return (f"{label:30}{k:>26}{d:>30}{result.fwhm_m * UM:11.2f}{result.nfev:8d}{result.elapsed_s:10.3f}  "
            f"{result.status.name.lower()}")


def measure_table(records: list[dict]) -> str:
    """``calib measure``: one line per capture."""
    lines = [f"{'capture':40}{'distance (m)':>18}{'std (um)':>12}{'FWHM (um)':>12}{'targets':>9}"]
    for r in records:
        lines.append(f"{r['capture'][-40:]:40}{r['distance_m']:18.9f}{r['distance_std_m'] * UM:12.3f}"
                     f"{r['fwhm_m'] * UM:12.2f}{len(r['targets']):9d}")
    return "\n".join(lines)


def repeat_table(rows: list[dict], summary: dict) -> str:
    """``calib repeat``: the distance of each capture before and after, then their mean and std."""
    lines = [f"{'capture':40}{'before (m)':>16}{'after (m)':>16}"]
    for r in rows:
        lines.append(f"{r['capture'][-40:]:40}{r['uncompensated_distance_m']:16.9f}{r['distance_m']:16.9f}")
    before, after = summary["before"], summary["after"]
    lines.append(f"{'mean':40}{before['mean_m']:16.9f}{after['mean_m']:16.9f}")
    lines.append(f"{'std (um)':40}{before['std_m'] * UM:16.3f}{after['std_m'] * UM:16.3f}")
    return "\n".join(lines)
