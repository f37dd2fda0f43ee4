"""Declarative scenes: what a simulated dual-interferometer FMCW capture contains.

A scene models only what it declares (docs/model.md, section 1):
the sweep, the sampling rate, the fibre reference interferometer, the
reflectors of the measurement interferometer, and optionally noise and
imperfections. A scene without noise has none and costs nothing for it.

Scenes are frozen dataclasses; :func:`load_scene` reads a preset name or a
TOML file with the same field names (see ``calib/sim/presets/*.toml``).
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, cast

from calib.core import physics
from calib.core.errors import InputError
from calib.core.fibres import fibre
from calib.core.physics import C_M_PER_S, RECTANGULAR_FWHM_BINS

if TYPE_CHECKING:
    import numpy as np

_D = TypeVar("_D")

REFLECTOR_KINDS = ("leakage", "port", "end-face", "target")
SWEEP_SHAPES = ("single", "triangle", "sawtooth")


@dataclass(frozen=True)
class Sweep:
    """Optical frequency sweep ``nu(t) = nu0 +/- integral_0^t mu(s) ds``.

    Parameters
    ----------
    nu0_hz : float
        Optical frequency at the sweep start (Hz).
    mu_hz_per_s : tuple of float
        Coefficients of the sweep speed ``mu(t) = sum_i mu[i] * t**i`` (Hz/s,
        ``t`` in s), increasing powers. The speed is a magnitude: the sign of
        the sweep comes from ``direction``.
    duration_s : float
        Sweep time T (s).
    direction : {"up", "down"}
        ``"down"`` sweeps towards lower optical frequency (``dw < 0``): the
        direction of the record's first sweep.
    shape : {"single", "triangle", "sawtooth"}
        ``"single"``: the record is one sweep. ``"triangle"``: ``count`` sweeps
        back and forth over the same band, every other one the first's time
        mirror (from ``nu0 +/- B`` back to ``nu0``), joined by turns of
        ``turn_s`` in which the speed passes linearly through zero.
        ``"sawtooth"``: ``count`` sweeps in the same direction, each from
        ``nu0``, separated by fly-backs of ``gap_s`` in which the laser is
        blanked (no beat on either channel; detector noise stays).
    count : int
        Number of sweeps in the record (1 for ``"single"``).
    turn_s, gap_s : float
        Turn time of a triangle, fly-back time of a sawtooth (s); default 1 %
        of ``duration_s``.
    """

    nu0_hz: float
    mu_hz_per_s: tuple[float, ...]
    duration_s: float
    direction: str = "up"
    shape: str = "single"
    count: int = 1
    turn_s: float | None = None
    gap_s: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "mu_hz_per_s", tuple(float(c) for c in self.mu_hz_per_s))
        _require(self.nu0_hz > 0, "sweep.nu0_hz must be positive (Hz)")
        _require(self.duration_s > 0, "sweep.duration_s must be positive (s)")
        _require(len(self.mu_hz_per_s) > 0, "sweep.mu_hz_per_s needs at least one coefficient (Hz/s)")
        _require(self.direction in ("up", "down"), f"sweep.direction must be 'up' or 'down', not {self.direction!r}")
        _require(self.shape in SWEEP_SHAPES, f"sweep.shape must be one of {SWEEP_SHAPES}, not {self.shape!r}")
        _require(isinstance(self.count, int) and self.count >= 1, "sweep.count must be a whole number >= 1")
        _require(self.shape != "single" or self.count == 1, "a 'single' sweep has count = 1: use shape = "
                 "'triangle' or 'sawtooth' for several sweeps in one record")
        for name in ("turn_s", "gap_s"):
            value = getattr(self, name)
            _require(value is None or value > 0, f"sweep.{name} must be positive (s)")

    @property
    def sign(self) -> float:
        """+1 for an up-sweep, -1 for a down-sweep."""
        return 1.0 if self.direction == "up" else -1.0

    @property
    def pause_s(self) -> float:
        """Time between one sweep's end and the next one's start (s): the turn or the fly-back."""
        given = {"triangle": self.turn_s, "sawtooth": self.gap_s}.get(self.shape, 0.0)
        return 0.01 * self.duration_s if given is None else float(given)

    @property
    def record_s(self) -> float:
        """Length of the record: every sweep and the pauses between them (s)."""
        return self.count * self.duration_s + (self.count - 1) * self.pause_s

    def starts_s(self) -> list[float]:
        """Start time of each sweep in the record (s)."""
        return [i * (self.duration_s + self.pause_s) for i in range(self.count)]

    def _one_speed(self, t: float | np.ndarray) -> float | np.ndarray:
        return self.sign * _polyval(self.mu_hz_per_s, t)

    def _one_offset(self, t: float | np.ndarray) -> float | np.ndarray:
        integral = tuple(c / (i + 1) for i, c in enumerate(self.mu_hz_per_s))
        return self.sign * t * _polyval(integral, t)

    def _pieces(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per time: the sweep it belongs to, the time into that sweep or pause, and whether it is a pause."""
        import numpy as np

        t = np.asarray(t, dtype=np.float64)
        period = self.duration_s + self.pause_s
        index = np.clip(np.floor(t / period), 0, self.count - 1)
        local = t - index * period
        return index, local, local > self.duration_s

    def speed(self, t: float | np.ndarray) -> float | np.ndarray:
        """Signed sweep speed ``d nu / dt`` (Hz/s) at times ``t`` (s) of the record."""
        import numpy as np

        if self.shape == "single":
            return self._one_speed(t)
        index, local, pause = self._pieces(t)
        inside = np.minimum(local, self.duration_s)
        u = local - self.duration_s
        if self.shape == "sawtooth":
            return np.where(pause, -self._one_offset(self.duration_s) / self.pause_s, self._one_speed(inside))
        mirrored = index % 2 == 1
        sweeping = np.where(mirrored, -self._one_speed(self.duration_s - inside), self._one_speed(inside))
        end = np.where(mirrored, -self._one_speed(0.0), self._one_speed(self.duration_s))
        return np.where(pause, end * (1 - 2 * u / self.pause_s), sweeping)

    def offset_hz(self, t: float | np.ndarray) -> float | np.ndarray:
        """Signed optical frequency offset ``nu(t) - nu0`` (Hz) at times ``t`` (s) of the record."""
        import numpy as np

        if self.shape == "single":
            return self._one_offset(t)
        index, local, pause = self._pieces(t)
        inside = np.minimum(local, self.duration_s)
        u = local - self.duration_s
        top = self._one_offset(self.duration_s)
        if self.shape == "sawtooth":
            return np.where(pause, top * (1 - u / self.pause_s), self._one_offset(inside))
        mirrored = index % 2 == 1
        sweeping = np.where(mirrored, self._one_offset(self.duration_s - inside), self._one_offset(inside))
        end = np.where(mirrored, -self._one_speed(0.0), self._one_speed(self.duration_s))
        return np.where(pause, np.where(mirrored, 0.0, top) + end * (u - u * u / self.pause_s), sweeping)

    def lit(self, t: float | np.ndarray) -> np.ndarray | None:
        """1 where the laser is on, 0 in a sawtooth's fly-backs; ``None`` for a shape without fly-backs."""
        import numpy as np

        if self.shape != "sawtooth":
            return None
        return (~self._pieces(t)[2]).astype(np.float64)

    @property
    def bandwidth_hz(self) -> float:
        """Swept bandwidth ``B = |nu(T) - nu0|`` of one sweep (Hz)."""
        return abs(float(self._one_offset(self.duration_s)))


@dataclass(frozen=True)
class Reference:
    """Fibre Mach-Zehnder reference interferometer (the clock).

    Parameters
    ----------
    tau_ref_s : float
        Group-delay difference at the sweep start frequency ``nu0`` (s).
    vg_m_per_s : float
        Group velocity of the fibre (m/s); ``beta1 = 1/vg``.
    beta2_s2_per_m : float
        Group-velocity dispersion (s^2/m). 23e-27 s^2/m is 23 ps^2/km.
    beta3_s3_per_m : float
        Third-order dispersion (s^3/m); 0 unless the scene declares it.
    amplitude : float
        Beat amplitude of the reference channel (detector units).
    phase_rad : float
        Constant phase of the reference beat (rad).
    fiber : str, optional
        The fibre's type in the fibre table (:data:`calib.core.fibres.FIBRES`): where the scene gives no
        ``beta2_s2_per_m`` or ``beta3_s3_per_m`` they are the table's nominal values, and ``calib demo``
        calibrates with its priors (``--fiber``).
    """

    tau_ref_s: float
    vg_m_per_s: float = physics.NOMINAL_VG_M_PER_S
    beta2_s2_per_m: float = 23e-27
    beta3_s3_per_m: float = 0.0
    amplitude: float = 1.0
    phase_rad: float = 0.0
    fiber: str | None = None

    def __post_init__(self) -> None:
        if self.fiber is not None:
            object.__setattr__(self, "fiber", fibre(str(self.fiber)).name)
        _require(self.tau_ref_s > 0, "reference.tau_ref_s must be positive (s)")
        _require(self.vg_m_per_s > 0, "reference.vg_m_per_s must be positive (m/s)")
        _require(self.amplitude > 0, "reference.amplitude must be positive")

    @property
    def opd_m(self) -> float:
        """Fibre length difference ``x_ref = tau_ref * vg`` (m)."""
        return self.tau_ref_s * self.vg_m_per_s

    @property
    def max_range_m(self) -> float:
        """Unambiguous range ``R_max = c * tau_ref / 2`` of the resampled spectrum (m)."""
        return physics.max_range_m(self.tau_ref_s)


@dataclass(frozen=True)
class Reflector:
    """One reflection in the measurement interferometer.

    Parameters
    ----------
    kind : {"leakage", "port", "end-face", "target"}
        Circulator leakage (port 1 to 3), port-2 reflection, end face of delay
        fibre 2, or a target in air behind the end face.
    range_m : float
        Fibre reflectors: one-way range ``R_p = c * x_p / (2 * vg)`` of the
        all-fibre path, ``x_p`` its round-trip fibre length (m). Targets: the
        air range ``R_air`` beyond the fibre end face (m), the distance a user
        wants.
    amplitude : float
        Beat amplitude (detector units).
    phase_rad : float
        Constant beat phase (rad).
    vibration_m : float
        Targets only: amplitude of a sinusoidal range vibration (m).
    vibration_hz : float
        Targets only: frequency of that vibration (Hz).
    velocity_m_per_s : float
        Targets only: a constant speed along the beam (m/s, away positive), about ``range_m`` at the record's
        middle. A moving or vibrating target's beat phase is the optical frequency times its delay: the carrier
        term ``2 pi nu0 2 dR(t) / c`` is in, a few hundred times the swept part (docs/model.md, section 7).
    """

    kind: str
    range_m: float
    amplitude: float = 1.0
    phase_rad: float = 0.0
    vibration_m: float = 0.0
    vibration_hz: float = 0.0
    velocity_m_per_s: float = 0.0

    def __post_init__(self) -> None:
        _require(self.kind in REFLECTOR_KINDS, f"reflector kind must be one of {REFLECTOR_KINDS}, not {self.kind!r}")
        _require(self.range_m > 0, f"{self.kind} reflector: range_m must be positive (m)")
        _require(self.amplitude >= 0, f"{self.kind} reflector: amplitude must be >= 0")
        _require(self.kind == "target" or self.vibration_m == 0, "only targets vibrate (vibration_m)")
        _require(self.kind == "target" or self.velocity_m_per_s == 0, "only targets move (velocity_m_per_s)")


@dataclass(frozen=True)
class Noise:
    """White Gaussian detector noise, given as per-sample SNR of a real tone.

    ``SNR = A**2 / (2 * sigma**2)`` (docs/model.md, section 6), in dB. The
    reference SNR refers to the reference beat; the measurement SNR refers to
    the (first) target's beat, the tone whose frequency is the distance.
    ``None`` means no noise on that channel.
    """

    reference_snr_db: float | None = None
    measurement_snr_db: float | None = None


@dataclass(frozen=True)
class Imperfections:
    """Optional departures from the ideal instrument; each defaults to off.

    Parameters
    ----------
    envelope : tuple of float
        Relative laser power ``1 + e[0]*t + e[1]*t**2 + ...`` (t in s) on both
        channels; empty for a flat envelope.
    adc_bits : int or None
        Quantise both channels to this many bits over ``+/- adc_full_scale``.
    adc_full_scale : float
        ADC full scale (detector units); samples beyond it clip.
    video_phase : bool
        Add the residual video phase ``-pi * mu(t) * tau**2`` of every path.
    tau_ref_drift_per_s : float
        Relative thermal drift of the reference delay, ``tau_ref(t) =
        tau_ref * (1 + drift * t)`` (1/s).
    laser_linewidth_hz : float
        Lorentzian linewidth of the laser (Hz): a Wiener phase noise that each
        path sees as ``phi(t) - phi(t - tau_p)``.
    delay_fiber_beta2_s2_per_m, delay_fiber_beta3_s3_per_m : float or None
        Dispersion of delay fibre 2 (the measurement interferometer's), when
        it is not the reference's fibre (another batch or type); ``None``: the
        reference's. The end face then carries a chirp of its own.
    mode_hops : tuple of (float, float)
        Laser mode hops: ``(time s, optical frequency step Hz)`` each, seen by every path.
    reference_fading : tuple of (float, float, float)
        Polarisation fading of the reference beat: ``(centre s, width s, depth)`` each, a Gaussian dip of its
        amplitude down to ``depth``.
    hum : tuple of float
        Mains hum on the measurement channel: ``(mains Hz, amplitude of the fundamental, harmonics)``, the
        ``h``-th harmonic ``1/h`` of the fundamental.
    flicker_rms : float
        RMS of a 1/f floor on the measurement channel (detector units).
    channel_skew_s : float
        The measurement channel sampled this much later than the reference (s).
    measurement_lowpass : tuple of float
        ``(order, cutoff Hz)``: a causal Butterworth low-pass (an anti-alias filter) on the measurement channel.
    """

    envelope: tuple[float, ...] = ()
    adc_bits: int | None = None
    adc_full_scale: float = 4.0
    video_phase: bool = False
    tau_ref_drift_per_s: float = 0.0
    laser_linewidth_hz: float = 0.0
    delay_fiber_beta2_s2_per_m: float | None = None
    delay_fiber_beta3_s3_per_m: float | None = None
    mode_hops: tuple[tuple[float, float], ...] = ()
    reference_fading: tuple[tuple[float, float, float], ...] = ()
    hum: tuple[float, ...] = ()
    flicker_rms: float = 0.0
    channel_skew_s: float = 0.0
    measurement_lowpass: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "envelope", tuple(float(c) for c in self.envelope))
        for name, width in (("mode_hops", 2), ("reference_fading", 3)):
            rows = tuple(tuple(float(v) for v in row) for row in getattr(self, name))
            _require(all(len(row) == width for row in rows), f"imperfections.{name}: rows of {width} numbers")
            object.__setattr__(self, name, rows)
        object.__setattr__(self, "hum", tuple(float(v) for v in self.hum))
        object.__setattr__(self, "measurement_lowpass", tuple(float(v) for v in self.measurement_lowpass))
        _require(len(self.hum) in (0, 3), "imperfections.hum is [mains Hz, amplitude, harmonics]")
        _require(len(self.measurement_lowpass) in (0, 2), "imperfections.measurement_lowpass is [order, cutoff Hz]")
        _require(all(w > 0 and 0 <= d <= 1 for _, w, d in self.reference_fading),
                 "imperfections.reference_fading: widths > 0 s and depths in 0..1")
        _require(self.flicker_rms >= 0, "imperfections.flicker_rms must be >= 0")
        _require(self.channel_skew_s >= 0, "imperfections.channel_skew_s is the measurement's lag: >= 0 (s)")
        _require(self.adc_bits is None or 2 <= int(self.adc_bits) <= 32, "imperfections.adc_bits must be 2..32")
        _require(self.adc_full_scale > 0, "imperfections.adc_full_scale must be positive")
        _require(self.laser_linewidth_hz >= 0, "imperfections.laser_linewidth_hz must be >= 0 (Hz)")


@dataclass(frozen=True)
class Scene:
    """A complete simulated capture: sweep, DAQ rate, reference, reflectors.

    Parameters
    ----------
    name : str
        Label used in reports.
    sweep : Sweep
    fs_hz : float
        DAQ sampling rate of both channels (Hz).
    reference : Reference
    reflectors : tuple of Reflector
        Measurement-interferometer reflections. Targets need an ``end-face``
        reflector: their light travels the whole delay fibre 2 first.
    noise : Noise
    imperfections : Imperfections
    dtype : {"float64", "float32"}
        Sample type of the simulated channels.
    """

    name: str
    sweep: Sweep
    fs_hz: float
    reference: Reference
    reflectors: tuple[Reflector, ...]
    noise: Noise = field(default_factory=Noise)
    imperfections: Imperfections = field(default_factory=Imperfections)
    dtype: str = "float64"

    def __post_init__(self) -> None:
        object.__setattr__(self, "reflectors", tuple(self.reflectors))
        _require(self.fs_hz > 0, "fs_hz must be positive (Hz)")
        _require(self.dtype in ("float64", "float32"), "dtype must be 'float64' or 'float32'")
        kinds = [r.kind for r in self.reflectors]
        _require(kinds.count("end-face") <= 1, "a scene has at most one end-face reflector")
        _require("target" not in kinds or "end-face" in kinds,
                 "targets sit behind the fibre end face: declare an 'end-face' reflector")
        if "end-face" in kinds:
            fib = self.end_face.range_m
            for r in self.reflectors:
                _require(r.kind not in ("leakage", "port") or r.range_m < fib,
                         f"the {r.kind} reflection must lie nearer than the end face ({fib} m)")
        top = max((self.total_range_m(r) for r in self.reflectors), default=0.0)
        _require(top < self.reference.max_range_m,
                 f"a reflector at {top:.4g} m lies beyond the unambiguous range "
                 f"c*tau_ref/2 = {self.reference.max_range_m:.4g} m: lengthen the reference")
        beat_hz = self.reference.tau_ref_s * self.max_speed_hz_per_s
        _require(beat_hz < self.fs_hz / 2,
                 f"the reference beat reaches {beat_hz:.4g} Hz, above the Nyquist frequency "
                 f"{self.fs_hz / 2:.4g} Hz: raise fs_hz or shorten the reference")

    # -- derived quantities (the scene's truth) ------------------------------------
    @property
    def n_samples(self) -> int:
        """Samples of each simulated channel: the whole record at ``fs_hz``."""
        return int(round(self.sweep.record_s * self.fs_hz))

    @property
    def max_speed_hz_per_s(self) -> float:
        """Largest sweep speed ``|d nu / dt|`` while the laser is lit (Hz/s), on a fine grid of the record."""
        import numpy as np

        t = np.linspace(0.0, self.sweep.record_s, 2049 * self.sweep.count)
        speed = np.abs(self.sweep.speed(t))
        lit = self.sweep.lit(t)
        return float(np.max(speed if lit is None else speed * lit))     # a blanked fly-back beats nowhere

    @property
    def end_face(self) -> Reflector:
        """The end-face reflector (:class:`InputError` if the scene has none)."""
        for r in self.reflectors:
            if r.kind == "end-face":
                return r
        raise InputError("the scene has no end-face reflector")

    @property
    def targets(self) -> tuple[Reflector, ...]:
        """The target reflectors, in declaration order."""
        return tuple(r for r in self.reflectors if r.kind == "target")

    def total_range_m(self, reflector: Reflector) -> float:
        """Range of a reflector on the reference-resampled axis (m)."""
        if reflector.kind == "target":
            return self.end_face.range_m + reflector.range_m
        return reflector.range_m

    @property
    def coefficient(self) -> float:
        """Modulation coefficient ``k`` (:func:`calib.core.physics.coefficient`); positive for an up-sweep with
        ``beta2 > 0``."""
        ref = self.reference
        return physics.coefficient(ref.beta2_s2_per_m, ref.vg_m_per_s, ref.tau_ref_s, sign=self.sweep.sign)

    @property
    def coefficient2(self) -> float:
        """Second coefficient ``k2`` (:func:`calib.core.physics.coefficient2`), the same for either sweep direction.

        Negligible unless the scene declares a large ``beta3`` (its phase over
        the record is ``pi r k2 N**3``).
        """
        ref = self.reference
        return physics.coefficient2(ref.beta2_s2_per_m, ref.beta3_s3_per_m, ref.vg_m_per_s, ref.tau_ref_s)

    @property
    def resampled_length(self) -> int:
        """Expected number of reference-resampled samples, ``|Phi_ref(T)| / pi``."""
        import numpy as np

        dw = 2 * np.pi * cast(float, self.sweep._one_offset(self.sweep.duration_s))   # a float at a float time
        ref = self.reference
        phi = ref.opd_m * (dw / ref.vg_m_per_s + ref.beta2_s2_per_m * dw**2 / 2 + ref.beta3_s3_per_m * dw**3 / 6)
        return int(abs(phi) / np.pi) + 1

    @property
    def resolution_m(self) -> float:
        """Range resolution ``c / (2 B)`` (m)."""
        return C_M_PER_S / (2 * self.sweep.bandwidth_hz)

    def truth(self) -> dict[str, Any]:
        """The numbers a calibration of this scene should recover."""
        out = {
            "scene": self.name,
            "coefficient": self.coefficient,
            "coefficient2": self.coefficient2,
            "tau_ref_s": self.reference.tau_ref_s,
            "bandwidth_hz": self.sweep.bandwidth_hz,
            "resolution_m": self.resolution_m,
            "rectangular_fwhm_m": RECTANGULAR_FWHM_BINS * self.resolution_m,
        }
        if any(r.kind == "end-face" for r in self.reflectors):
            out["fiber_range_m"] = self.end_face.range_m
        out["target_air_ranges_m"] = [t.range_m for t in self.targets]
        if self.sweep.count > 1:
            out["sweeps"] = self.sweep_truths()
        return out

    def sweep_truths(self) -> list[dict[str, Any]]:
        """Each sweep of the record: its start and end times, direction, and the reference delay and
        coefficients at its own start frequency (a triangle's mirrored sweeps start at ``nu0 +/- B``, where
        the group delay is ``tau_ref + x_ref (beta2 dw + beta3 dw**2 / 2)`` and ``beta2`` is ``beta2 + beta3 dw``)."""
        import math

        ref, sweep = self.reference, self.sweep
        dw_top = 2 * math.pi * float(sweep._one_offset(sweep.duration_s))
        out = []
        for i, start in enumerate(sweep.starts_s()):
            mirrored = sweep.shape == "triangle" and i % 2 == 1
            dw = dw_top if mirrored else 0.0
            tau = ref.tau_ref_s + ref.opd_m * (ref.beta2_s2_per_m * dw + ref.beta3_s3_per_m * dw * dw / 2)
            beta2 = ref.beta2_s2_per_m + ref.beta3_s3_per_m * dw
            vg = ref.opd_m / tau
            sign = -sweep.sign if mirrored else sweep.sign
            out.append({"start_s": start, "stop_s": start + sweep.duration_s,
                        "direction": "up" if sign > 0 else "down", "tau_start_s": tau,
                        "coefficient": physics.coefficient(beta2, vg, tau, sign=sign),
                        "coefficient2": physics.coefficient2(beta2, ref.beta3_s3_per_m, vg, tau)})
        return out

    def replace(self, **changes: Any) -> Scene:
        """A copy with the given fields changed (:func:`dataclasses.replace`)."""
        return dataclasses.replace(self, **changes)

    def with_overrides(self, *, measurement_snr_db: float | None = None, reference_snr_db: float | None = None,
                       target_air_range_m: float | None = None) -> Scene:
        """The scene with the noise levels and the (first) target's air range replaced where given."""
        scene = self
        if measurement_snr_db is not None or reference_snr_db is not None:
            noise = scene.noise
            scene = scene.replace(noise=Noise(
                reference_snr_db=reference_snr_db if reference_snr_db is not None else noise.reference_snr_db,
                measurement_snr_db=measurement_snr_db if measurement_snr_db is not None else noise.measurement_snr_db))
        if target_air_range_m is not None:
            targets = [i for i, r in enumerate(scene.reflectors) if r.kind == "target"]
            if not targets:
                raise InputError("cannot set the target's air range: the scene has no target")
            reflectors = list(scene.reflectors)
            reflectors[targets[0]] = dataclasses.replace(reflectors[targets[0]], range_m=target_air_range_m)
            scene = scene.replace(reflectors=tuple(reflectors))
        return scene


def _polyval(coeffs: Sequence[float], t: float | np.ndarray) -> float | np.ndarray:
    out = 0.0 * t + coeffs[-1]
    for c in reversed(coeffs[:-1]):
        out = out * t + c
    return out


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise InputError(message)


# -- loading -------------------------------------------------------------------------

PRESETS = ("paper-table1", "paper-experiment", "realistic")


def preset(name: str) -> Scene:
    """A named scene (``paper-table1``, ``paper-experiment``, ``realistic``; docs/model.md, sections 5 and 7)."""
    if name not in PRESETS:
        raise InputError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)} or give a .toml file")
    text = resources.files(__package__).joinpath("presets", f"{name}.toml").read_text()
    return scene_from_dict(tomllib.loads(text), source=f"preset {name}")


def load_scene(spec: str | Path) -> Scene:
    """A preset name or the path of a TOML scene file."""
    if str(spec) in PRESETS:
        return preset(str(spec))
    path = Path(spec)
    if not path.exists():
        raise InputError(f"scene {str(spec)!r} is neither a preset ({', '.join(PRESETS)}) nor an existing file")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a valid TOML scene ({exc})") from None
    return scene_from_dict(data, source=str(path))


def scene_from_dict(data: dict[str, Any], *, source: str = "scene") -> Scene:
    """Build a :class:`Scene` from nested plain data (the TOML layout)."""
    data = dict(data)
    try:
        sweep = data.pop("sweep")
        reference = data.pop("reference")
        reflectors = data.pop("reflectors", [])
        noise = data.pop("noise", {})
        imperfections = data.pop("imperfections", {})
        data.pop("notes", None)
        return Scene(
            name=data.pop("name", source),
            sweep=_build(Sweep, sweep, "sweep"),
            reference=_build(Reference, _with_fibre(reference), "reference"),
            reflectors=tuple(_build(Reflector, r, "reflectors") for r in reflectors),
            noise=_build(Noise, noise, "noise"),
            imperfections=_build(Imperfections, imperfections, "imperfections"),
            **_check_keys(Scene, data, "scene"),
        )
    except KeyError as exc:
        raise InputError(f"{source}: missing table or key {exc}") from None
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None


def _with_fibre(table: Any) -> Any:
    """A ``[reference]`` table with the dispersion of its ``fiber`` (the table's nominal) where it gives none."""
    if not isinstance(table, dict) or table.get("fiber") is None:
        return table
    f = fibre(str(table["fiber"]))
    return {"beta2_s2_per_m": f.beta2_s2_per_m, "beta3_s3_per_m": f.beta3_s3_per_m, **table}


def _check_keys(cls: type, table: dict, where: str) -> dict:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(table) - names
    if unknown:
        raise InputError(f"[{where}] has unknown key(s) {sorted(unknown)}; known: {sorted(names)}")
    return table


def _build(cls: type[_D], table: Any, where: str) -> _D:
    if not isinstance(table, dict):
        raise InputError(f"[{where}] must be a table")
    try:
        return cls(**_check_keys(cls, table, where))
    except TypeError as exc:
        raise InputError(f"[{where}]: {exc}") from None
