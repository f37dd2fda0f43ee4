"""The one resampling core: closed-form warps, a slow reference, JAX, and properties."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, strategies as st

from calib import InputError, resample
from calib.dsp.resample import box_means, crossings, cubic_response, image_levels, interpolate
from conftest import catmull_rom_response

import reference_impl as ref


def quadratic_clock(n, a, b):
    """phase(t) = a*t + b*t**2 on samples t = 0..n-1, and its exact inverse."""
    t = np.arange(n, dtype=float)
    return a * t + b * t**2, lambda level: (-a + np.sqrt(a * a + 4 * b * level)) / (2 * b)


def test_analytic_warped_tone():
    """A tone read at the crossings of a quadratic warp: positions and values in closed form."""
    n, a, b, f0 = 20000, 0.7, 2e-5, 0.013
    phase, inverse = quadratic_clock(n, a, b)
    signal = np.cos(2 * np.pi * f0 * np.arange(n))
    out = resample(signal, phase, np.pi)
    m = np.arange(out.values.size)
    exact = inverse(np.pi * m)
    # linear interpolation of b*t**2 errs by at most b*h**2/4 (h = 1): a position error of b/(4a)
    assert np.max(np.abs(out.positions - exact)) < b / (4 * a) * 1.01
    # Catmull-Rom is third-order: a tone of w rad/sample is read to ~0.2 w**3
    omega = 2 * np.pi * f0
    assert np.max(np.abs(out.values - np.cos(omega * exact))) < 0.25 * omega**3
    assert out.values.size == int(np.floor(phase[-1] / np.pi)) + 1


def test_modulated_clock_makes_a_chirp_a_tone():
    """The paper's idea in miniature: reading exp(i*c*n*(1-k*n)) on the clock n*(1-k*n) gives a pure tone."""
    n, k, c = 50000, 3e-6, 0.1
    t = np.arange(n, dtype=float)
    chirp = np.exp(1j * c * t * (1 - k * t))
    out = resample(chirp, t * (1 - k * t), 0.5)
    expected = np.exp(1j * c * 0.5 * np.arange(out.values.size))
    inner = slice(2, -2)  # Catmull-Rom's outer taps are clamped at the record's ends
    assert np.max(np.abs(out.values[inner] - expected[inner])) < 0.25 * c**3


def test_against_slow_reference(rng):
    n = 400
    phase = np.cumsum(rng.uniform(0.2, 1.5, n))
    signal = rng.standard_normal(n)
    out = resample(signal, phase, 0.9)
    slow_positions = ref.crossing_positions(phase, 0.9, out.values.size)
    np.testing.assert_allclose(out.positions, slow_positions, atol=1e-9)
    slow_values = [ref.catmull_rom(signal, p) for p in slow_positions]
    np.testing.assert_allclose(out.values, slow_values, atol=1e-9)


def test_phase_on_a_coarser_grid(rng):
    """Stage 1 reads a raw signal with a phase known on a coarse grid (phase_spacing)."""
    n, spacing = 40000, 25.0
    t = np.arange(n, dtype=float)
    signal = np.sin(2 * np.pi * 0.004 * t)
    coarse = np.arange(0, n, spacing)
    phase = 0.3 * coarse + 1e-6 * coarse**2
    out = resample(signal, phase, np.pi, phase_spacing=spacing)
    fine = 0.3 * t + 1e-6 * t**2
    expected = np.interp(np.pi * np.arange(out.values.size) + phase[0], fine, t)
    np.testing.assert_allclose(out.positions, expected, atol=0.05)


def test_box_sampler_means_and_sinc_response():
    n = 100000
    t = np.arange(n, dtype=float)
    phase = 0.4 * t
    line = 3.0 + 0.01 * t
    out = resample(line, phase, np.pi, kind="box")
    interior = slice(1, -1)  # the two end boxes are cut by the record
    np.testing.assert_allclose(out.values[interior], 3.0 + 0.01 * out.positions[interior], rtol=0, atol=1e-8)
    # a tone at f cycles per output sample comes out scaled by sinc(f), in phase; reading the
    # raw samples as their Catmull-Rom interpolant adds that kernel's response at f_raw cycles per raw sample
    step_samples = np.pi / 0.4
    f_out = 0.17
    f_raw = f_out / step_samples
    tone = np.cos(2 * np.pi * f_raw * t)
    out = resample(tone, phase, np.pi, kind="box")
    m = np.arange(out.values.size)
    expected = np.sinc(f_out) * catmull_rom_response(f_raw) * np.cos(2 * np.pi * f_out * m)
    assert np.max(np.abs(out.values[5:-5] - expected[5:-5])) < 2e-5
    linear = np.sinc(f_out) * np.sinc(f_raw) ** 2 * np.cos(2 * np.pi * f_out * m)   # the linear interpolant's
    assert np.max(np.abs(out.values[5:-5] - linear[5:-5])) > 1e-3


def test_box_sampler_reads_the_cubic_interpolant():
    """The box mean equals the Catmull-Rom interpolant's mean over each step, integrated by quadrature (the slow
    obvious reference), on an irregular clock and a random signal."""
    rng = np.random.default_rng(3)
    signal = rng.standard_normal(300)
    phase = np.cumsum(rng.uniform(0.3, 1.7, 300))
    out = resample(signal, phase, 2.1, kind="box")
    edges = np.interp(phase[0] - 1.05 + 2.1 * np.arange(out.values.size + 1), phase, np.arange(300.0))
    for m in range(3, out.values.size - 3):
        grid = np.linspace(edges[m], edges[m + 1], 2001)
        mean = np.trapezoid(interpolate(signal, grid), grid) / (edges[m + 1] - edges[m])
        assert out.values[m] == pytest.approx(mean, abs=1e-6)


def test_cubic_response_in_closed_form_matches_the_kernel_quadrature():
    """sinc(f)**3 (3 sinc(f) - 2 cos(pi f)) is the Catmull-Rom kernel's transform (quadrature: the slow
    reference), with triple zeros at the whole frequencies."""
    f = np.array([0.0, 0.013, 0.2, 0.49, 0.8, 1.0 - 1e-3, 1.3, 2.0, 2.7, 3.9])
    assert np.allclose(cubic_response(f), [catmull_rom_response(x) for x in f], atol=1e-9)
    assert abs(cubic_response(1.0 + 1e-2)) < 1e-5 and cubic_response(0.0) == 1.0


@pytest.mark.parametrize("f_raw, per_point", [(0.05, 3.3), (0.2, 1.2), (0.1, 2.7), (0.03, 7.77)])
def test_image_levels_are_what_the_box_sampler_leaves(f_raw, per_point):
    """A tone resampled at a constant rate (``per_point`` raw samples per point): every image the cubic
    interpolant and the box leave lies at ``F + m L`` (folded) with the level image_levels predicts, measured
    on the resampled record's Hann spectrum (within 1 dB where no two images share a place; 0.1 dB but one)."""
    n = 1 << 18
    x = np.cos(2 * np.pi * f_raw * np.arange(n) + 0.3)
    out = resample(x, np.pi * np.arange(n) / per_point, np.pi, kind="box").values[10:-10]
    spectrum = np.abs(np.fft.rfft(out * np.hanning(out.size), 8 * out.size))
    spectrum /= spectrum.max()
    frequency = f_raw * per_point
    orders = np.array([-6, -5, -4, -3, -2, -1, 1, 2, 3, 4, 5, 6])
    places = np.abs((frequency + orders * per_point + 0.5) % 1.0 - 0.5)
    for order, place, level in zip(orders, places, image_levels(frequency, per_point, orders)):
        others = np.delete(places, list(orders).index(order))
        if abs(order) > 2 or np.min(np.abs(others - place)) < 0.01 or 20 * np.log10(level) < -160:
            continue                                       # images that add, or below the Hann floor
        b = int(round(place * 8 * out.size))
        found = spectrum[b - 8:b + 9].max()
        assert 20 * np.log10(found) == pytest.approx(20 * np.log10(level), abs=1.0), (order, place)


def test_box_sampler_is_an_anti_alias_filter(rng):
    """White noise keeps the variance of an ideal decimator: sigma^2 / (raw samples per output sample)."""
    n = 400000
    noise = rng.standard_normal(n)
    phase = np.pi / 16 * np.arange(n)  # 16 raw samples per output sample
    out = resample(noise, phase, np.pi, kind="box")
    assert abs(np.var(out.values) * 16 - 1) < 0.05
    point = resample(noise, phase, np.pi, kind="linear")
    assert abs(np.var(point.values) - 1) < 0.05


def test_falling_phase_same_as_rising(rng):
    n = 5000
    phase = np.cumsum(rng.uniform(0.5, 1.0, n))
    signal = rng.standard_normal(n)
    up = resample(signal, phase, 1.1)
    down = resample(signal, -phase, 1.1)
    np.testing.assert_allclose(up.values, down.values)


def test_integer_counts_do_not_overflow():
    counts = np.array([30000, -30000, 32767, -32768] * 100, dtype=np.int16)
    phase = np.arange(counts.size, dtype=float)
    out = resample(counts, phase, 0.5, kind="box")
    assert np.all(np.abs(out.values) <= 32768)
    np.testing.assert_allclose(interpolate(counts, np.array([0.5]), kind="linear"), [0.0])


def test_not_monotone_is_refused():
    phase = np.array([0.0, 1.0, 2.0, 1.5, 3.0, 4.0])
    with pytest.raises(InputError, match="not monotone"):
        resample(np.zeros(6), phase, 0.5)


def test_jax_matches_numpy_and_differentiates(rng):
    n = 3000
    t = np.arange(n, dtype=float)
    signal = np.exp(1j * 0.3 * t) * (1 + 0.1 * rng.standard_normal(n))
    count = 2000

    def sampled(k, xp):
        phase = 0.5 * xp.asarray(t) * (1 - k * xp.asarray(t))
        return resample(xp.asarray(signal), phase, 0.7, count=count, xp=xp).values

    k = 1e-5
    np.testing.assert_allclose(np.asarray(sampled(k, jnp)), sampled(k, np), atol=1e-12)
    grad = jax.grad(lambda k: jnp.sum(jnp.abs(sampled(k, jnp)[1000:1500]) ** 2))(k)
    h = 1e-11  # Catmull-Rom is C1: a larger step feels its curvature jumps
    fd = (np.sum(np.abs(sampled(k + h, np)[1000:1500]) ** 2) - np.sum(np.abs(sampled(k - h, np)[1000:1500]) ** 2)) / (2 * h)
    assert grad == pytest.approx(fd, rel=1e-5)


def test_crossings_clamp_outside_levels():
    rising = np.array([0.0, 1.0, 2.0])
    np.testing.assert_allclose(crossings(rising, -1.0, 0.75, 5), [0.0, 0.0, 0.5, 1.25, 2.0])
    np.testing.assert_allclose(np.asarray(crossings(jnp.asarray(rising), -1.0, 0.75, 5, xp=jnp)),
                               [0.0, 0.0, 0.5, 1.25, 2.0])


def test_crossing_kernels_agree(rng):
    """numpy's search and JAX's scatter/cumulative-max give the same crossings."""
    rising = np.cumsum(rng.uniform(0.01, 2.0, 5000))
    for start, step, count in [(rising[0], 0.37, 20000), (rising[0] - 3.0, 1.9, 5000), (rising[10], 0.05, 900)]:
        np.testing.assert_allclose(np.asarray(crossings(jnp.asarray(rising), start, step, count, xp=jnp)),
                                   crossings(rising, start, step, count), atol=1e-9)


def test_box_means_of_constant():
    edges = np.array([0.0, 1.3, 2.9, 7.1])
    np.testing.assert_allclose(box_means(np.full(10, 2.5), edges), [2.5, 2.5, 2.5])


@given(a=st.floats(0.2, 2.0), b=st.floats(0.0, 1e-4), f0=st.floats(0.001, 0.03))
def test_property_warp_and_back_returns_the_tone(a, b, f0):
    """Resampling a tone through a monotone warp and back again returns the tone."""
    n = 6000
    t = np.arange(n, dtype=float)
    warp = a * t + b * t**2
    tone = np.cos(2 * np.pi * f0 * t)
    there = resample(tone, warp, a)  # output sample m at warp = a*m
    # back: on the output grid the original time is a clock again; step 1 returns to t = 0, 1, 2, ...
    back = resample(there.values, there.positions, 1.0)
    size = back.values.size
    keep = slice(10, size - 10)
    assert np.max(np.abs(back.values[keep] - tone[:size][keep])) < 5e-3
