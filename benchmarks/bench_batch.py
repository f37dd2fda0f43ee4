"""Batch throughput on Dask: captures per second on 1 and 2 local workers, the per-capture cost against one
``numpy.fft.rfft`` of the reference channel, and each worker's peak memory against its capture.

    python benchmarks/bench_batch.py [--captures 8] [--scene paper-table1 --fs 1e6]

Timing is a benchmark, not a test: the ratios are measured in one run on this (shared) machine. Peak
memory is read in each worker process (``ru_maxrss``), started fresh (spawned) before any capture is loaded.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import calib
from calib.batches import batch_spec, run_batch


def worker_peak_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024        # Linux: kilobytes


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--captures", type=int, default=8)
    parser.add_argument("--scene", default="paper-table1")
    parser.add_argument("--fs", type=float, default=1e6, help="sampling rate of the scene (default: the small one)")
    parser.add_argument("--snr-db", type=float, default=20.0)
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args(argv)

    from distributed import Client, LocalCluster

    from calib.scene import Noise

    scene = calib.preset(args.scene).replace(fs_hz=args.fs, noise=Noise(measurement_snr_db=args.snr_db))
    with tempfile.TemporaryDirectory() as tmp:
        paths = [str(calib.save_capture(calib.simulate(scene, rng=i), Path(tmp) / f"c{i}.npz"))
                 for i in range(args.captures)]
        capture = calib.load_capture(paths[0])
        capture_bytes = capture.nbytes
        # in-process: the per-capture cost (warm) against one rfft of the reference channel
        calib.calibrate(capture)
        fft = min(_timed(lambda: np.fft.rfft(capture.reference)) for _ in range(5))
        one = min(_timed(lambda: calib.calibrate(calib.load_capture(paths[0]))) for _ in range(3))
        del capture
        spec = batch_spec(calibrate_options={})
        figures = {"scene": args.scene, "fs_hz": args.fs, "captures": args.captures, "capture_bytes": capture_bytes,
                   "rfft_s": fft, "file_to_distance_s": one, "per_capture_over_rfft": one / fft}
        for workers in (1, 2):
            with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                              dashboard_address=None) as cluster, Client(cluster) as client:
                list(run_batch(paths[:workers], spec, client=client))          # warm the workers
                start = time.perf_counter()
                rows = list(run_batch(paths, spec, client=client, keep_going=True))
                elapsed = time.perf_counter() - start
                peaks = list(client.run(worker_peak_bytes).values())
            assert all(r.get("success") for r in rows), [r.get("error") or r.get("status") for r in rows]
            figures[f"workers_{workers}"] = {"elapsed_s": elapsed, "captures_per_s": len(rows) / elapsed,
                                             "peak_worker_bytes": max(peaks),
                                             "peak_over_capture": max(peaks) / capture_bytes}
        figures["scaling_2_over_1"] = figures["workers_2"]["captures_per_s"] / figures["workers_1"]["captures_per_s"]
    print(f"{args.scene} at {args.fs / 1e6:g} MHz, {args.captures} captures of {capture_bytes / 1e6:.1f} MB")
    print(f"warm, in one process: file to distance {one:.3f} s = {one / fft:.2f} x one rfft of the reference "
          f"({fft * 1e3:.1f} ms)")
    for workers in (1, 2):
        f = figures[f"workers_{workers}"]
        print(f"{workers} worker(s): {f['captures_per_s']:.2f} captures/s ({f['elapsed_s']:.1f} s), peak worker "
              f"memory {f['peak_worker_bytes'] / 1e6:.0f} MB = {f['peak_over_capture']:.1f} x the capture")
    print(f"scaling 2 workers / 1: {figures['scaling_2_over_1']:.2f}")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1) + "\n")
    return 0


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


if __name__ == "__main__":
    sys.exit(main())
