"""Is k right within its stated std when the data choose the order? Pulls over seeds, with beta3 in the fibre.

    python benchmarks/bench_order.py [--seeds 40] [--snr-db 10] [--beta3 0,0.6e-40,1.2e-40,3e-40] [--measure 1.8]
    python benchmarks/bench_order.py --grid [--seeds 60]

``--grid``: the honesty grid of the order by evidence (tests/realistic.py's ``honesty_row``, the slow test
``test_the_default_is_honest_over_the_grid``): default settings at -10, 0, +10 and +20 dB per sample, without
and with standard fibre's beta3, on the small instrument (2 s sweeps): one-sigma coverage of the distance and
of k, stated std over RMS error, and the RMS against the oracle's (the truth's order forced).

A short instrument (100 m reference, end face 2 m, target 1 m) built with plain numpy
(tests/realistic.py), default settings: the order test is undecided there, the case where the
chosen model's own std of ``k`` (``coefficient_std_stat``) is not honest and the stated one
(``coefficient_std``, :meth:`calib.calibration.order.OrderTest.coefficient_spread`) must be. Prints,
per ``beta3``: how often two coefficients were chosen, the pull RMS of ``k`` (all seeds, and
among each choice), its one-sigma coverage, the pull RMS with the model's own std, and the
distance's pull RMS. With ``--measure R``: each calibration also measures a capture of the same
instrument with its target at ``R`` m (``Calibration.apply``, no search), and the pulls of those
distances (among the one-coefficient calibrations apart).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))

import calib  # noqa: E402
from realistic import SMALL, Instrument, build, honesty_line, honesty_row  # noqa: E402


def rms(x) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x ** 2))) if x.size else math.nan


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=40)
    parser.add_argument("--snr-db", type=float, default=10.0)
    parser.add_argument("--beta3", default="0,0.6e-40,1.2e-40,3e-40", help="the fibre's beta3 values (s^3/m)")
    parser.add_argument("--measure", type=float, help="also measure a target at this range (m) with each calibration")
    parser.add_argument("--grid", action="store_true", help="the honesty grid (4 SNRs, with and without beta3)")
    args = parser.parse_args(argv)
    if args.grid:
        for beta3 in (0.0, 1.3e-40):
            for snr in (-10.0, 0.0, 10.0, 20.0):
                row = honesty_row(SMALL.with_(target_snr_db=snr, beta3_s3_per_m=beta3), args.seeds)
                print(honesty_line(snr, beta3, row), flush=True)
        return 0
    base = Instrument(end_face=(2.0, 1.0), targets=((1.0, 0.6),), target_snr_db=args.snr_db)
    print(f"100 m reference, end face 2 m, target 1 m at {args.snr_db:g} dB, {args.seeds} seeds, default settings")
    for beta3 in (float(b) for b in args.beta3.split(",")):
        inst = base.with_(beta3_s3_per_m=beta3)
        rows = []
        for seed in range(args.seeds):
            capture = build(inst, rng=100 + seed)
            r = calib.calibrate(capture)
            error = r.coefficient - inst.coefficient
            measured = math.nan
            if args.measure is not None:
                other = build(inst.with_(targets=((args.measure, 0.6),)), rng=5000 + seed)
                m = calib.Calibration.from_result(r, capture).apply(other)
                measured = (m.distance_m - args.measure) / m.distance_std_m
            rows.append((r.order, error / r.coefficient_std, error / r.coefficient_std_stat,
                         (r.distance_m - inst.distance_m) / r.distance_std_m, measured))
        a = np.array(rows)
        two = a[:, 0] == 2
        print(f"beta3 {beta3:.1e}: order 2 in {two.mean():.2f}; k pull RMS {rms(a[:, 1]):.2f} (one coefficient "
              f"{rms(a[~two, 1]):.2f}, two {rms(a[two, 1]):.2f}), coverage {np.mean(np.abs(a[:, 1]) < 1):.2f}; "
              f"with the model's own std {rms(a[:, 2]):.2f}; distance {rms(a[:, 3]):.2f}"
              + (f"; measured at {args.measure:g} m: pull RMS {rms(a[:, 4]):.2f} (one-coefficient calibrations "
                 f"{rms(a[~two, 4]):.2f})" if args.measure is not None else ""), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
