"""Records of several sweeps over seeds: are the joint coefficient and the sweeps' distances right within the
uncertainties they state?

    python benchmarks/bench_sweeps.py [--shape triangle|sawtooth] [--count 3] [--snr-db 20] [--seeds 16]
                                      [--beta3 1.2e-40]

The small Table-1 scene (1 MHz) as a record of ``count`` sweeps; for each seed the joint calibration
(:func:`calib.calibrate_sweeps`): the statuses, and the pulls (error over stated std) of the coefficient, the
combined distance and each sweep's distance (RMS 1 and about 68 % within one sigma when the stds are honest),
and the joint coefficient's std over the sweeps' own (``1 / sqrt(count)`` for equal sweeps).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

import calib


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shape", default="triangle", choices=("triangle", "sawtooth"))
    parser.add_argument("--count", type=int, default=3)
    parser.add_argument("--snr-db", type=float, default=20.0)
    parser.add_argument("--seeds", type=int, default=16)
    parser.add_argument("--beta3", type=float, default=0.0, help="the fibre's beta3 (s^3/m; SMF-28: 1.2e-40)")
    args = parser.parse_args(argv)

    scene = calib.preset("paper-table1").replace(fs_hz=1e6)
    scene = scene.replace(sweep=dataclasses.replace(scene.sweep, shape=args.shape, count=args.count),
                          reference=dataclasses.replace(scene.reference, beta3_s3_per_m=args.beta3))
    scene = scene.with_overrides(measurement_snr_db=args.snr_db, reference_snr_db=40.0)
    truth = scene.truth()
    air = truth["target_air_ranges_m"][0]
    k_pulls, d_pulls, sweep_pulls, statuses, ratios = [], [], [], [], []
    for seed in range(args.seeds):
        result = calib.calibrate_sweeps(calib.simulate(scene, rng=500 + seed))
        statuses.append(result.status.name.lower())
        if not result.success:
            print(f"  seed {500 + seed}: {result.status.name.lower()}: {result.message[:200]}")
        k_pulls.append((result.coefficient - truth["coefficient"]) / result.coefficient_std)
        d_pulls.append((result.distance_m - air) / result.distance_std_m)
        sweep_pulls += [(s["distance_m"] - air) / s["distance_std_m"] for s in result.sweeps]
        ratios.append(result.coefficient_std / np.mean([s["single_coefficient_std"] for s in result.sweeps]))

    def pulls(p) -> str:
        p = np.asarray(p)
        return (f"mean {p.mean():+.2f} rms {np.sqrt(np.mean(p**2)):.2f} max|.| {np.abs(p).max():.2f} "
                f"within 1 sigma {np.mean(np.abs(p) < 1):.2f}")

    print(f"{args.shape} x{args.count}, {args.snr_db:g} dB, beta3 {args.beta3:g}, {args.seeds} seeds: statuses",
          {s: statuses.count(s) for s in sorted(set(statuses))})
    print("  k pulls:", pulls(k_pulls))
    print("  combined distance pulls:", pulls(d_pulls))
    print("  per-sweep distance pulls:", pulls(sweep_pulls))
    print(f"  joint k std / mean single k std: {np.mean(ratios):.3f} (1/sqrt({args.count}) = "
          f"{1 / np.sqrt(args.count):.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
