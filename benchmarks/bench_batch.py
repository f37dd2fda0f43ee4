"""Batch throughput on Dask: captures per second on 1 and 2 local workers, the per-capture cost against one
``numpy.fft.rfft`` of the reference channel, and each worker's peak memory against its capture; then, for
each full-size preset, file to distance warm and in a fresh process against one rfft, and that process's
peak memory against its capture.

    python benchmarks/bench_batch.py [--captures 8] [--scene paper-table1 --fs 1e6]
                                     [--presets paper-table1,paper-experiment | none]

Timing is a benchmark, not a test: the ratios are measured in one run on this (shared) machine. Peak
memory is read in each worker process (VmHWM), started fresh (spawned) before any capture is loaded.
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
from calib.calibration.batches import batch_spec, run_batch


def worker_peak_bytes() -> int:
    """Peak resident memory of this process image (Linux's VmHWM, which starts afresh at exec, unlike
    ``ru_maxrss``, which a child forked from a large process inherits)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024        # Linux: kilobytes


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--captures", type=int, default=8)
    parser.add_argument("--scene", default="paper-table1")
    parser.add_argument("--fs", type=float, default=1e6, help="sampling rate of the scene (default: the small one)")
    parser.add_argument("--snr-db", type=float, default=20.0)
    parser.add_argument("--json", type=Path, help="also write the figures here")
    parser.add_argument("--presets", default="paper-table1,paper-experiment",
                        help="full-size presets to time file to distance on ('none': skip)")
    args = parser.parse_args(argv)

    from distributed import Client, LocalCluster

    from calib.sim.scene import Noise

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
    presets = [] if args.presets == "none" else args.presets.split(",")
    for name in presets:
        figures[name] = preset_costs(name, args.snr_db)
        f = figures[name]
        print(f"{name} (full size, {f['capture_bytes'] / 1e6:.0f} MB): warm file to distance {f['warm_s']:.2f} s = "
              f"{f['warm_over_rfft']:.2f} x one rfft ({f['rfft_s'] * 1e3:.0f} ms; stages: "
              + ", ".join(f"{k} {v:.2f} s" for k, v in f["stages_s"].items()) + ")")
        print(f"  fresh process: import, read, calibrate {f['fresh_s']:.2f} s = {f['fresh_over_rfft']:.2f} x its rfft "
              f"({f['fresh_rfft_s'] * 1e3:.0f} ms; import {f['import_s']:.2f} s, jax imported: {f['jax_imported']}), "
              f"peak memory {f['fresh_peak_bytes'] / 1e6:.0f} MB = {f['fresh_peak_over_capture']:.2f} x the capture")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1) + "\n")
    return 0


FRESH = """
import json, resource, sys, time
start = time.perf_counter()
import numpy as np
import calib
imported = time.perf_counter() - start
capture = calib.load_capture(sys.argv[1])
result = calib.calibrate(capture)
elapsed = time.perf_counter() - start
# the peak of this process image: /proc's VmHWM starts afresh at exec, where ru_maxrss keeps the high-water
# mark of the (large) benchmark process this one was forked from
status = open("/proc/self/status").read()
peak = next((int(line.split()[1]) * 1024 for line in status.splitlines() if line.startswith("VmHWM:")),
            resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
fft = []
for _ in range(3):
    t = time.perf_counter()
    np.fft.rfft(capture.reference)
    fft.append(time.perf_counter() - t)
print(json.dumps({"fresh_s": elapsed, "import_s": imported, "fresh_rfft_s": min(fft), "fresh_peak_bytes": peak,
                  "capture_bytes": capture.nbytes, "jax_imported": "jax" in sys.modules, "success": result.success}))
"""


def preset_costs(name: str, snr_db: float) -> dict:
    """File to distance on a full-size preset: warm here, and in a fresh process (its time from before
    ``import calib`` and its peak memory, read in that process)."""
    import subprocess

    from calib.sim.scene import Noise

    scene = calib.preset(name).replace(noise=Noise(measurement_snr_db=snr_db))
    with tempfile.TemporaryDirectory() as tmp:
        path = str(calib.save_capture(calib.simulate(scene, rng=0), Path(tmp) / f"{name}.npz"))
        proc = subprocess.run([sys.executable, "-c", FRESH, path], capture_output=True, text=True, check=True)
        fresh = json.loads(proc.stdout)
        capture = calib.load_capture(path)
        calib.calibrate(capture)
        fft = min(_timed(lambda: np.fft.rfft(capture.reference)) for _ in range(5))
        warm, result = min((_timed_result(lambda: calib.calibrate(calib.load_capture(path))) for _ in range(2)),
                           key=lambda pair: pair[0])
    return {**fresh, "rfft_s": fft, "warm_s": warm, "warm_over_rfft": warm / fft,
            "fresh_over_rfft": fresh["fresh_s"] / fresh["fresh_rfft_s"],
            "fresh_peak_over_capture": fresh["fresh_peak_bytes"] / fresh["capture_bytes"],
            "stages_s": dict(result.timings_s), "warm_success": result.success}


def _timed_result(fn):
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


if __name__ == "__main__":
    sys.exit(main())
