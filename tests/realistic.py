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
* any sampling rate, a k-clock near Nyquist included;
* a moving target, whose beat phase is the optical frequency times its delay, ``omega(t) tau(t)``: the carrier
  term ``omega0 * 2 v t / c`` included (docs/model.md, section 8);
* reference fading (polarisation): the reference beat's amplitude falling to a few per cent and back;
* laser mode hops: a step of the optical frequency mid-sweep, seen by every path;
* mains hum with harmonics and a 1/f floor on the measurement channel;
* a constant skew between the two ADC channels (the measurement sampled late by ``skew_s``), or a causal
  low-pass (an anti-alias filter) on the measurement channel only.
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
    optical_hz: float = C / 1550e-9                # the carrier nu0 (only a moving target sees it)
    velocity_m_per_s: float = 0.0                  # of every target, about its range at the record's middle
    fading: tuple = ()                             # (centre s, width s, depth): reference amplitude down to depth
    mode_hops: tuple = ()                          # (time s, optical frequency step Hz)
    hum: tuple = ()                                # (mains Hz, amplitude of the fundamental, harmonics)
    flicker_rms: float = 0.0                       # rms of a 1/f floor on the measurement channel
    skew_s: float = 0.0                            # the measurement channel sampled this much later
    measurement_lowpass: tuple = ()                # (order, cutoff Hz): a Butterworth low-pass, causal
    primary: int = -1                              # index in ``targets`` of the truth
    extra: dict = field(default_factory=dict)

    def with_(self, **changes) -> "Instrument":
        return replace(self, **changes)

    @property
    def coefficient(self) -> float:
        """What the reference fibre's beta2 gives (docs/model.md, section 3)."""
        return self.direction * np.pi * self.beta2_s2_per_m * self.vg_m_per_s / (2 * self.tau_ref_s)

    @property
    def distance_m(self) -> float:
        return self.targets[self.primary][0]


def build(inst: Instrument, *, rng=0) -> calib.Capture:
    """The two channels of ``inst``: a capture with the four physical keys and nothing else."""
    rng = np.random.default_rng(rng)
    n = int(round(inst.duration_s * inst.fs_hz))
    t = np.arange(n) / inst.fs_hz
    mu = inst.mu_hz_per_s

    def sweep(tt):                              # optical angular frequency minus omega0 at times tt
        offset = inst.direction * sum(c * tt ** (i + 1) / (i + 1) for i, c in enumerate(mu))
        for at_s, step_hz in inst.mode_hops:
            offset = offset + step_hz * (tt >= at_s)
        return 2 * np.pi * offset

    vg = inst.vg_m_per_s

    def propagation(beta2, beta3, dw):          # phase per metre of fibre
        return dw / vg + beta2 * dw**2 / 2 + beta3 * dw**3 / 6

    dw = sweep(t)
    t_m = t - inst.skew_s                         # when the measurement channel samples
    dw_m = sweep(t_m) if inst.skew_s else dw
    reference_fibre = propagation(inst.beta2_s2_per_m, inst.beta3_s3_per_m, dw)
    b2 = inst.beta2_s2_per_m if inst.delay_beta2_s2_per_m is None else inst.delay_beta2_s2_per_m
    b3 = inst.beta3_s3_per_m if inst.delay_beta3_s3_per_m is None else inst.delay_beta3_s3_per_m
    delay_fibre = propagation(b2, b3, dw_m)

    if inst.linewidth_hz > 0:
        history = int(np.ceil(3 * (inst.tau_ref_s + 2 * 100.0 / C) * inst.fs_hz)) + 4
        steps = rng.standard_normal(n + history) * np.sqrt(2 * np.pi * inst.linewidth_hz / inst.fs_hz)
        walk = np.cumsum(steps)
        grid = (np.arange(n + history) - history) / inst.fs_hz

        def laser(delay_s, tt=t):                # phi(t) - phi(t - delay)
            return np.interp(tt, grid, walk) - np.interp(tt - delay_s, grid, walk)
    else:
        def laser(delay_s, tt=t):
            return 0.0

    x_ref = inst.tau_ref_s * vg
    reference = np.cos(x_ref * (1 + inst.drift_per_s * t) * reference_fibre + laser(inst.tau_ref_s) + 0.4)
    for centre_s, width_s, depth in inst.fading:
        reference = reference * (1 - (1 - depth) * np.exp(-0.5 * ((t - centre_s) / width_s) ** 2))
    measurement = np.zeros(n)
    x_fib = 2 * vg * inst.end_face[0] / C
    for range_m, amplitude in inst.fibre_peaks:
        x_p = 2 * vg * range_m / C
        measurement += amplitude * np.cos(x_p * delay_fibre + laser(x_p / vg, t_m) + 1.1 * range_m)
    measurement += inst.end_face[1] * np.cos(x_fib * delay_fibre + laser(x_fib / vg, t_m) + 0.7)
    moved = inst.velocity_m_per_s * (t_m - inst.duration_s / 2)
    for range_m, amplitude in inst.targets:
        tau_air = 2 * (range_m + moved) / C       # omega(t) tau(t), the constant omega0 * 2 R / c left out
        carrier = 2 * np.pi * inst.optical_hz * 2 * moved / C
        measurement += amplitude * np.cos(x_fib * delay_fibre + tau_air * dw_m + carrier
                                          + laser(x_fib / vg + 2 * range_m / C, t_m) + 2.0)

    if inst.envelope:
        power = 1 + t * np.polyval(np.asarray(inst.envelope)[::-1], t)
        reference, measurement = reference * power, measurement * power
    if inst.hum:
        mains_hz, amplitude, harmonics = inst.hum
        for h in range(1, harmonics + 1):
            measurement = measurement + amplitude / h * np.cos(2 * np.pi * mains_hz * h * t + 0.3 * h)
    if inst.flicker_rms > 0:
        spectrum = np.fft.rfft(rng.standard_normal(n))
        f = np.fft.rfftfreq(n, 1 / inst.fs_hz)
        spectrum[1:] /= np.sqrt(f[1:])
        spectrum[0] = 0.0
        flicker = np.fft.irfft(spectrum, n)
        measurement = measurement + inst.flicker_rms * flicker / np.std(flicker)
    if inst.reference_snr_db is not None:
        reference = reference + rng.standard_normal(n) / np.sqrt(2 * 10 ** (inst.reference_snr_db / 10))
    if inst.target_snr_db is not None:
        sigma = inst.targets[0][1] / np.sqrt(2 * 10 ** (inst.target_snr_db / 10))
        measurement = measurement + sigma * rng.standard_normal(n)
    if inst.measurement_lowpass:
        from scipy.signal import butter, sosfilt

        order, cutoff_hz = inst.measurement_lowpass
        measurement = sosfilt(butter(order, cutoff_hz, fs=inst.fs_hz, output="sos"), measurement)
    reference, measurement = reference + inst.dc[0], measurement + inst.dc[1]
    if inst.adc_bits is not None:
        lsb = 2 * inst.adc_full_scale / 2**inst.adc_bits
        top = 2 ** (inst.adc_bits - 1)
        reference = np.clip(np.round(reference / lsb), -top, top - 1).astype(np.int32)
        measurement = np.clip(np.round(measurement / lsb), -top, top - 1).astype(np.int32)
    return calib.Capture(reference=reference, measurement=measurement, fs=inst.fs_hz,
                         reference_delay_s=inst.tau_ref_s)


SMALL = Instrument(end_face=(2.0, 1.0), targets=((1.0, 0.6),))
"""The small instrument of the honesty rows: a 100 m reference, the end face at 2 m and a target 1 m beyond it,
2 s sweeps (benchmarks/bench_order.py, tests/test_order.py)."""


def honesty_row(inst: Instrument, seeds: int, *, first: int = 100, oracle: bool = True, **options) -> dict:
    """Default settings (or ``options``) over ``seeds`` captures of ``inst``: one-sigma coverage of the distance
    and of ``k``, the mean stated distance std over the RMS error, and with ``oracle`` the RMS error of the
    truth's model forced (``order=2`` with ``beta3``, else 1) on the same captures."""
    rows = []
    for seed in range(first, first + seeds):
        capture = build(inst, rng=seed)
        r = calib.calibrate(capture, **options)
        o = calib.calibrate(capture, order=2 if inst.beta3_s3_per_m else 1) if oracle else None
        rows.append((r.success, r.order, r.distance_m - inst.distance_m, r.distance_std_m,
                     r.coefficient - inst.coefficient, r.coefficient_std,
                     (o.distance_m - inst.distance_m) if o is not None else np.nan))
    a = np.array(rows, dtype=float)
    ok = a[:, 0] > 0
    e, s, ke, ks, oe = (a[ok, i] for i in (2, 3, 4, 5, 6))
    rms = float(np.sqrt(np.mean(e ** 2)))
    out = {"seeds": seeds, "succeeded": int(ok.sum()), "order2": float(np.mean(a[ok, 1] == 2)),
           "distance_coverage": float(np.mean(np.abs(e) < s)), "k_coverage": float(np.mean(np.abs(ke) < ks)),
           "stated_over_rms": float(np.mean(s) / rms), "rms_m": rms}
    if oracle:
        out["oracle_rms_m"] = float(np.sqrt(np.mean(oe ** 2)))
        out["over_oracle"] = rms / out["oracle_rms_m"]
    return out


def honesty_line(snr_db: float, beta3: float, row: dict) -> str:
    """One printed row of :func:`honesty_row`."""
    text = (f"beta3 {beta3:.1e} {snr_db:+5.1f} dB: {row['succeeded']}/{row['seeds']} succeeded, order 2 in "
            f"{row['order2']:.2f}; coverage distance {row['distance_coverage']:.2f}, k {row['k_coverage']:.2f}; "
            f"stated/RMS {row['stated_over_rms']:.2f}; RMS {row['rms_m'] * 1e9:.1f} nm")
    if "over_oracle" in row:
        text += f", oracle {row['oracle_rms_m'] * 1e9:.1f} nm ({row['over_oracle']:.2f}x)"
    return text
