"""Speed and memory of a full paper-table1 calibration, against one FFT of its reference channel.

    python benchmarks/bench_pipeline.py [--scene paper-table1] [--repeat 3] [--json out.json]

Times, in one process: ``numpy.fft.rfft`` of the reference channel, and the
whole calibration from the capture file to the distance (load, reference
resampling, spectrum, separation, search). The first run of each is cold
(FFT plans, fresh pages); the figures that count are the warm medians, as
ratios measured in the same run (the machine is shared and noisy). Peak
memory is traced (``tracemalloc``, which sees numpy's buffers) in a separate
pass, so that tracing does not slow the timed runs. After preprocessing: the
objective's evaluations per second (numpy, one at a time, with FWHM; JAX,
vmapped batches, amplitude), and an emcee posterior's effective samples and
time (JAX compiled by a first run). Inside the timed calibrations, what the
uncertainty's bookkeeping costs: the order's evidence
(:func:`calib.calibration.order.model_evidence`) and the budget (the systematic
part and its rows, :func:`calib.calibration.single.with_systematic`, and the
motion's record, :func:`calib.calibration.single.with_motion`), as shares of the
calibration, in the same runs.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

import calib


def timed(fn):
    start = time.perf_counter()
    value = fn()
    return time.perf_counter() - start, value


def jax_evaluations_per_s(prepared, k0, batch=256, seconds=2.0) -> float:
    """Objective evaluations per second through JAX, vmapped over batches of coefficients (compiled first)."""
    import jax.numpy as jnp

    from calib.pipeline.objective import batched_amplitude

    with calib.float64():
        problem = prepared.problem.as_xp(jnp)
        ks = jnp.linspace(0.5, 1.5, batch) * k0
        batched_amplitude(problem, ks).block_until_ready()
        start, done = time.perf_counter(), 0
        while time.perf_counter() - start < seconds:
            batched_amplitude(problem, ks).block_until_ready()
            done += batch
        return done / (time.perf_counter() - start)


class Timers:
    """Wraps module functions by name to add up the time spent in them (per label) while active."""

    def __init__(self, targets):
        self.targets, self.spent, self.saved = targets, {}, []

    def __enter__(self):
        for label, module, name in self.targets:
            original = getattr(module, name)
            self.saved.append((module, name, original))

            def wrapper(*args, _original=original, _label=label, **kwargs):
                start = time.perf_counter()
                try:
                    return _original(*args, **kwargs)
                finally:
                    self.spent[_label] = self.spent.get(_label, 0.0) + time.perf_counter() - start

            setattr(module, name, wrapper)
        return self

    def __exit__(self, *exc):
        for module, name, original in self.saved:
            setattr(module, name, original)

    def take(self) -> dict:
        spent, self.spent = self.spent, {}
        return spent


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="paper-table1")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--method", default="sweep")
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = parser.parse_args(argv)

    scene = calib.load_scene(args.scene)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "capture.npz"
        sim_s, capture = timed(lambda: calib.simulate(scene))
        calib.save_capture(capture, path)
        capture_bytes = capture.nbytes
        del capture

        def calibrate_file():
            return calib.calibrate(calib.load_capture(path), method=args.method)

        reference = calib.load_capture(path).reference
        from calib.calibration import order, single

        fft_times, cal_times, results, shares = [], [], [], []
        timers = Timers([("evidence", order, "model_evidence"), ("budget", single, "with_systematic"),
                         ("budget", single, "with_motion")])
        with timers:
            for _ in range(args.repeat + 1):           # the first of each is the cold run
                fft_times.append(timed(lambda: np.fft.rfft(reference))[0])
                timers.take()
                elapsed, result = timed(calibrate_file)
                spent = timers.take()
                cal_times.append(elapsed)
                results.append(result)
                shares.append({k: v / elapsed for k, v in spent.items()})
        del reference

        tracemalloc.start()
        calibrate_file()
        peak_bytes = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()

        prepared = calib.prepare(calib.load_capture(path))
        objective = prepared.objective()
        ks = np.linspace(0.5, 1.5, 200) * scene.coefficient
        eval_s, _ = timed(lambda: [objective.evaluate(k) for k in ks])
        jax_rate = jax_evaluations_per_s(prepared, scene.coefficient)
        emcee_first_s, _ = timed(lambda: calib.calibration.single.calibrate_prepared(prepared, "emcee"))
        emcee_s, posterior = timed(lambda: calib.calibration.single.calibrate_prepared(prepared, "emcee"))

    fft_warm = statistics.median(fft_times[1:])
    cal_warm = statistics.median(cal_times[1:])
    result = results[-1]
    truth = scene.truth()
    figures = {
        "scene": scene.name,
        "samples_per_channel": scene.n_samples,
        "simulate_s": sim_s,
        "rfft_reference_s": {"cold": fft_times[0], "warm_median": fft_warm},
        "calibration_s": {"cold": cal_times[0], "warm_median": cal_warm},
        "ratio_calibration_to_rfft": {"cold": cal_times[0] / fft_times[0], "warm": cal_warm / fft_warm},
        "stages_s": result.timings_s,
        "uncertainty_share_of_calibration": {k: statistics.median(sh.get(k, 0.0) for sh in shares[1:])
                                             for k in ("evidence", "budget")},
        "nfev": result.nfev,
        "objective_evals_per_s": {"numpy_loop_with_fwhm": ks.size / eval_s, "jax_vmap_amplitude": jax_rate,
                                  "inside_calibration": result.nfev / result.timings_s["search"]},
        "emcee": {"elapsed_s": emcee_s, "first_run_s": emcee_first_s,
                  "effective_samples": posterior.chain["effective_samples"], "status": posterior.status.name,
                  "distance_std_m": posterior.distance_std_m},
        "peak_traced_bytes": peak_bytes,
        "capture_bytes": capture_bytes,
        "peak_over_capture": peak_bytes / capture_bytes,
        "coefficient": result.coefficient,
        "coefficient_error_rel": result.coefficient / truth["coefficient"] - 1,
        "distance_error_m": result.distance_m - truth["target_air_ranges_m"][0],
        "fwhm_ratio": result.fwhm_m / result.reference_fwhm_m,
        "method": result.method,
    }
    print(f"scene {scene.name}: {scene.n_samples:,} samples a channel ({capture_bytes / 2**20:.0f} MiB)")
    print(f"one numpy.fft.rfft(reference): {fft_warm:.3f} s warm ({fft_times[0]:.3f} s cold)")
    print(f"calibration, file to distance: {cal_warm:.3f} s warm ({cal_times[0]:.3f} s cold)  [{result.method}]")
    print(f"ratio calibration / rfft:      {cal_warm / fft_warm:.2f} warm ({cal_times[0] / fft_times[0]:.2f} cold)")
    print("stages (last run):             " + ", ".join(f"{k} {v:.3f} s" for k, v in result.timings_s.items()))
    share = figures["uncertainty_share_of_calibration"]
    print(f"evidence and budget:           {100 * share['evidence']:.1f} % and {100 * share['budget']:.1f} % of the "
          f"calibration (warm medians, inside the timed runs)")
    print(f"objective evaluations:         {result.nfev} in the search, "
          f"{figures['objective_evals_per_s']['numpy_loop_with_fwhm']:.0f}/s (numpy, one at a time, with FWHM), "
          f"{jax_rate:.0f}/s (JAX, vmapped batches of 256, amplitude)")
    print(f"emcee posterior:               {posterior.chain['effective_samples']:.0f} effective samples in "
          f"{emcee_s:.2f} s after preprocessing ({emcee_first_s:.2f} s the first time, with compilation), "
          f"{posterior.status.name.lower()}")
    print(f"peak traced memory:            {peak_bytes / 2**20:.0f} MiB = {peak_bytes / capture_bytes:.2f} x capture")
    print(f"accuracy:                      k {figures['coefficient_error_rel']:+.2e} rel, "
          f"distance {figures['distance_error_m'] * 1e9:+.2f} nm, FWHM ratio {figures['fwhm_ratio']:.5f}")
    if args.json:
        from calib.core.fileio import dumps

        args.json.write_text(dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
