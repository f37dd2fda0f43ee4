"""calib.dsp.fourier against numpy's and scipy's transforms: the same values, the same fast lengths, and a forked
child that can still transform a batch."""

import subprocess
import sys

import numpy as np
import pytest
import scipy.fft

from calib.dsp import fourier


@pytest.mark.parametrize("real", [True, False])
def test_fast_length_is_scipys(real):
    rng = np.random.default_rng(0)
    targets = list(range(1, 400)) + [int(t) for t in rng.integers(400, 30_000_000, 300)]
    for target in targets:
        assert fourier.fast_length(target, real=real) == scipy.fft.next_fast_len(target, real=real), target


@pytest.mark.parametrize("rows", [1, 2, 3, 16, 17])
def test_batched_rfft_and_ifft_equal_the_one_thread_transform(rows):
    rng = np.random.default_rng(rows)
    x = rng.standard_normal((rows, 8192))           # 2 rows and more: split over the threads
    for n in (None, 10_000, 4096):                  # as is, zero-padded, cropped
        got = fourier.rfft(x, n)
        want = np.fft.rfft(x, n, axis=-1)
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())
        np.testing.assert_allclose(got, scipy.fft.rfft(x, n, axis=-1), rtol=0, atol=1e-9 * np.abs(want).max())
    z = x + 1j * rng.standard_normal(x.shape)
    np.testing.assert_allclose(fourier.ifft(z), np.fft.ifft(z, axis=-1), rtol=0, atol=1e-15 * np.abs(z).max())


def test_one_dimensional_and_small_inputs():
    x = np.random.default_rng(1).standard_normal(1001)
    np.testing.assert_allclose(fourier.rfft(x, 2048), np.fft.rfft(x, 2048), rtol=0, atol=1e-12)
    assert fourier.rfft(x[:1]).shape == (1,)
    assert fourier.ifft(np.ones((3, 4), dtype=complex)).shape == (3, 4)


FORKED = """
import multiprocessing, sys
import numpy as np
from calib.dsp import fourier

def child(queue):
    x = np.arange(4 * 65536, dtype=float).reshape(4, 65536) % 7
    queue.put(float(np.abs(fourier.rfft(x)).sum()))

if __name__ == "__main__":
    x = np.arange(4 * 65536, dtype=float).reshape(4, 65536) % 7
    expected = float(np.abs(fourier.rfft(x)).sum())          # the parent's pool is up
    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    process = context.Process(target=child, args=(queue,))
    process.start()
    process.join(30)
    if process.is_alive():
        process.kill()
        sys.exit("the forked child hung on the parent's thread pool")
    assert process.exitcode == 0, process.exitcode
    assert abs(queue.get(timeout=5) - expected) <= 1e-12 * expected
    print("ok")
"""


def test_a_forked_child_transforms_a_batch(tmp_path):
    """The thread pool exists in the parent; a forked child has none of its threads and must start its own.
    In a process of its own: this one may hold JAX's threads, which refuse a fork."""
    script = tmp_path / "forked.py"
    script.write_text(FORKED)
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "ok"


def test_workers_are_at_most_two_and_at_least_one():
    assert 1 <= fourier.fft_workers() <= 2


@pytest.mark.parametrize("samples", [0.3, 2.75, -13.5])
def test_shift_reads_a_tone_later_exactly_away_from_the_ends(samples):
    """A tone below Nyquist read ``samples`` later is the tone at ``n + samples`` (closed form), within the
    record; what lies beyond it reads as zero."""
    n = np.arange(4096)
    f = 0.3127
    x = np.cos(2 * np.pi * f * n + 0.4) * np.hanning(n.size)          # no edges for the band limit to ring at
    y = fourier.shift(x, samples)
    expected = np.cos(2 * np.pi * f * (n + samples) + 0.4) * np.interp(n + samples, n, np.hanning(n.size),
                                                                        left=0.0, right=0.0)
    inner = slice(64, -64)
    assert np.max(np.abs(y[inner] - expected[inner])) < 2e-3
    assert np.array_equal(fourier.shift(x, 0.0), x)
    with pytest.raises(ValueError):
        fourier.shift(x, 5000.0)
