"""Simulate a capture from a :class:`~calib.sim.scene.Scene` (docs/model.md, section 1).

Quasi-static beat phases, with ``D(dw) = beta1*dw + beta2*dw**2/2 + beta3*dw**3/6``
the fibre's propagation phase per metre:

* reference: ``Phi_ref = x_ref * D(dw)``, ``x_ref = tau_ref * vg``;
* an all-fibre path of round-trip length ``x_p``: ``Phi_p = x_p * D(dw)``;
* a target: ``Phi_tgt = x_fib * D(dw) + tau_air * dw``;
* the measurement paths use delay fibre 2's own ``D`` where the scene gives
  it one (``imperfections.delay_fiber_beta2_s2_per_m`` and ``..._beta3_...``).

Each channel is ``sum_p A_p cos(Phi_p + phase_p)`` plus whatever the scene
declares (noise, envelope, quantisation, video phase, drift, vibration and
motion with the carrier term, laser phase noise, mode hops, reference fading,
hum and a 1/f floor, a channel skew, an anti-alias filter on the measurement).
Samples are generated in chunks, so a full-size scene (2 s at 8 MHz) needs
little more memory than its two output channels, and the random streams do not
depend on the chunk size (a 1/f floor is drawn whole, from a stream of its own).
"""

from __future__ import annotations

import dataclasses
import json
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from calib.core.capture import Capture
from calib.core.physics import C_M_PER_S

from .scene import Scene

if TYPE_CHECKING:
    from .scene import Reference

CHUNK_SAMPLES = 1 << 19


def simulate(scene: Scene, *, rng: np.random.Generator | int | None = None,
             chunk_samples: int = CHUNK_SAMPLES) -> Capture:
    """Simulate both DAQ channels of ``scene``.

    Parameters
    ----------
    scene : Scene
    rng : numpy.random.Generator, int or None
        Randomness for noise and phase noise (``numpy.random.default_rng``
        semantics). Unused by a scene that declares neither.
    chunk_samples : int
        Samples generated at a time (memory, not results, depends on it).

    Returns
    -------
    Capture
        With the scene's truth (:meth:`Scene.truth`) in ``metadata``.
    """
    rng = np.random.default_rng(rng)
    ref_rng, meas_rng, phase_rng, flicker_rng = rng.spawn(4)     # the first three as before a fourth was drawn
    n = scene.n_samples
    dtype = np.dtype(scene.dtype)
    reference = np.empty(n, dtype=dtype)
    measurement = np.empty(n, dtype=dtype)

    ref = scene.reference
    imp = scene.imperfections
    paths = _measurement_paths(scene)
    sigma_ref, sigma_meas = _noise_sigmas(scene)
    max_delay_s = max([ref.tau_ref_s * 1.01] + [p["max_delay_s"] for p in paths])
    laser = _LaserPhase(imp.laser_linewidth_hz, scene.fs_hz, max_delay_s, phase_rng)
    delay_fiber = ref
    if imp.delay_fiber_beta2_s2_per_m is not None or imp.delay_fiber_beta3_s3_per_m is not None:
        delay_fiber = dataclasses.replace(
            ref, beta2_s2_per_m=_or(imp.delay_fiber_beta2_s2_per_m, ref.beta2_s2_per_m),
            beta3_s3_per_m=_or(imp.delay_fiber_beta3_s3_per_m, ref.beta3_s3_per_m))

    flicker = _flicker(imp.flicker_rms, n, scene.fs_hz, flicker_rng)
    lowpass = _Lowpass(imp.measurement_lowpass, scene.fs_hz)
    nu0 = scene.sweep.nu0_hz

    def offset(tt: np.ndarray) -> np.ndarray:       # optical angular frequency minus omega0, hops included
        dw = 2 * np.pi * np.asarray(scene.sweep.offset_hz(tt), dtype=np.float64)
        for at_s, step_hz in imp.mode_hops:
            dw = dw + 2 * np.pi * step_hz * (tt >= at_s)
        return dw

    for start in range(0, n, chunk_samples):
        stop = min(n, start + chunk_samples)
        t = np.arange(start, stop, dtype=np.float64) / scene.fs_hz
        dw = offset(t)
        speed = scene.sweep.speed(t) if imp.video_phase else None
        prop, group = _propagation(ref, dw)
        laser_phase = laser.next_chunk(t)
        t_m = t - imp.channel_skew_s                # when the measurement channel samples
        dw_m = offset(t_m) if imp.channel_skew_s else dw
        speed_m = scene.sweep.speed(t_m) if imp.video_phase and imp.channel_skew_s else speed
        prop_d, group_d = _propagation(delay_fiber, dw_m) if delay_fiber is not ref or imp.channel_skew_s \
            else (prop, group)
        laser_m = laser.delayed(t_m) if laser_phase is not None and imp.channel_skew_s else laser_phase

        x_ref = ref.opd_m * (1.0 + imp.tau_ref_drift_per_s * t) if imp.tau_ref_drift_per_s else ref.opd_m
        phase = x_ref * prop + ref.phase_rad
        phase += _extra_phase(x_ref * group, speed, laser, laser_phase, t)
        chunk_ref = ref.amplitude * np.cos(phase)

        chunk_meas = np.zeros_like(t)
        for p in paths:
            phase = p["x_fib_m"] * prop_d + p["phase_rad"]
            delay = p["x_fib_m"] * group_d
            if p["air_m"] is not None:
                moved = _moved(p, t_m, scene.sweep.record_s)
                air_delay = 2 * (p["air_m"] + moved) / C_M_PER_S
                phase += air_delay * dw_m
                if not np.isscalar(moved):      # the carrier term omega0 2 dR / c (the constant part left out)
                    phase += 2 * np.pi * nu0 * 2 * moved / C_M_PER_S
                delay = delay + air_delay
            phase += _extra_phase(delay, speed_m, laser, laser_m, t_m)
            chunk_meas += p["amplitude"] * np.cos(phase)

        lit = scene.sweep.lit(t)
        if lit is not None:         # a sawtooth's fly-back: the laser is blanked
            chunk_ref *= lit
            chunk_meas *= lit
        for centre_s, width_s, depth in imp.reference_fading:
            chunk_ref *= 1 - (1 - depth) * np.exp(-0.5 * ((t - centre_s) / width_s) ** 2)
        if imp.envelope:
            envelope = 1.0 + t * np.polyval(imp.envelope[::-1], t)
            chunk_ref *= envelope
            chunk_meas *= envelope
        if sigma_ref:
            chunk_ref += sigma_ref * ref_rng.standard_normal(t.size)
        if imp.hum:
            mains_hz, hum_amplitude, harmonics = imp.hum
            for h in range(1, int(harmonics) + 1):
                chunk_meas += hum_amplitude / h * np.cos(2 * np.pi * mains_hz * h * t + 0.3 * h)
        if flicker is not None:
            chunk_meas += flicker[start:stop]
        if sigma_meas:
            chunk_meas += sigma_meas * meas_rng.standard_normal(t.size)
        chunk_meas = lowpass(chunk_meas)
        if imp.adc_bits is not None:
            chunk_ref = _quantise(chunk_ref, imp.adc_bits, imp.adc_full_scale)
            chunk_meas = _quantise(chunk_meas, imp.adc_bits, imp.adc_full_scale)
        reference[start:stop] = chunk_ref
        measurement[start:stop] = chunk_meas

    return Capture(
        reference=reference,
        measurement=measurement,
        fs=float(scene.fs_hz),
        reference_delay_s=float(ref.tau_ref_s),
        metadata={"source": "calib.simulate", "truth": scene.truth(),
                  "scene": json.loads(json.dumps(_scene_dict(scene)))},
    )


def _moved(path: dict[str, Any], t: np.ndarray, record_s: float) -> float | np.ndarray:
    """A target's range change at times ``t``: its vibration and its motion about the record's middle (0.0 for
    a target at rest)."""
    moved: float | np.ndarray = 0.0
    if path["vibration_m"]:
        moved = path["vibration_m"] * np.sin(2 * np.pi * path["vibration_hz"] * t)
    if path["velocity_m_per_s"]:
        moved = moved + path["velocity_m_per_s"] * (t - record_s / 2)
    return moved


def _flicker(rms: float, n: int, fs: float, rng: np.random.Generator) -> np.ndarray | None:
    """A 1/f floor of ``rms`` over the record (drawn whole: its spectrum is shaped at once), or None."""
    if rms <= 0:
        return None
    spectrum = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, 1 / fs)
    spectrum[1:] /= np.sqrt(f[1:])
    spectrum[0] = 0.0
    flicker = np.fft.irfft(spectrum, n)
    return rms * flicker / np.std(flicker)


class _Lowpass:
    """A causal Butterworth low-pass over the chunks (its state carried from one to the next), or none."""

    def __init__(self, spec: tuple[float, ...], fs: float) -> None:
        self.sos = self.state = None
        if spec:
            from scipy.signal import butter, sosfilt_zi

            order, cutoff_hz = spec
            self.sos = butter(int(order), cutoff_hz, fs=fs, output="sos")
            self.state = sosfilt_zi(self.sos) * 0.0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if self.sos is None:
            return x
        from scipy.signal import sosfilt

        y, self.state = sosfilt(self.sos, x, zi=self.state)
        return y


def _or(value: float | None, default: float) -> float:
    return default if value is None else value


def _propagation(ref: Reference, dw: float | np.ndarray) -> tuple[float | np.ndarray, float | np.ndarray]:
    """Fibre propagation phase per metre ``D(dw)`` and group delay per metre ``dD/d dw``."""
    beta1 = 1.0 / ref.vg_m_per_s
    prop = dw * (beta1 + dw * (ref.beta2_s2_per_m / 2 + dw * ref.beta3_s3_per_m / 6))
    group = beta1 + dw * (ref.beta2_s2_per_m + dw * ref.beta3_s3_per_m / 2)
    return prop, group


def _extra_phase(delay_s: float | np.ndarray, speed: float | np.ndarray | None, laser: _LaserPhase,
                 laser_phase: np.ndarray | None, t: np.ndarray) -> float | np.ndarray:
    """Residual video phase and laser phase noise of a path with group delay ``delay_s``."""
    extra: float | np.ndarray = 0.0
    if speed is not None:
        extra = -np.pi * speed * delay_s**2
    if laser_phase is not None:
        extra = extra + laser_phase - laser.delayed(t - delay_s)
    return extra


def _measurement_paths(scene: Scene) -> list[dict[str, Any]]:
    ref = scene.reference
    x_fib = None
    if any(r.kind == "end-face" for r in scene.reflectors):
        x_fib = 2 * ref.vg_m_per_s * scene.end_face.range_m / C_M_PER_S
    paths = []
    for r in scene.reflectors:
        if r.amplitude == 0:
            continue
        fibre_m = cast(float, x_fib) if r.kind == "target" else 2 * ref.vg_m_per_s * r.range_m / C_M_PER_S
        air = r.range_m if r.kind == "target" else None
        reach = r.range_m + r.vibration_m + abs(r.velocity_m_per_s) * scene.sweep.record_s
        max_delay = fibre_m / ref.vg_m_per_s * 1.01 + (2 * reach / C_M_PER_S if air else 0.0) \
            + abs(scene.imperfections.channel_skew_s)
        paths.append({
            "x_fib_m": fibre_m, "air_m": air, "amplitude": r.amplitude, "phase_rad": r.phase_rad,
            "vibration_m": r.vibration_m, "vibration_hz": r.vibration_hz, "velocity_m_per_s": r.velocity_m_per_s,
            "max_delay_s": max_delay,
        })
    return paths


def _noise_sigmas(scene: Scene) -> tuple[float, float]:
    """Noise standard deviations from per-sample SNR ``A**2 / (2 sigma**2)`` (dB)."""
    noise = scene.noise
    sigma_ref = sigma_meas = 0.0
    if noise.reference_snr_db is not None:
        sigma_ref = scene.reference.amplitude / np.sqrt(2 * 10 ** (noise.reference_snr_db / 10))
    if noise.measurement_snr_db is not None:
        targets = scene.targets
        amplitude = targets[0].amplitude if targets else max((r.amplitude for r in scene.reflectors), default=1.0)
        sigma_meas = amplitude / np.sqrt(2 * 10 ** (noise.measurement_snr_db / 10))
    return float(sigma_ref), float(sigma_meas)


def _quantise(x: np.ndarray, bits: int, full_scale: float) -> np.ndarray:
    lsb = 2 * full_scale / 2**bits
    return np.clip(np.round(x / lsb), -(2 ** (bits - 1)), 2 ** (bits - 1) - 1) * lsb


class _LaserPhase:
    """Wiener laser phase on the sample grid, with enough history for delayed copies."""

    values: np.ndarray | None   # the phase history; None when the linewidth is 0

    def __init__(self, linewidth_hz: float, fs: float, max_delay_s: float,
                 rng: np.random.Generator) -> None:
        self.enabled = linewidth_hz > 0
        self.fs = fs
        self.step_sigma = np.sqrt(2 * np.pi * linewidth_hz / fs) if self.enabled else 0.0
        self.history = int(np.ceil(max_delay_s * fs)) + 3
        self.rng = rng
        self.t0 = -self.history / fs
        self.values = np.cumsum(self.step_sigma * rng.standard_normal(self.history)) if self.enabled else None

    def next_chunk(self, t: np.ndarray) -> np.ndarray | None:
        if not self.enabled:
            return None
        steps = self.step_sigma * self.rng.standard_normal(t.size)
        values = cast(np.ndarray, self.values)   # enabled: a history
        new = values[-1] + np.cumsum(steps)
        keep = values[-self.history:]
        self.t0 = t[0] - keep.size / self.fs
        self.values = np.concatenate([keep, new])
        return new

    def delayed(self, t: np.ndarray) -> np.ndarray:
        values = cast(np.ndarray, self.values)   # called only when enabled (a phase chunk was drawn)
        grid_t = self.t0 + np.arange(values.size) / self.fs
        return np.interp(t, grid_t, values)


def _scene_dict(scene: Scene) -> dict[str, Any]:
    return dataclasses.asdict(scene)
