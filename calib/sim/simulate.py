"""Simulate a capture from a :class:`~calib.sim.scene.Scene` (docs/model.md, section 1).

Quasi-static beat phases, with ``D(dw) = beta1*dw + beta2*dw**2/2 + beta3*dw**3/6``
the fibre's propagation phase per metre:

* reference: ``Phi_ref = x_ref * D(dw)``, ``x_ref = tau_ref * vg``;
* an all-fibre path of round-trip length ``x_p``: ``Phi_p = x_p * D(dw)``;
* a target: ``Phi_tgt = x_fib * D(dw) + tau_air * dw``;
* the measurement paths use delay fibre 2's own ``D`` where the scene gives
  it one (``imperfections.delay_fiber_beta2_s2_per_m`` and ``..._beta3_...``).

Each channel is ``sum_p A_p cos(Phi_p + phase_p)`` plus whatever the scene
declares (noise, envelope, quantisation, video phase, drift, vibration,
laser phase noise). Samples are generated in chunks, so a full-size scene
(2 s at 8 MHz) needs little more memory than its two output channels, and the
random streams do not depend on the chunk size.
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
    ref_rng, meas_rng, phase_rng = rng.spawn(3)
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

    for start in range(0, n, chunk_samples):
        stop = min(n, start + chunk_samples)
        t = np.arange(start, stop, dtype=np.float64) / scene.fs_hz
        dw = 2 * np.pi * scene.sweep.offset_hz(t)
        speed = scene.sweep.speed(t) if imp.video_phase else None
        prop, group = _propagation(ref, dw)
        prop_d, group_d = _propagation(delay_fiber, dw) if delay_fiber is not ref else (prop, group)
        laser_phase = laser.next_chunk(t)

        x_ref = ref.opd_m * (1.0 + imp.tau_ref_drift_per_s * t) if imp.tau_ref_drift_per_s else ref.opd_m
        phase = x_ref * prop + ref.phase_rad
        phase += _extra_phase(x_ref * group, speed, laser, laser_phase, t)
        chunk_ref = ref.amplitude * np.cos(phase)

        chunk_meas = np.zeros_like(t)
        for p in paths:
            phase = p["x_fib_m"] * prop_d + p["phase_rad"]
            delay = p["x_fib_m"] * group_d
            if p["air_m"] is not None:
                air_delay = 2 * p["air_m"] / C_M_PER_S
                if p["vibration_m"]:
                    air_delay = air_delay + 2 * p["vibration_m"] / C_M_PER_S * np.sin(2 * np.pi * p["vibration_hz"] * t)
                phase += air_delay * dw
                delay = delay + air_delay
            phase += _extra_phase(delay, speed, laser, laser_phase, t)
            chunk_meas += p["amplitude"] * np.cos(phase)

        lit = scene.sweep.lit(t)
        if lit is not None:         # a sawtooth's fly-back: the laser is blanked
            chunk_ref *= lit
            chunk_meas *= lit
        if imp.envelope:
            envelope = 1.0 + t * np.polyval(imp.envelope[::-1], t)
            chunk_ref *= envelope
            chunk_meas *= envelope
        if sigma_ref:
            chunk_ref += sigma_ref * ref_rng.standard_normal(t.size)
        if sigma_meas:
            chunk_meas += sigma_meas * meas_rng.standard_normal(t.size)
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
        max_delay = fibre_m / ref.vg_m_per_s * 1.01 + (2 * (r.range_m + r.vibration_m) / C_M_PER_S if air else 0.0)
        paths.append({
            "x_fib_m": fibre_m, "air_m": air, "amplitude": r.amplitude, "phase_rad": r.phase_rad,
            "vibration_m": r.vibration_m, "vibration_hz": r.vibration_hz, "max_delay_s": max_delay,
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
