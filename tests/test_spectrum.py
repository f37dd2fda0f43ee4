"""Distance spectrum: exact local DTFT, true peaks, FWHM, band signals, peak detection, windows."""

import numpy as np
import pytest
import scipy.signal

from calib.dsp import bands, dtft as S, spectrum
from calib.pipeline.peaks import detect_peaks
from calib.core.physics import RECTANGULAR_FWHM_BINS

import reference_impl as ref


@pytest.mark.parametrize("complex_input", [False, True])
@pytest.mark.parametrize("size", [1, 257, 30011])
def test_local_spectrum_is_the_exact_dtft(rng, complex_input, size):
    x = rng.standard_normal(size) + (1j * rng.standard_normal(size) if complex_input else 0)
    weights = scipy.signal.get_window("hann", size, fftbins=False) if size > 1 else None
    center, half = 0.1234, 20.0 / size
    spec = S.local_spectrum(x, center, half, weights=weights)
    freqs = center + half * np.linspace(-1, 1, 7)
    total = size if weights is None else weights.sum()
    expected = ref.dtft(x, freqs, weights) * (1 if complex_input else 2) / total
    np.testing.assert_allclose(S.evaluate(spec, freqs), expected, rtol=1e-10, atol=1e-12 * np.abs(expected).max())


@pytest.mark.parametrize("offset", [0.0, 0.137, 0.5, -0.31])
@pytest.mark.parametrize("real", [False, True])
def test_true_peak_of_a_tone_not_the_bin(offset, real):
    size = 100000
    f0 = (12345 + offset) / size
    n = np.arange(size)
    x = 0.7 * (np.cos(2 * np.pi * f0 * n + 0.4) if real else np.exp(1j * (2 * np.pi * f0 * n + 0.4)))
    spec = S.local_spectrum(x, 12345 / size, 8 / size)
    f, amplitude = S.refine_peak(spec, 12345 / size, 0.125 / size, points=25)
    # a real tone's own image at -f0 leaves sidelobes ~1/(pi*2*f0*size) at f0 and moves the
    # true peak of the record by ~1e-5 bins; a complex tone has none
    assert abs(f - f0) * size < (5e-5 if real else 1e-7)  # bins
    assert amplitude == pytest.approx(0.7, rel=1e-4 if real else 1e-9)
    left, right = S.half_max_points(spec, f, amplitude, 0.25 / size, points=24)
    assert (right - left) * size == pytest.approx(RECTANGULAR_FWHM_BINS, abs=2e-4)


def test_fwhm_of_hann_window_is_two_bins():
    size = 50000
    f0 = 3210.4 / size
    w = scipy.signal.get_window("hann", size, fftbins=False)
    x = np.cos(2 * np.pi * f0 * np.arange(size))
    spec = S.local_spectrum(x, f0, 10 / size, weights=w)
    f, a = S.refine_peak(spec, f0 + 0.3 / size, 0.125 / size, points=25)
    left, right = S.half_max_points(spec, f, a, 0.25 / size, points=36)
    assert (right - left) * size == pytest.approx(2.0, abs=2e-3)
    assert a == pytest.approx(1.0, rel=1e-4)


def test_coarse_peak_within_half_a_zoomed_bin():
    size = 4096
    f0 = 17.3 / size
    x = np.exp(2j * np.pi * f0 * np.arange(size))
    coarse = S.coarse_peak(x, None, 30 / size, zoom=4)
    largest = coarse.freqs[np.argmax(coarse.magnitudes)]
    assert abs(largest - f0) * size <= 0.125 + 1e-9
    assert coarse.magnitudes.max() == pytest.approx(1.0, rel=0.02)        # normalised like evaluate()
    spec = S.local_spectrum(x, 0.0, 40 / size)
    f, a = S.refine_peak(spec, largest, 0.25 / size)
    walked = S.half_max_points(spec, f, a, 0.0, walk=(coarse.freqs, coarse.magnitudes))
    stepped = S.half_max_points(spec, f, a, 0.25 / size, points=20)
    np.testing.assert_allclose(walked, stepped, rtol=0, atol=1e-6 / size)
    assert (walked[1] - walked[0]) * size == pytest.approx(1.2067, abs=1e-3)


def test_half_max_nan_when_wider_than_the_walk():
    size = 4096
    x = np.exp(2j * np.pi * 20 * np.arange(size) ** 2 / size**2)  # chirp over 40 bins
    spec = S.local_spectrum(x, 0.0, 0.5)
    left, right = S.half_max_points(spec, 0.0, 1e-9, 0.25 / size, points=4)
    assert np.isnan(left) and np.isnan(right)


def test_band_signal_is_the_analytic_tone_at_baseband():
    size = 2**16
    n = np.arange(size)
    f0 = 2000.3 / size
    x = 1.3 * np.cos(2 * np.pi * f0 * n + 0.2) + 0.8 * np.cos(2 * np.pi * 9000.7 / size * n)
    n_fft = int(size * 1.25)
    full = np.fft.rfft(x, n_fft)
    band = bands.band_signal(full, n_fft, int(f0 * n_fft) - 300, int(f0 * n_fft) + 300, oversample=4)
    analytic = band.values * np.exp(2j * np.pi * band.carrier * band.positions)
    inside = (band.positions > 0.05 * size) & (band.positions < 0.95 * size)
    expected = 1.3 * np.exp(1j * (2 * np.pi * f0 * band.positions[inside] + 0.2))
    assert np.max(np.abs(analytic[inside] - expected)) < 1e-3


def test_detect_peaks_keeps_reflections_and_rejects_sidelobes_and_ripple():
    size = 200000
    n = np.arange(size)
    tones = [(0.02, 0.3), (0.1, 1.0), (0.1027, 0.03), (0.165, 0.5)]  # a weak one 540 bins from a strong one
    x = sum(a * np.cos(2 * np.pi * f * n) for f, a in tones)
    x += 0.4 * np.cos(2 * np.pi * (0.3 * n + 1.5 * n**2 / size**2))  # chirp-broadened over ~3 bins, with ripple
    n_fft = int(size * 1.25)
    amplitude = spectrum.amplitude_spectrum(np.fft.rfft(x, n_fft), size)
    peaks = detect_peaks(amplitude, size=size, n_fft=n_fft, min_frequency=8 / size)
    found = [p.frequency for p in peaks]
    assert len(found) == 5, found
    for (f, _), g in zip(tones, found):
        assert abs(f - g) * size < 1.0


def test_detect_peaks_in_noise_only_finds_nothing(rng):
    size = 100000
    amplitude = spectrum.amplitude_spectrum(np.fft.rfft(rng.standard_normal(size)), size)
    assert detect_peaks(amplitude, size=size, n_fft=size) == []


def test_sidelobe_envelope_bounds_the_rectangular_window():
    d = np.array([1.5, 2.5, 10.5, 100.5, 5000.5])
    bound = spectrum.sidelobe_envelope("rectangular", d)
    exact = np.abs(np.sinc(d))
    assert np.all(bound >= exact * 0.999)
    assert np.all(bound <= 1.5 / (np.pi * (d - 1)))


@pytest.mark.parametrize("name", [w for w in spectrum.WINDOWS if w != "rectangular"])
def test_windows_are_scipys(name):
    from calib.dsp.spectrum import window

    for size in (1, 2, 7, 1000, 1001):
        assert np.abs(window(name, size) - scipy.signal.get_window(name, size, fftbins=False)).max() < 1e-14
        assert np.abs(window(name, size, periodic=True) - scipy.signal.get_window(name, size)).max() < 1e-14
