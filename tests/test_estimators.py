"""Every search strategy on the one objective: recovery, agreement, statuses, two coefficients."""

import math

import numpy as np
import pytest

import calib
import estimators
from calib import InputError, Status
from calib.calibration.single import calibrate_prepared
from calib.core.physics import C_M_PER_S, default_bounds
from calib.sim.scene import Noise, Reference

from conftest import small_table1

STRATEGIES = [
    ("sweep", {}),
    ("sweep", {"points": 5}),
    ("brent", {}),
    ("nlopt", {"algorithm": "LN_SBPLX"}),
    ("nlopt", {"algorithm": "LN_COBYLA"}),
    ("nlopt", {"algorithm": "LN_NELDERMEAD"}),
    ("nlopt", {"algorithm": "GN_DIRECT_L"}),
    ("optimistix", {"solver": "bfgs"}),
    ("optimistix", {"solver": "golden"}),   # regression: optimistix issue 236, bracket away from 0
    ("emcee", {"walkers": 16, "steps": 300}),
]


@pytest.mark.parametrize("method, options", STRATEGIES, ids=lambda v: v if isinstance(v, str) else str(v))
@pytest.mark.parametrize("direction", ["up", "down"])
def test_every_strategy_recovers_a_noise_free_scene(method, options, direction, small_prepared,
                                                    small_down_prepared, small_scene):
    """Bounds away from 0 on both sides: [0.3 k, 3 k] for an up-sweep, [-3 k, -0.3 k] for a down-sweep."""
    k0 = small_scene.coefficient
    prepared, bounds, truth = ((small_prepared, [(0.3 * k0, 3 * k0)], k0) if direction == "up"
                               else (small_down_prepared, [(-3 * k0, -0.3 * k0)], -k0))
    r = calibrate_prepared(prepared, method, bounds=bounds, **options)
    assert r.coefficient == pytest.approx(truth, rel=0.01, abs=0)
    assert abs(r.distance_m - 6.5) < 1e-6
    assert r.success or (method == "emcee" and r.status is Status.CHAIN_SHORT)
    assert np.isfinite(r.coefficient_std) and np.isfinite(r.distance_std_m)
    assert r.nfev > 0


def test_strategies_agree_within_their_uncertainties_on_a_noisy_capture(noisy_prepared, noisy_scene):
    k0 = noisy_scene.coefficient
    bounds = [(0.3 * k0, 3 * k0)]
    results = [calibrate_prepared(noisy_prepared, m, bounds=bounds, **o) for m, o in STRATEGIES]
    reference = results[0]
    for r in results:
        # the point estimators optimise one objective: they agree far inside their errors
        sigma_k = math.hypot(r.coefficient_std, reference.coefficient_std)
        sigma_d = math.hypot(r.distance_std_m, reference.distance_std_m)
        limit = 2.0 if r.method == "emcee" else 0.05    # emcee's estimate is the joint model's posterior
        assert abs(r.coefficient - reference.coefficient) < limit * sigma_k, r.method
        assert abs(r.distance_m - reference.distance_m) < limit * sigma_d, r.method
        # and the truth lies within a few of them
        assert abs(r.distance_m - 6.5) < 4 * r.distance_std_m, r.method
        assert abs(r.coefficient - k0) < 4 * r.coefficient_std, r.method


def test_emcee_summary_and_intervals(noisy_prepared, noisy_scene):
    r = calibrate_prepared(noisy_prepared, "emcee", bounds=[(0.3e-11, 6e-11)])
    assert r.status is Status.CONVERGED
    chain = r.chain
    assert chain["effective_samples"] > 1000 and chain["burn_in"] > 0 and chain["thin"] >= 1
    assert set(r.intervals) == {"coefficient", "distance_m"}
    lo68, hi68 = r.intervals["distance_m"]["68"]
    lo95, hi95 = r.intervals["distance_m"]["95"]
    assert lo95 < lo68 < r.distance_m < hi68 < hi95
    assert (hi68 - lo68) / 2 == pytest.approx(r.distance_std_m, rel=0.15)
    assert r.samples.shape[1] == 2


def test_emcee_samples_the_model_of_the_clock_it_reports():
    """A chirped end face (a delay fibre of another type): the end-face clock. emcee samples the target on
    that clock (no end-face frequency to marginalise) and adds the clock's own noise from its closed form:
    its std is the Fisher one of the end-face clock, and the truth lies within it; the synthetic clock's
    joint model would be off by micrometres here (test_realistic)."""
    from cases import IMPERFECTIONS
    from realistic import build

    case = next(c for c in IMPERFECTIONS if "another type" in c.name)
    prepared = calib.prepare(build(case.instrument.with_(target_snr_db=0.0), rng=3))
    assert prepared.problem.clock == "end-face" and prepared.posterior_model().fiber_frequency is None
    point = calibrate_prepared(prepared, "sweep", order=1)
    r = calibrate_prepared(prepared, "emcee", order=1, walkers=16, steps=600)
    assert r.clock == "end-face" and r.status is Status.CONVERGED
    assert r.covariance_names == ("coefficient", "distance_m") and r.samples.shape[1] == 2
    assert r.distance_std_m == pytest.approx(point.distance_std_m, rel=0.15)
    assert r.coefficient_std == pytest.approx(point.coefficient_std, rel=0.15, abs=0)
    assert abs(r.distance_m - case.instrument.distance_m) < 3 * r.distance_std_m
    lo, hi = r.intervals["distance_m"]["68"]
    assert (hi - lo) / 2 == pytest.approx(r.distance_std_m, rel=0.15)


def test_emcee_on_a_noise_free_capture_converges_at_the_processing_floor(small_capture):
    """Without noise the measured noise power is the processing's residue: credited as it is, the
    log-likelihood was ~1e15 and its float64 rounding the posterior's own scale (``chain_short``). The
    posterior credits no tone beyond the method's floor, as the Fisher covariance does: it converges, its
    autocorrelation a few steps, its distance std the Fisher one's within 15 %."""
    prepared = calib.prepare(small_capture)
    fisher = calibrate_prepared(prepared, order=1)
    posterior = calibrate_prepared(prepared, "emcee", order=1)
    assert posterior.status is Status.CONVERGED, posterior.message
    assert max(posterior.chain["autocorr_time"].values()) < 6
    assert posterior.distance_std_m == pytest.approx(fisher.distance_std_m, rel=0.15)


def test_emcee_is_seeded(noisy_prepared):
    """The same seed gives the same chain, another seed another (short chains: the seeding is what is tested)."""
    short = dict(bounds=[(0.3e-11, 6e-11)], walkers=16, steps=40)
    first, again = (calibrate_prepared(noisy_prepared, "emcee", **short) for _ in range(2))
    other = calibrate_prepared(noisy_prepared, "emcee", seed=1, **short)
    assert np.array_equal(first.samples, again.samples) and first.distance_m == again.distance_m
    assert not np.array_equal(first.samples, other.samples) and other.distance_m != first.distance_m


@pytest.mark.slow
def test_laplace_of_the_joint_likelihood_is_the_fisher_covariance(noisy_prepared, noisy_scene):
    """The curvature of log L at its optimum (synthetic model) equals the closed-form Fisher covariance."""
    import jax
    import jax.numpy as jnp

    from calib.pipeline.likelihood import joint_model
    from calib.pipeline.uncertainty import fisher_uncertainty

    prepared = calib.prepare(calib.simulate(noisy_scene, rng=3), clock="synthetic")
    r = calibrate_prepared(prepared, "brent", bounds=[(0.3e-11, 6e-11)])
    model = joint_model(prepared)
    theta = np.array([prepared.fiber.frequency, r.coefficient, r.distance_m])
    scale = np.array([1e-10, r.coefficient_std, r.distance_std_m])
    with calib.float64():
        jm = model.as_xp(jnp)
        f = lambda z: jm.log_likelihood(jnp.asarray(theta) + z * jnp.asarray(scale), xp=jnp)
        hessian = np.asarray(jax.hessian(f)(jnp.zeros(3)))
    covariance = np.linalg.inv(-hessian) * np.outer(scale, scale)
    fisher = fisher_uncertainty(prepared.noise_model(), r.distance_m, r.peak_amplitude).covariance
    assert math.sqrt(covariance[1, 1]) == pytest.approx(math.sqrt(fisher[0, 0]), rel=0.1)
    assert math.sqrt(covariance[2, 2]) == pytest.approx(math.sqrt(fisher[1, 1]), rel=0.1)


@pytest.mark.parametrize("order,clock,window", [(1, "end-face", None), (2, "end-face", None),
                                                 (1, "synthetic", "hann"), (2, "synthetic", "blackmanharris")])
def test_fisher_covariance_equals_the_explicit_least_squares_rows(order, clock, window):
    """The covariance from small Gram matrices equals the one from every least-squares row formed over the
    record (tests/reference_impl.py), to rounding; above max_points the subsampled record gives it to 1e-3."""
    from calib.dsp.spectrum import window as window_weights
    from calib.pipeline.uncertainty import fisher_covariance
    from reference_impl import fisher_covariance as explicit

    for size, rel in ((5000, 1e-9), (1 << 17, 1e-3)):
        weights = None if window is None else window_weights(window, size)
        args = dict(size=size, order=order, kappa=0.65, carrier=0.08, range_per_cycle_m=100.0,
                    phase_var_fiber=2e-3, phase_var_target=5e-3, clock=clock, weights=weights)
        fast, slow = fisher_covariance(**args), explicit(**args)
        assert fast.shape == slow.shape == (order + 1, order + 1)
        assert np.allclose(fast, slow, rtol=rel, atol=rel * np.sqrt(np.outer(np.diag(slow), np.diag(slow))).max())
        assert np.allclose(np.sqrt(np.diag(fast)), np.sqrt(np.diag(slow)), rtol=rel, atol=0)


@pytest.mark.slow
def test_uncertainties_are_honest_over_seeds(noisy_scene):
    """Over 120 noise seeds the truth lies inside the 68 % interval in 55-80 % of them (k and distance),
    for the Fisher estimate of both clocks, and over 30 for the emcee posterior.

    With 40 seeds an honest interval would fall outside 55-80 % by chance in about one metric of six
    (binomial scatter 0.074); 120 seeds put 55 % three standard deviations below 68 %."""
    k0 = noisy_scene.coefficient
    bounds = [(0.3 * k0, 3 * k0)]
    inside = {name: [] for name in ("end-face", "synthetic", "emcee")}
    for seed in range(120):
        synthetic = calib.prepare(calib.simulate(noisy_scene, rng=1000 + seed), clock="synthetic")
        for clock in ("end-face", "synthetic"):
            prepared = synthetic.with_clock(clock)
            r = calibrate_prepared(prepared, "brent", bounds=bounds, order=1)   # the Fisher estimate of one model
            inside[clock].append((abs(r.coefficient - k0) < r.coefficient_std,
                                  abs(r.distance_m - 6.5) < r.distance_std_m))
            if clock == "end-face" and seed < 30:
                e = calibrate_prepared(prepared, "emcee", bounds=bounds, walkers=16, steps=600, seed=seed, order=1)
                lo_k, hi_k = e.intervals["coefficient"]["68"]
                lo_d, hi_d = e.intervals["distance_m"]["68"]
                inside["emcee"].append((lo_k < k0 < hi_k, lo_d < 6.5 < hi_d))
    for name, hits in inside.items():
        rates = np.mean(np.array(hits), axis=0)
        print(name, "68 % coverage (k, distance):", rates)
        assert 0.55 <= rates[0] <= 0.80, (name, "coefficient", rates)
        assert 0.55 <= rates[1] <= 0.80, (name, "distance", rates)


@pytest.mark.slow
@pytest.mark.parametrize("snr_db, first_seed", [(0.0, 5000), (20.0, 7000)])
def test_default_settings_are_honest(snr_db, first_seed):
    """100 seeds, default settings (the order and the noise from the data) with each clock forced: the truth
    inside the stated one-sigma interval of the distance in 55-80 % of them, and the mean stated std within
    0.7-1.5 of the RMS error. The clock the data choose (no clock forced) is held to the same over 60 seeds a
    row by tests/test_order.py's grid, which this test no longer repeats (CI's time).

    The two orders' distances are averaged (calib.calibration.order.OrderTest.averaged): with Akaike's weights
    (calib.calibration.order.AVERAGE_PENALTY = 2) these seeds gave 0.82 at 0 dB; with Burnham and Anderson's
    eq. 4.9 as it stands (the second model's spread counted too) 0.80 and 0.81 (the end-face clock)."""
    scene = small_table1(noise=Noise(measurement_snr_db=snr_db))
    runs = {name: [] for name in ("synthetic", "end-face")}
    for seed in range(100):
        prepared = calib.prepare(calib.simulate(scene, rng=first_seed + seed))
        for name in runs:
            p = prepared.with_clock(name)
            r = calibrate_prepared(p)
            runs[name].append((r.distance_m - 6.5, r.distance_std_m, r.coefficient - scene.coefficient,
                               r.coefficient_std, r.order))
    measured = {}
    for name, rows in runs.items():
        rows = np.array(rows)
        coverage = float(np.mean(np.abs(rows[:, 0]) < rows[:, 1]))
        ratio = float(rows[:, 1].mean() / np.sqrt(np.mean(rows[:, 0] ** 2)))
        print(f"{snr_db:+.0f} dB {name}: distance coverage {coverage:.2f}, stated/RMS {ratio:.2f}, "
              f"k coverage {np.mean(np.abs(rows[:, 2]) < rows[:, 3]):.2f}, order 2 in {np.mean(rows[:, 4] == 2):.2f}")
        measured[name] = coverage, ratio
    for name, (coverage, ratio) in measured.items():
        assert 0.55 <= coverage <= 0.80, (snr_db, name, coverage)
        assert 0.7 <= ratio <= 1.5, (snr_db, name, ratio)


def test_statuses_not_surprises(small_prepared, small_scene, noisy_prepared):
    k0 = small_scene.coefficient
    edge = calibrate_prepared(small_prepared, "sweep", bounds=[(3e-11, 6e-11)], points=7)
    assert edge.status is Status.EDGE and not edge.success
    stuck = calibrate_prepared(small_prepared, "brent", bounds=[(3e-11, 6e-11)], widen=0)
    assert stuck.status is Status.EDGE
    widened = calibrate_prepared(small_prepared, "brent", bounds=[(3e-11, 6e-11)])
    assert widened.status is Status.CONVERGED and widened.coefficient == pytest.approx(k0, rel=0.01, abs=0)
    budget = calibrate_prepared(small_prepared, "nlopt", bounds=[(0.3 * k0, 3 * k0)], maxeval=5)
    assert budget.status is Status.MAX_EVALUATIONS
    brent_budget = calibrate_prepared(small_prepared, "brent", bounds=[(0.3 * k0, 3 * k0)], maxiter=3)
    assert brent_budget.status is Status.MAX_EVALUATIONS
    steps = calibrate_prepared(small_prepared, "optimistix", bounds=[(0.3 * k0, 3 * k0)], max_steps=1)
    assert steps.status is Status.MAX_EVALUATIONS
    roundoff = calibrate_prepared(noisy_prepared, "nlopt", bounds=[(0.3 * k0, 3 * k0)], algorithm="LN_COBYLA",
                                  xtol=0.0)
    assert roundoff.status is Status.ROUNDOFF and roundoff.success
    assert roundoff.coefficient == pytest.approx(calibrate_prepared(noisy_prepared, "brent").coefficient, rel=1e-4, abs=0)
    short = calibrate_prepared(noisy_prepared, "emcee", bounds=[(0.3 * k0, 3 * k0)], walkers=8, steps=30)
    assert short.status is Status.CHAIN_SHORT and not short.success


def test_flat_objective_of_a_short_sweep():
    """20 ms of sweep at 20 dB leave no measurable chirp: the coefficient is not determined. Noise-free, the
    same sweep does say something of it (the method's own floor, 50 dB per sample): right within that."""
    scene = small_table1(noise=Noise(measurement_snr_db=20.0))
    short = scene.replace(sweep=scene.sweep.__class__(nu0_hz=193.54e12, mu_hz_per_s=(6.3e11,), duration_s=0.02))
    r = calib.calibrate(calib.simulate(short, rng=1))
    assert r.status is Status.FLAT and not r.success
    clean = calib.calibrate(calib.simulate(short.replace(noise=Noise())))
    assert abs(clean.coefficient - scene.coefficient) < 3 * clean.coefficient_std
    assert clean.coefficient_std > 0.5 * abs(scene.coefficient)       # and it says how little that is


def test_the_best_point_is_never_lost(small_prepared):
    """A search's answer moves to a better point it saw, never to a worse or non-finite one."""
    from estimators.base import best_so_far

    found = calibrate_prepared(small_prepared, "brent")
    assert best_so_far(found, [1.0], found.fun + 1.0) is found
    assert best_so_far(found, [1.0], math.nan) is found
    better = best_so_far(found, [1.0], found.fun - 1.0)
    assert better.x[0] == 1.0 and better.fun == found.fun - 1.0 and better.status is found.status
    lost = found.replace(fun=math.nan)
    assert best_so_far(lost, [1.0], -0.5).fun == -0.5


def test_sweep_labels():
    assert estimators.get("sweep").label == "sweep(dense)+auto"
    assert estimators.get("sweep", points=5, finish="none").label == "sweep(5)"
    assert estimators.get("sweep", finish="nlopt").label == "sweep(dense)+nlopt"
    assert estimators.dense_sweep(2).label == "sweep(dense)+nlopt"


def test_nlopt_refusals(small_prepared):
    with pytest.raises(InputError, match="two or more"):
        calibrate_prepared(small_prepared, "nlopt", algorithm="LN_NEWUOA_BOUND")
    with pytest.raises(InputError, match="unknown nlopt algorithm"):
        calibrate_prepared(small_prepared, "nlopt", algorithm="LN_MAGIC")
    with pytest.raises(InputError, match="unknown optimistix solver"):
        calibrate_prepared(small_prepared, "optimistix", solver="adam")
    with pytest.raises(InputError, match="no option"):
        calibrate_prepared(small_prepared, "brent", walkers=3)


def test_optimistix_batches_captures_with_vmap(small_prepared, noisy_prepared, small_down_prepared):
    k0 = 2.2135e-11
    bounds = ((0.3 * k0, 3 * k0),)
    solver = estimators.Optimistix()
    objectives = [small_prepared.objective(), noisy_prepared.objective()]
    batch = solver.minimize_many(objectives, bounds)
    for objective, together in zip(objectives, batch):
        alone = solver.minimize(objective, bounds)
        assert together.x[0] == pytest.approx(alone.x[0], rel=1e-6)
        assert together.status is Status.CONVERGED


def test_default_bounds_come_from_physics():
    tau = 100 / C_M_PER_S
    (lo, hi), = default_bounds(tau)
    assert hi == pytest.approx(math.pi * 300e-27 * 2.0437e8 / (2 * tau)) and lo == -hi
    assert hi > 10 * 2.2135e-11                 # ten times the paper's coefficient is inside
    (_, _), (lo2, hi2) = default_bounds(tau, order=2)
    assert hi2 > 2e-17


@pytest.mark.slow
def test_two_coefficients_for_third_order_dispersion():
    scene = small_table1()
    scene = scene.replace(reference=Reference(tau_ref_s=scene.reference.tau_ref_s, beta3_s3_per_m=5e-39))
    assert abs(math.pi * 0.13 * scene.coefficient2 * scene.resampled_length**3) > 3  # rad: it matters
    capture = calib.simulate(scene)
    r = calib.calibrate(capture)                       # the data ask for order 2
    assert r.order == 2 and r.success
    assert r.order_test["chosen"] == 2 and r.order_test["statistic"] > r.order_test["threshold"]
    assert r.coefficient == pytest.approx(scene.coefficient, rel=0.01, abs=0)
    assert r.coefficient2 == pytest.approx(scene.coefficient2, rel=0.05, abs=0)
    assert abs(r.distance_m - 6.5) < 1e-6
    assert r.fwhm_m == pytest.approx(r.reference_fwhm_m, rel=0.02)
    assert np.isfinite(r.coefficient2_std)
    first = calib.calibrate(capture, order=1)
    assert first.fwhm_m > 1.02 * r.fwhm_m or abs(first.distance_m - 6.5) > 1e-6
    bobyqa = calib.calibrate(capture, method="nlopt")   # LN_BOBYQA for two coefficients
    assert bobyqa.method == "nlopt:LN_BOBYQA"
    assert bobyqa.coefficient2 == pytest.approx(scene.coefficient2, rel=0.05, abs=0)
    with pytest.raises(InputError, match="one coefficient"):
        calib.calibrate(capture, method="brent", order=2)       # forced: a request it cannot meet
    assert calib.calibrate(capture, method="brent").status is Status.ORDER   # from the data: a status


def test_the_fwhm_criterion():
    """The paper's second criterion: the coefficient that narrows the compensated peak most. Its FWHM is smooth
    (parabolic near the optimum, no false minima: 5 refinements of the half-maximum points), every
    derivative-free strategy finds the same optimum, and its uncertainty comes from noise replicates: near
    the amplitude criterion's Fisher std (the two criteria are nearly equally efficient here) and with the
    truth inside 3 sigma."""
    from cases import IMPERFECTIONS
    from realistic import build

    case = next(c for c in IMPERFECTIONS if c.name == "clean, 20 dB")
    prepared = calib.prepare(build(case.instrument, rng=0))
    amplitude = calibrate_prepared(prepared, "brent", order=1)
    objective = prepared.objective(1, "fwhm")
    ks = amplitude.coefficient + np.linspace(-7, 7, 29) * amplitude.coefficient_std
    widths = np.array([objective.evaluate(k).fwhm_m for k in ks])
    fit = np.polyfit(ks - ks.mean(), widths, 2)
    residual = widths - np.polyval(fit, ks - ks.mean())
    assert fit[0] > 0 and np.std(residual) < 0.02 * np.ptp(widths)
    results = [calibrate_prepared(prepared, m, order=1, criterion="fwhm", replicates=12) for m in ("brent", "sweep")]
    for r in results:
        assert r.success and r.criterion == "fwhm" and "12 noise replicates" in r.message
        assert abs(r.distance_m - case.instrument.distance_m) < 3 * r.distance_std_m
        assert 0.6 < r.distance_std_m / amplitude.distance_std_m < 1.7
        assert r.nfev > 12 * 5      # the replicates' searches are counted
    assert results[0].coefficient == pytest.approx(results[1].coefficient, abs=0.2 * results[0].coefficient_std)
    for method in ("optimistix", "emcee"):
        with pytest.raises(InputError, match="--criterion fwhm needs a derivative-free"):
            calibrate_prepared(prepared, method, criterion="fwhm")
    with pytest.raises(InputError, match="criterion"):
        calibrate_prepared(prepared, "brent", criterion="width")


def test_raw_noise_sigma_reads_the_band_above_the_beats():
    """White noise of a known sigma under a strong slow chirp: the band above the chirp gives sigma back
    (closed form: one-sided density 2 sigma**2); a channel whose beats fill the band gives NaN."""
    from calib.pipeline.uncertainty import raw_noise_sigma

    rng = np.random.default_rng(0)
    n = np.arange(1 << 20)
    beat = 5.0 * np.cos(2 * np.pi * (0.02 * n + 0.1 * n**2 / (2 * n.size)))     # 0.02 .. 0.12 cycles/sample
    assert raw_noise_sigma(beat + 0.3 * rng.standard_normal(n.size), above=0.15) == pytest.approx(0.3, rel=0.02)
    assert math.isnan(raw_noise_sigma(beat, above=0.486))      # under 32 bins left below 0.49


@pytest.mark.slow
def test_the_fwhm_criterion_is_honest_over_seeds():
    """30 seeds at 20 dB (captures built with plain numpy): the FWHM criterion's stated distance std (replicates
    plus its departure from the amplitude criterion) covers the truth in 50-90 % of them and is 0.7-1.5 of the
    RMS error. Measured over 40: coverage 0.75, stated/RMS 0.96; with white noise added after resampling and
    without the departure term it was 0.45 and 0.75."""
    from cases import IMPERFECTIONS
    from realistic import build

    base = next(c for c in IMPERFECTIONS if c.name == "clean, 20 dB").instrument
    errors, stds = [], []
    for seed in range(30):
        prepared = calib.prepare(build(base, rng=3000 + seed))
        r = calibrate_prepared(prepared, "brent", order=1, criterion="fwhm")
        errors.append(r.distance_m - base.distance_m)
        stds.append(r.distance_std_m)
    errors, stds = np.array(errors), np.array(stds)
    coverage, ratio = np.mean(np.abs(errors) < stds), stds.mean() / np.sqrt(np.mean(errors**2))
    print(f"FWHM criterion at 20 dB: coverage {coverage:.2f}, stated/RMS {ratio:.2f}")
    assert 0.5 <= coverage <= 0.9 and 0.7 <= ratio <= 1.5
