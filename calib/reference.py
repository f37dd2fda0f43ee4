"""Stage 1, reference resampling: sample the measurement at every peak and valley of the reference.

The reference phase is the Hilbert phase of the reference beat, band-limited
to the beat (physics.md, section 4, step 1): one real FFT of the channel, the
bins of the beat kept (with a soft edge), and a short inverse FFT that gives
the analytic signal on a coarse grid at baseband. Band-limiting keeps the
phase monotone under detector noise; the coarse grid keeps it cheap. The
measurement is then read where that phase crosses ``Phi_0 + pi*n`` by the
resampling core with its integrate-and-dump sampler, which is also the
anti-alias filter of the new sampling rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.fft

from .capture import Capture
from .errors import InputError
from .resample import resample
from .spectrum import band_signal, fft_workers

PHASE_OVERSAMPLE = 4
"""Coarse phase grid points per bin of beat bandwidth (>= 2 avoids aliasing the baseband)."""


@dataclass(frozen=True)
class ClockPhase:
    """Unwrapped reference phase on a coarse uniform grid.

    Attributes
    ----------
    phase : numpy.ndarray
        Phase (rad) at raw sample positions ``j * spacing``.
    spacing : float
        Grid step in raw samples.
    band_hz : tuple of float
        Beat band kept (Hz).
    """

    phase: np.ndarray
    spacing: float
    band_hz: tuple[float, float]

    @property
    def rising(self) -> bool:
        return bool(self.phase[-1] > self.phase[0])


@dataclass(frozen=True)
class ReferenceResampled:
    """The measurement on the reference clock (``n = 0 .. N-1``).

    Attributes
    ----------
    samples : numpy.ndarray
        Measurement at reference phase ``Phi_0 + pi*n`` (float64).
    positions : numpy.ndarray
        Raw sample positions of those crossings.
    clock : ClockPhase
    tau_ref_s : float
        Reference delay at the sweep start (s): one cycle per sample of the
        resampled spectrum is ``c * tau_ref`` of range.
    """

    samples: np.ndarray
    positions: np.ndarray
    clock: ClockPhase
    tau_ref_s: float

    @property
    def size(self) -> int:
        return int(self.samples.size)


def reference_phase(reference: np.ndarray, fs: float, *, oversample: int = PHASE_OVERSAMPLE) -> ClockPhase:
    """Band-limited, unwrapped Hilbert phase of the reference beat.

    Raises
    ------
    InputError
        When the channel has no beat to follow (flat, or no band stands out).
    """
    n = reference.size
    spectrum = scipy.fft.rfft(reference, workers=fft_workers())
    lo, hi = _beat_band(spectrum, n)
    band = band_signal(spectrum, n, lo, hi, oversample=oversample)
    phase = np.unwrap(np.angle(band.values)) + 2 * np.pi * band.carrier_bin * np.arange(band.values.size) / band.values.size
    return ClockPhase(phase=phase, spacing=band.spacing, band_hz=(lo * fs / n, hi * fs / n))


def resample_measurement(capture: Capture, *, clock: ClockPhase | None = None) -> ReferenceResampled:
    """Stage 1: the measurement sampled at every peak and valley of the reference."""
    clock = clock or reference_phase(capture.reference, capture.fs)
    out = resample(capture.measurement, clock.phase, np.pi, phase_spacing=clock.spacing, kind="box")
    if out.values.size < 64:
        raise InputError(f"the reference phase advances by only {out.values.size} half cycles: "
                         "no usable sweep in this capture")
    return ReferenceResampled(samples=np.asarray(out.values, dtype=np.float64), positions=out.positions,
                              clock=clock, tau_ref_s=capture.reference_delay_s)


def _beat_band(spectrum: np.ndarray, n: int) -> tuple[int, int]:
    """Bins ``[lo, hi]`` of the reference beat: where the smoothed power stands out of the floor."""
    power = spectrum.real**2 + spectrum.imag**2
    blocks = 2048
    width = max(1, power.size // blocks)
    smooth = power[: width * blocks].reshape(blocks, width).mean(axis=1) if power.size >= blocks else power
    width = 1 if power.size < blocks else width
    skip = 1  # the block holding DC (offsets, envelope) is never the beat
    body = smooth[skip:]
    if not np.isfinite(body).all() or body.max() <= 0:
        raise InputError("the reference channel is flat: no beat to take the clock from")
    peak = int(np.argmax(body)) + skip
    floor = float(np.median(body))
    level = float(smooth[peak])
    if level < 30 * floor:
        raise InputError(
            "the reference channel shows no beat above its noise floor "
            f"(peak {10 * np.log10(level / max(floor, 1e-300)):.1f} dB over the median): no usable clock")
    threshold = np.sqrt(level * floor)
    above = smooth > threshold
    lo_block = peak
    while lo_block > skip and above[lo_block - 1]:
        lo_block -= 1
    hi_block = peak
    while hi_block + 1 < smooth.size and above[hi_block + 1]:
        hi_block += 1
    lo = lo_block * width
    hi = (hi_block + 1) * width - 1
    margin = max(4 * width, (hi - lo) // 8)
    return max(1, lo - margin), min(spectrum.size - 1, hi + margin)
