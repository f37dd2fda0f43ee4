"""Captures of a real instrument, built with plain numpy from docs/model.md (sections 1 and 7), not by calib.

Nothing here imports the simulator: the phases are written out from the
formulas, so a defect shared by `calib.simulate` and the pipeline cannot hide.
What a real instrument adds, each only where a case asks for it:

* third-order dispersion of the fibres (``beta3``);
* a delay fibre of its own (``delay_beta2``, ``delay_beta3``: another batch or type than the reference);
* a reference delay that drifts, ``tau_ref (1 + a t)``;
* laser phase noise (a Wiener phase of the linewidth), entering each path through its own delay as
  ``phi(t) - phi(t - tau_p)``: the end face and the target share the part over the fibre;
* white detector noise, a power envelope and DC offsets, an ADC of some bits that clips;
* any sampling rate, a k-clock near Nyquist included.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

import calib

C = 299_792_458.0


@dataclass(frozen=True)
class Instrument:
    """A dual-interferometer FMCW ranging instrument and one sweep of it."""

    fs_hz: float = 1.0e6
    duration_s: float = 2.0
    mu_hz_per_s: tuple = (6.3e11, 0.0, 4.35e10)     # sweep speed polynomial, increasing powers of t
    direction: int = 1
    tau_ref_s: float = 100.0 / C
    vg_m_per_s: float = 2.0437e8
    beta2_s2_per_m: float = 23e-27
    beta3_s3_per_m: float = 0.0
    delay_beta2_s2_per_m: float | None = None      # delay fibre 2; None: the reference's fibre
    delay_beta3_s3_per_m: float | None = None
    drift_per_s: float = 0.0
    linewidth_hz: float = 0.0
    fibre_peaks: tuple = ((0.5, 0.3), (1.5, 0.4))  # (one-way fibre range m, amplitude): leakage, port
    end_face: tuple = (10.0, 1.0)
    targets: tuple = ((6.5, 0.6),)                 # (air range beyond the end face m, amplitude)
    target_snr_db: float | None = None             # per sample, of the first target's beat
    reference_snr_db: float | None = None
    envelope: tuple = ()                           # relative power 1 + e0 t + e1 t^2 ...
    dc: tuple = (0.0, 0.0)                         # offsets of the two channels
    adc_bits: int | None = None
    adc_full_scale: float = 3.0
    extra: dict = field(default_factory=dict)

    def with_(self, **changes) -> "Instrument":
        return replace(self, **changes)

    @property
    def coefficient(self) -> float:
        """What the reference fibre's beta2 gives (docs/model.md, section 3)."""
        return self.direction * np.pi * self.beta2_s2_per_m * self.vg_m_per_s / (2 * self.tau_ref_s)

    @property
    def distance_m(self) -> float:
        return self.targets[-1][0]


def build(inst: Instrument, *, rng=0) -> calib.Capture:
    """The two channels of ``inst``: a capture with the four physical keys and nothing else."""
    rng = np.random.default_rng(rng)
    n = int(round(inst.duration_s * inst.fs_hz))
    t = np.arange(n) / inst.fs_hz
    mu = inst.mu_hz_per_s
    offset = inst.direction * sum(c * t ** (i + 1) / (i + 1) for i, c in enumerate(mu))
    dw = 2 * np.pi * offset
    vg = inst.vg_m_per_s

    def propagation(beta2, beta3):             # phase per metre of fibre
        return dw / vg + beta2 * dw**2 / 2 + beta3 * dw**3 / 6

    reference_fibre = propagation(inst.beta2_s2_per_m, inst.beta3_s3_per_m)
    b2 = inst.beta2_s2_per_m if inst.delay_beta2_s2_per_m is None else inst.delay_beta2_s2_per_m
    b3 = inst.beta3_s3_per_m if inst.delay_beta3_s3_per_m is None else inst.delay_beta3_s3_per_m
    delay_fibre = propagation(b2, b3)

    if inst.linewidth_hz > 0:
        history = int(np.ceil(3 * (inst.tau_ref_s + 2 * 100.0 / C) * inst.fs_hz)) + 4
        steps = rng.standard_normal(n + history) * np.sqrt(2 * np.pi * inst.linewidth_hz / inst.fs_hz)
        walk = np.cumsum(steps)
        grid = (np.arange(n + history) - history) / inst.fs_hz

        def laser(delay_s):                      # phi(t) - phi(t - delay)
            return walk[history:] - np.interp(t - delay_s, grid, walk)
    else:
        def laser(delay_s):
            return 0.0

    x_ref = inst.tau_ref_s * vg
    reference = np.cos(x_ref * (1 + inst.drift_per_s * t) * reference_fibre + laser(inst.tau_ref_s) + 0.4)
    measurement = np.zeros(n)
    x_fib = 2 * vg * inst.end_face[0] / C
    for range_m, amplitude in inst.fibre_peaks:
        x_p = 2 * vg * range_m / C
        measurement += amplitude * np.cos(x_p * delay_fibre + laser(x_p / vg) + 1.1 * range_m)
    measurement += inst.end_face[1] * np.cos(x_fib * delay_fibre + laser(x_fib / vg) + 0.7)
    for range_m, amplitude in inst.targets:
        tau_air = 2 * range_m / C
        measurement += amplitude * np.cos(x_fib * delay_fibre + tau_air * dw + laser(x_fib / vg + tau_air) + 2.0)

    if inst.envelope:
        power = 1 + t * np.polyval(np.asarray(inst.envelope)[::-1], t)
        reference, measurement = reference * power, measurement * power
    if inst.reference_snr_db is not None:
        reference = reference + rng.standard_normal(n) / np.sqrt(2 * 10 ** (inst.reference_snr_db / 10))
    if inst.target_snr_db is not None:
        sigma = inst.targets[0][1] / np.sqrt(2 * 10 ** (inst.target_snr_db / 10))
        measurement = measurement + sigma * rng.standard_normal(n)
    reference, measurement = reference + inst.dc[0], measurement + inst.dc[1]
    if inst.adc_bits is not None:
        lsb = 2 * inst.adc_full_scale / 2**inst.adc_bits
        top = 2 ** (inst.adc_bits - 1)
        reference = np.clip(np.round(reference / lsb), -top, top - 1).astype(np.int32)
        measurement = np.clip(np.round(measurement / lsb), -top, top - 1).astype(np.int32)
    return calib.Capture(reference=reference, measurement=measurement, fs=inst.fs_hz,
                         reference_delay_s=inst.tau_ref_s)
