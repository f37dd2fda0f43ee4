"""Text the command line prints: a comparison of strategies, measurement and repeat tables (a calibration's
is :meth:`calib.core.result.CalibrationResult.summary`).

Every function returns a string (one line or a block); printing is the
caller's. JSON output is :func:`calib.core.fileio.dumps` of the same records.
"""

from __future__ import annotations

from calib.core.result import UM, CalibrationResult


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


def service_calibration_text(record: dict) -> str:
    """``calib submit --wait``: a calibration record of the service (one capture's, or a joint one's)."""
    def number(key: str, fmt: str, scale: float = 1.0) -> str:
        value = record.get(key)
        return "-" if value is None else format(value * scale, fmt)

    lines = [f"calibration {record['id']} of {record['instrument']}, capture {record.get('capture') or 'joint'} "
             f"({record['created_at']})",
             f"method       {record.get('method')}, {record.get('clock')} clock: {record.get('status')}"
             + ("" if record.get("message") in (None, record.get("status")) else f" ({record['message']})"),
             f"coefficient  k = {number('coefficient', '.6e')} ± {number('coefficient_std', '.2e')} "
             f"(order {record.get('order')})"]
    if record.get("order") == 2:
        lines.append(f"             k2 = {number('coefficient2', '.6e')} ± {number('coefficient2_std', '.2e')}")
    if "distance_m" in record:
        lines.append(f"distance     {number('distance_m', '.7f')} m ± {number('distance_std_m', '.3f', UM)} um")
    return "\n".join(lines)


def token_table(records: list[dict]) -> str:
    """``calib token list``: one line per token (its id, role, name, when made and revoked; never a secret)."""
    lines = [f"{'id':18}{'role':11}{'created':29}{'revoked':29}name"]
    for r in records:
        lines.append(f"{r['id']:18}{r['role']:11}{r['created_at']:29}{r['revoked_at'] or '-':29}{r['name']}")
    return "\n".join(lines)
