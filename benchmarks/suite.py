"""Speed against error: every strategy, noise levels and seeds, the Cramer-Rao bound, and a plain-SciPy peer.

    python benchmarks/suite.py [--seeds 20] [--peer-seeds 3] [--scenes paper-table1 paper-experiment small]
                               [--imperfection-seeds 8] [--out benchmarks/out] [--resume]

For each scene (full-size ``paper-table1`` and ``paper-experiment``, and a
small one), each noise level (noise-free; target 10 dB with the reference at
30 dB; target -10 dB with the reference at 10 dB, per-sample SNR
``A**2/(2 sigma**2)`` of the raw channels) and each seed, the capture is
simulated, prepared once per clock, and calibrated by every strategy (on
the default synthetic clock, and the sweeps on the paper's end-face clock
too); the peer (the paper's method in plain SciPy, ``peer_scipy.py``) runs
on the first ``--peer-seeds`` seeds. JAX strategies are compiled on the
first capture of each scene, outside the timings. Rows (per scene, noise, strategy): median elapsed time
(preparation included) and nfev, coefficient RMS error, distance bias and RMS
error, median FWHM ratio (compensated target / end face), mean stated
``distance_std_m`` against the observed scatter, and the Cramer-Rao bound of
the joint (end-face tone + chirped target) model with the RMS error over it.

Then the imperfection cases of ``tests/cases.py`` (captures of a real
instrument built with plain numpy, ``tests/realistic.py``), with default
settings, each clock and both criteria (the peak's amplitude and its FWHM): RMS error, mean stated std, one-sigma coverage,
how many were flagged, and how many successes broke the rule (outside 3
sigma + 50 nm).

Output: Markdown tables on stdout; ``suite.json`` (every row and every run)
and ``speed_error.png`` (elapsed time against distance RMS error, one marker
per strategy, one colour per noise level) in ``--out``. Run
``bench_pipeline.py`` for the whole-calibration speed, memory and
evaluations-per-second targets.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import calib
import estimators
from calib.calibration.single import calibrate_prepared
from calib.core.fileio import jsonable
from calib.core.physics import C_M_PER_S, default_bounds
from calib.sim.scene import Noise
from calib.pipeline.uncertainty import fisher_covariance

sys.path.insert(0, str(Path(__file__).parent))
from peer_scipy import peer_calibrate  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))
from cases import IMPERFECTIONS  # noqa: E402   the plain-numpy instrument (tests/realistic.py), not calib.sim.simulate
from realistic import build  # noqa: E402

IMPERFECTION_SETTINGS = (("auto", "amplitude"), ("synthetic", "amplitude"), ("end-face", "amplitude"),
                         ("auto", "fwhm"))
"""(clock, criterion) of each imperfection run, with the default method (the sweep; it searches two coefficients
when the data need them)."""

NOISE = {
    "noise-free": Noise(),
    "target 10 dB / ref 30 dB": Noise(measurement_snr_db=10.0, reference_snr_db=30.0),
    "target -10 dB / ref 10 dB": Noise(measurement_snr_db=-10.0, reference_snr_db=10.0),
}
STRATEGIES = [  # (label, method, options, clock)
    ("sweep(5)+nlopt", "sweep", {"points": 5}, "synthetic"),
    ("sweep(dense)+nlopt", "sweep", {}, "synthetic"),
    ("brent", "brent", {}, "synthetic"),
    ("nlopt LN_SBPLX", "nlopt", {"algorithm": "LN_SBPLX"}, "synthetic"),
    ("nlopt LN_COBYLA", "nlopt", {"algorithm": "LN_COBYLA"}, "synthetic"),
    ("nlopt LN_NELDERMEAD", "nlopt", {"algorithm": "LN_NELDERMEAD"}, "synthetic"),
    ("nlopt GN_DIRECT_L", "nlopt", {"algorithm": "GN_DIRECT_L"}, "synthetic"),
    ("optimistix BFGS", "optimistix", {}, "synthetic"),
    ("emcee", "emcee", {}, "synthetic"),
    ("brent, FWHM criterion", "brent", {"criterion": "fwhm"}, "synthetic"),
    ("sweep(5)+nlopt, end-face clock", "sweep", {"points": 5}, "end-face"),
    ("sweep(dense)+nlopt, end-face clock", "sweep", {}, "end-face"),
]
PEERS = [("peer: SciPy, 5 points", 5), ("peer: SciPy, dense", None)]   # dense: the dense sweep's grid size
JAX_METHODS = ("optimistix", "emcee")


def small_scene():
    """The Table-1 scene sampled at 1 MHz: the same reference-resampled record, 8x fewer raw samples."""
    return calib.preset("paper-table1").replace(name="small (table1 at 1 MHz)", fs_hz=1.0e6)


def scene_by_name(name: str):
    return small_scene() if name == "small" else calib.load_scene(name)


def cramer_rao(scene) -> float:
    """Distance bound (m) of the joint model: end-face tone and chirped target, all raw information kept.

    The raw per-sample SNR ``eta`` of ``N_raw`` samples is worth ``eta N_raw / N``
    per reference-resampled sample (an ideal decimator); the phase noise
    variance per sample is its inverse.
    """
    if scene.noise.measurement_snr_db is None:
        return 0.0
    target, fiber = scene.targets[0], scene.end_face
    eta_t = 10 ** (scene.noise.measurement_snr_db / 10) * scene.n_samples / scene.resampled_length
    eta_f = eta_t * (fiber.amplitude / target.amplitude) ** 2
    per_cycle = C_M_PER_S * scene.reference.tau_ref_s
    cov = fisher_covariance(size=scene.resampled_length, order=1, kappa=target.range_m / fiber.range_m,
                            carrier=target.range_m / per_cycle, range_per_cycle_m=per_cycle,
                            phase_var_fiber=1 / eta_f, phase_var_target=1 / eta_t, clock="synthetic")
    return float(math.sqrt(cov[-1, -1]))


def run(scenes, seeds: int, peer_seeds: int, log, checkpoint: Path | None = None) -> list[dict]:
    """Every run, as rows; with ``checkpoint``, each finished capture's rows are appended there (JSON lines)
    and captures already in it are not run again, so an interrupted suite resumes where it stopped."""
    done = {}
    if checkpoint is not None and checkpoint.exists():
        for line in checkpoint.read_text().splitlines():
            try:
                group = json.loads(line)
            except json.JSONDecodeError:   # a line cut off by the interruption
                continue
            done[(group["scene"], group["noise"], group["seed"])] = [   # JSON wrote non-finite floats as null
                {key: math.nan if value is None else value for key, value in r.items()} for r in group["runs"]]
    runs, warm = [], set()
    for scene_name in scenes:
        base = scene_by_name(scene_name)
        (lo, hi), = default_bounds(base.reference.tau_ref_s)
        for noise_name, noise in NOISE.items():
            scene = base.replace(noise=noise)
            truth = scene.truth()
            count = 1 if noise_name == "noise-free" else seeds
            for seed in range(count):
                if (scene_name, noise_name, seed) in done:
                    runs.extend(done[(scene_name, noise_name, seed)])
                    continue
                first = len(runs)
                t0 = time.perf_counter()
                capture = calib.simulate(scene, rng=10_000 + seed)
                simulate_s = time.perf_counter() - t0
                prepared = {}
                for label, method, options, clock in STRATEGIES:
                    if clock not in prepared:
                        t0 = time.perf_counter()
                        prepared[clock] = (calib.prepare(capture, clock=clock), time.perf_counter() - t0)
                    p, prepare_s = prepared[clock]
                    if method in JAX_METHODS and (scene_name, clock, method) not in warm:
                        # compile outside the timings
                        calibrate_prepared(p, method, **({"steps": 20} if method == "emcee" else {}))
                        warm.add((scene_name, clock, method))
                    t0 = time.perf_counter()
                    r = calibrate_prepared(p, method, **options)
                    search_s = time.perf_counter() - t0
                    runs.append(_row(scene_name, noise_name, seed, label, truth, prepare_s + search_s, search_s,
                                     r.nfev, r.coefficient, r.distance_m, r.fwhm_m / r.reference_fwhm_m,
                                     r.distance_std_m, r.coefficient_std, r.status.name.lower(), r.njev))
                if seed < peer_seeds:
                    # the peer's dense grid: as many points as the dense sweep it is compared with
                    dense = estimators.get("sweep").grid_size(prepared["end-face"][0].objective(), lo, hi)
                    for label, points in PEERS:
                        grid = np.linspace(lo, hi, points or dense)
                        r = peer_calibrate(capture, grid)
                        runs.append(_row(scene_name, noise_name, seed, label, truth, r["elapsed_s"],
                                         r["elapsed_s"] - r["prepare_s"], r["nfev"], r["coefficient"],
                                         r["distance_m"], r["fwhm_m"] / r["reference_fwhm_m"], math.nan, math.nan,
                                         "grid"))
                if checkpoint is not None:
                    with checkpoint.open("a") as f:
                        f.write(json.dumps(jsonable({"scene": scene_name, "noise": noise_name, "seed": seed,
                                                     "runs": runs[first:]})) + "\n")
                log(f"{scene_name} | {noise_name} | seed {seed}: simulated in {simulate_s:.1f} s, "
                    f"{len(runs)} runs so far")
                del capture, prepared
    return runs


def _row(scene, noise, seed, label, truth, elapsed, search, nfev, k, d, fwhm_ratio, d_std, k_std, status, njev=0):
    return {"scene": scene, "noise": noise, "seed": seed, "strategy": label, "elapsed_s": elapsed, "search_s": search,
            "nfev": int(nfev), "njev": int(njev), "coefficient_error_rel": k / truth["coefficient"] - 1,
            "distance_error_m": d - truth["target_air_ranges_m"][0], "fwhm_ratio": fwhm_ratio,
            "distance_std_m": d_std, "coefficient_std_rel": k_std / abs(truth["coefficient"]), "status": status}


def summarise(runs: list[dict]) -> list[dict]:
    rows = []
    keys = sorted({(r["scene"], r["noise"], r["strategy"]) for r in runs},
                  key=lambda k: (k[0], list(NOISE).index(k[1]), _order(k[2])))
    bounds = {}
    for scene, noise, strategy in keys:
        group = [r for r in runs if (r["scene"], r["noise"], r["strategy"]) == (scene, noise, strategy)]
        if (scene, noise) not in bounds:
            bounds[(scene, noise)] = cramer_rao(scene_by_name(scene).replace(noise=NOISE[noise]))
        bound = bounds[(scene, noise)]
        errors = np.array([r["distance_error_m"] for r in group])
        rms = float(np.sqrt(np.mean(errors**2)))
        stated = [r["distance_std_m"] for r in group if np.isfinite(r["distance_std_m"])]
        rows.append({
            "scene": scene, "noise": noise, "strategy": strategy, "runs": len(group),
            "median_elapsed_s": statistics.median(r["elapsed_s"] for r in group),
            "median_search_s": statistics.median(r["search_s"] for r in group),
            "median_nfev": statistics.median(r["nfev"] for r in group),
            "coefficient_rms_rel": float(np.sqrt(np.mean([r["coefficient_error_rel"] ** 2 for r in group]))),
            "distance_bias_m": float(np.mean(errors)), "distance_rms_m": rms,
            "distance_scatter_m": float(np.std(errors)) if len(group) > 1 else math.nan,
            "stated_distance_std_m": float(np.mean(stated)) if stated else math.nan,
            "median_fwhm_ratio": statistics.median(r["fwhm_ratio"] for r in group),
            "bound_m": bound, "rms_over_bound": rms / bound if bound > 0 else math.nan,
            "success_rate": float(np.mean([calib.Status[r["status"].upper()].success for r in group])),
        })
    return rows


def run_imperfections(seeds: int, log) -> list[dict]:
    """Every imperfection case of tests/cases.py (captures built with plain numpy, not by calib), default
    settings with each clock (``auto`` chooses) and, with ``auto``, the FWHM criterion: one row per capture and
    setting."""
    runs = []
    for case in IMPERFECTIONS:
        truth = case.instrument.distance_m
        noisy = case.instrument.target_snr_db is not None or case.instrument.linewidth_hz > 0
        for seed in range(seeds if noisy else 1):
            capture = build(case.instrument, rng=20_000 + seed)
            for clock, criterion in IMPERFECTION_SETTINGS:
                t0 = time.perf_counter()
                try:
                    r = calib.calibrate(capture, clock=clock, criterion=criterion)
                except calib.InputError as e:
                    runs.append({"case": case.name, "clock": clock, "criterion": criterion, "seed": seed,
                                 "status": "input_error", "error": str(e), "success": False})
                    continue
                runs.append({"case": case.name, "clock": clock, "criterion": criterion, "seed": seed,
                             "elapsed_s": time.perf_counter() - t0,
                             "chosen_clock": r.clock, "order": r.order, "status": r.status.name.lower(),
                             "success": r.success, "distance_error_m": r.distance_m - truth,
                             "distance_std_m": r.distance_std_m})
        log(f"imperfections | {case.name}: {len(runs)} runs so far")
    return runs


def summarise_imperfections(runs: list[dict]) -> list[dict]:
    """Per case and clock, over the successful runs: RMS error, mean stated std, one-sigma coverage, and how
    many were flagged (not success) or broke the rule (a success outside 3 sigma + 50 nm)."""
    rows = []
    for case in dict.fromkeys(r["case"] for r in runs):
        for clock, criterion in IMPERFECTION_SETTINGS:
            group = [r for r in runs if (r["case"], r["clock"], r["criterion"]) == (case, clock, criterion)]
            good = [r for r in group if r["success"]]
            errors = np.array([r["distance_error_m"] for r in good])
            stds = np.array([r["distance_std_m"] for r in good])
            rows.append({
                "case": case, "clock": clock, "criterion": criterion, "runs": len(group), "successes": len(good),
                "median_elapsed_s": statistics.median(r["elapsed_s"] for r in good) if good else math.nan,
                "chosen": ",".join(sorted({r.get("chosen_clock", "-") for r in good})) or "-",
                "orders": ",".join(sorted({str(r["order"]) for r in good})) or "-",
                "distance_rms_m": float(np.sqrt(np.mean(errors**2))) if good else math.nan,
                "stated_distance_std_m": float(np.mean(stds)) if good else math.nan,
                "coverage": float(np.mean(np.abs(errors) < stds)) if good else math.nan,
                "rule_broken": int(np.sum(np.abs(errors) > 3 * stds + 50e-9)) if good else 0,
            })
    return rows


def markdown_imperfections(rows: list[dict]) -> str:
    header = ("| case | clock | criterion | runs | success | clock chosen | order | median time (s) | d RMS (nm) "
              "| stated std (nm) | 1-sigma coverage | outside 3 sigma + 50 nm |")
    lines = [header, "|" + "---|" * (header.count("|") - 1)]
    for r in rows:
        nm = lambda v: "" if not np.isfinite(v) else f"{v * 1e9:.1f}"
        cov = "" if not np.isfinite(r["coverage"]) else f"{r['coverage']:.2f}"
        t = "" if not np.isfinite(r["median_elapsed_s"]) else f"{r['median_elapsed_s']:.2f}"
        lines.append(f"| {r['case']} | {r['clock']} | {r['criterion']} | {r['runs']} | {r['successes']} "
                     f"| {r['chosen']} | {r['orders']} | {t} | {nm(r['distance_rms_m'])} | {nm(r['stated_distance_std_m'])} | {cov} | {r['rule_broken']} |")
    return "\n".join(lines)


def _order(strategy: str) -> int:
    labels = [s[0] for s in STRATEGIES] + [p[0] for p in PEERS]
    return labels.index(strategy) if strategy in labels else len(labels)


def markdown(rows: list[dict]) -> str:
    header = ("| scene | noise | strategy | runs | median time (s) | nfev | k RMS err | d bias (nm) | d RMS (nm) "
              "| stated std (nm) | scatter (nm) | FWHM ratio | bound (nm) | RMS/bound | success |")
    lines = [header, "|" + "---|" * (header.count("|") - 1)]

    def nm(value):
        return "" if not np.isfinite(value) else f"{value * 1e9:.1f}"

    def ratio(value):
        return "" if not np.isfinite(value) else f"{value:.2f}"

    for r in rows:
        lines.append(
            f"| {r['scene']} | {r['noise']} | {r['strategy']} | {r['runs']} | {r['median_elapsed_s']:.3f} "
            f"| {r['median_nfev']:.0f} | {r['coefficient_rms_rel']:.2e} | {nm(r['distance_bias_m'])} "
            f"| {nm(r['distance_rms_m'])} | {nm(r['stated_distance_std_m'])} | {nm(r['distance_scatter_m'])} "
            f"| {r['median_fwhm_ratio']:.4f} | {nm(r['bound_m'])} | {ratio(r['rms_over_bound'])} "
            f"| {r['success_rate']:.0%} |")
    return "\n".join(lines)


def speedups(rows: list[dict]) -> list[str]:
    lines = []
    for scene in sorted({r["scene"] for r in rows}):
        for noise in NOISE:
            group = {r["strategy"]: r for r in rows if r["scene"] == scene and r["noise"] == noise}
            ours, peer = group.get("sweep(dense)+nlopt, end-face clock"), group.get("peer: SciPy, dense")
            ours5, peer5 = group.get("sweep(5)+nlopt, end-face clock"), group.get("peer: SciPy, 5 points")
            if ours and peer:
                lines.append(f"{scene} | {noise}: the paper's method (end-face clock), dense sweep "
                             f"{peer['median_elapsed_s'] / ours['median_elapsed_s']:.1f}x faster than the SciPy peer's"
                             + (f", 5-point sweep {peer5['median_elapsed_s'] / ours5['median_elapsed_s']:.1f}x"
                                if ours5 and peer5 else "")
                             + f"; distance RMS {ours['distance_rms_m'] * 1e9:.1f} nm against the peer's "
                               f"{peer['distance_rms_m'] * 1e9:.1f} nm")
    return lines


def plot(rows: list[dict], path: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed (pip install '.[plot]'): no plot", file=sys.stderr)
        return False
    scenes = sorted({r["scene"] for r in rows})
    fig, axes = plt.subplots(1, len(scenes), figsize=(max(6.5 * len(scenes), 9.0), 7.0), squeeze=False)
    markers = "osD^v<>p*hXP"
    strategies = sorted({r["strategy"] for r in rows}, key=_order)
    colours = {noise: c for noise, c in zip(NOISE, ("tab:green", "tab:blue", "tab:red"))}
    for ax, scene in zip(axes[0], scenes):
        for r in (r for r in rows if r["scene"] == scene):
            ax.scatter(r["median_elapsed_s"], max(r["distance_rms_m"], 1e-12) * 1e9, color=colours[r["noise"]],
                       marker=markers[strategies.index(r["strategy"]) % len(markers)], s=45)
        for noise, colour in colours.items():
            bound = next((r["bound_m"] for r in rows if r["scene"] == scene and r["noise"] == noise), 0.0)
            if bound > 0:
                ax.axhline(bound * 1e9, color=colour, lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("median elapsed time per calibration (s)")
        ax.set_ylabel("distance RMS error (nm)")
        ax.set_title(f"{scene}: speed against distance error\n(dashed: Cramer-Rao bound of the joint model)")
    handles = [plt.Line2D([], [], color="k", marker=markers[i % len(markers)], ls="", label=s)
               for i, s in enumerate(strategies)]
    handles += [plt.Line2D([], [], color=c, marker="o", ls="", label=n) for n, c in colours.items()]
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8)
    fig.tight_layout(rect=(0, 0.2, 1, 1))        # room for the legend's rows under the axes
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--peer-seeds", type=int, default=3)
    parser.add_argument("--scenes", nargs="+", default=["paper-table1", "paper-experiment", "small"])
    parser.add_argument("--imperfection-seeds", type=int, default=8,
                        help="seeds per noisy imperfection case (tests/cases.py; 0: skip them)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "out")
    parser.add_argument("--resume", action="store_true",
                        help="keep the captures already run in OUT/runs.jsonl (same code, same settings) "
                             "and run only the rest")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    log = lambda message: print(message, file=sys.stderr, flush=True)
    start = time.perf_counter()
    checkpoint = args.out / "runs.jsonl"
    if not args.resume:
        checkpoint.unlink(missing_ok=True)
    runs = run(args.scenes, args.seeds, args.peer_seeds, log, checkpoint)
    rows = summarise(runs)
    imperfect = run_imperfections(args.imperfection_seeds, log) if args.imperfection_seeds > 0 else []
    imperfect_rows = summarise_imperfections(imperfect)
    (args.out / "suite.json").write_text(json.dumps(jsonable({"rows": rows, "runs": runs,
                                                              "imperfection_rows": imperfect_rows,
                                                              "imperfection_runs": imperfect}), indent=1,
                                                    allow_nan=False))
    plotted = plot(rows, args.out / "speed_error.png")
    print(markdown(rows))
    print()
    for line in speedups(rows):
        print(line)
    if imperfect_rows:
        print("\nImperfections (tests/cases.py, captures built with plain numpy), default method, per clock and "
              "criterion:\n")
        print(markdown_imperfections(imperfect_rows))
    print(f"\n{len(runs) + len(imperfect)} runs in {time.perf_counter() - start:.0f} s; rows in {args.out / 'suite.json'}"
          + (f", plot in {args.out / 'speed_error.png'}" if plotted else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
