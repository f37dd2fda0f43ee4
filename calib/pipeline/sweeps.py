"""The sweeps of a record, found from its reference.

A DAQ record may hold several sweeps (docs/model.md, section 8): a triangle
(up, down, up, ... over one band, joined by turns where the sweep speed passes
through zero) or a sawtooth (every sweep in one direction, from one start
frequency, with the laser blanked during the fly-back between them). The
reference tells them apart from a single sweep: its band-limited beat
(:func:`calib.pipeline.reference.blocked_band_signal`) vanishes at a turn, where its
frequency falls through zero, and in a fly-back, where there is no light. The
raw reference then tells the two apart: at a turn the beat is there at a low
frequency; in a fly-back only noise is. Each sweep (:class:`Span`) carries its stretch of the reference
phase, its direction and where it starts in the first sweep's frame: what
:mod:`calib.calibration.records` calibrates them with.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from calib.core.capture import Capture
from calib.core.errors import InputError
from calib.dsp.bands import BandSignal

from .reference import (
    EDGE_GRID,
    PHASE_OVERSAMPLE,
    ClockPhase,
    band_phase,
    beat_band,
    beat_runs,
    before_hop,
    blocked_band_signal,
    bridge_fades,
    clock_from_band,
    fade_bridge,
    flat_top,
    half_cycles_since,
    is_dark,
    is_lit,
    light_onset,
    phase_floor,
    phase_steps,
    sweep_start,
)

MIN_RUN_FRACTION = 0.01
"""A stretch of beat shorter than this fraction of the record is no sweep (a glitch in a turn or a fly-back)."""


FULL_SWEEP = 0.9
"""A sweep of fewer half cycles than this fraction of the longest one is partial (or broken by a dropout)."""


@dataclass(frozen=True)
class Span:
    """One sweep of a record.

    Attributes
    ----------
    start, stop : int
        Raw samples ``[start, stop)`` of its capture.
    direction : int
        +1: the first sweep's direction; -1: reversed (a triangle's return).
    frame_start : float
        ``N``: reference half cycles from the first sweep's start (in the
        first sweep's frame) to this sweep's first sample.
    after : str
        What separates it from the sweep before: ``""`` (the first), ``"turn"`` or ``"fly-back"``.
    clock : ClockPhase
        Its stretch of the reference phase (grid offset 0 at ``start``).
    """

    start: int
    stop: int
    direction: int
    frame_start: float
    after: str
    clock: ClockPhase = field(repr=False)

    def record(self, fs: float) -> dict[str, Any]:
        """The span as JSON-ready data: its times (s) at sampling rate ``fs``, its direction, what precedes it,
        and its frame start."""
        return {"start_s": self.start / fs, "stop_s": self.stop / fs,
                "direction": "same" if self.direction > 0 else "reversed", "after": self.after or None,
                "frame_start_half_cycles": self.frame_start}


@dataclass(frozen=True)
class SweepLayout:
    """The sweeps :func:`find_sweeps` found, and what it left out."""

    spans: tuple[Span, ...]
    fs: float
    shape: str
    dropped: str = ""

    def __len__(self) -> int:
        return len(self.spans)

    def describe(self) -> str:
        """One line: the number of sweeps, the shape, each sweep's times, and what was left out."""
        times = ", ".join(f"{s.start / self.fs:.6g}-{s.stop / self.fs:.6g} s" for s in self.spans)
        return f"{len(self.spans)} sweep(s) ({self.shape}): {times}" + (f"; {self.dropped}" if self.dropped else "")


def find_sweeps(capture: Capture, *, oversample: int = PHASE_OVERSAMPLE) -> SweepLayout:
    """The sweeps of ``capture`` from its reference: where the band-limited beat is present, and what lies
    between (a turn or a fly-back).

    Raises
    ------
    InputError
        No beat; a partial first sweep (the frame of the others has no
        origin); stretches of unequal length (a dropout, not sweeps).
    """
    reference = capture.reference
    fs = capture.fs
    lo, hi = beat_band(reference)
    band = blocked_band_signal(reference, lo, hi, oversample=oversample)
    amplitude = np.abs(band.values)
    starts, stops = beat_runs(amplitude)
    if starts.size == 0:
        raise InputError("the reference beat is missing: no usable clock")
    keep = (stops - starts) >= MIN_RUN_FRACTION * amplitude.size
    starts, stops = starts[keep], stops[keep]
    band_hz = (lo * fs, hi * fs)
    if starts.size <= 1:      # one sweep: the whole record, trimmed (or refused) as a single capture's clock
        clock = clock_from_band(band, lo, hi, fs, reference, measurement=capture.measurement)
        return SweepLayout(spans=(Span(0, reference.size, 1, 0.0, "", clock),), fs=fs, shape="single")
    runs = [(int(a), int(b)) for a, b in zip(starts, stops)]
    kinds = [_boundary(reference, band, runs[i][1], runs[i + 1][0], capture.measurement)
             for i in range(len(runs) - 1)]
    if set(kinds) <= {"fade", "step"}:  # the light stayed on: one sweep, its fades bridged (or refused)
        clock = clock_from_band(band, lo, hi, fs, reference, measurement=capture.measurement)
        return SweepLayout(spans=(Span(0, reference.size, 1, 0.0, "", clock),), fs=fs, shape="single")
    runs, kinds, fades = _join(runs, kinds)
    cuts = _cuts(reference, band, runs, kinds)
    spans = _spans(reference, band, runs, kinds, cuts, band_hz,
                   fades=_fade_bridges(band, fades, hi - lo), fs=fs, measurement=capture.measurement)
    turns = [runs[i + 1][0] - runs[i][1] if kind == "turn" else 0 for i, kind in enumerate(kinds)]
    spans, dropped = _before_hops(spans, band.spacing, fs, reference.size, turns)
    if len(spans) == 1:
        return SweepLayout(spans=tuple(spans), fs=fs, shape="single", dropped=dropped)
    kinds = kinds[:len(spans) - 1]
    lengths = np.array([_half_cycles(s) for s in spans])
    longest = lengths.max()
    if lengths[0] < FULL_SWEEP * longest:
        raise InputError(f"the reference beat breaks at {spans[0].stop / fs:.6g} s into stretches of unequal length "
                         f"(the first holds {lengths[0]:,.0f} reference half cycles, the longest {longest:,.0f}): "
                         "either the record starts inside a sweep (the others then have no common start frequency "
                         "to refer to: trigger the DAQ at a sweep start, or crop the record there) or the beat drops "
                         "out inside one (crop the capture around the dropout or repair the reference channel)")
    if lengths[-1] < FULL_SWEEP * longest:
        dropped = "; ".join(filter(None, (dropped, f"the last sweep is partial ({lengths[-1]:,.0f} of "
                                                   f"{longest:,.0f} half cycles) and left out")))
        spans, lengths, kinds = spans[:-1], lengths[:-1], kinds[:-1]
    short = [i for i, n in enumerate(lengths) if n < FULL_SWEEP * longest]
    if short:
        i = short[0]
        raise InputError(f"the reference beat drops out inside a sweep: the stretch at {spans[i].start / fs:.6g}-"
                         f"{spans[i].stop / fs:.6g} s holds {lengths[i]:,.0f} half cycles, the longest "
                         f"{longest:,.0f}: not sweeps of one laser; crop the capture around the dropout or repair "
                         "the reference channel")
    shape = ("triangle" if set(kinds) == {"turn"} else "sawtooth" if set(kinds) == {"fly-back"} else "mixed") \
        if kinds else "single"
    return SweepLayout(spans=tuple(spans), fs=fs, shape=shape, dropped=dropped)


def _boundary(reference: np.ndarray, band: BandSignal, end: int, start: int,
              measurement: np.ndarray | None = None) -> str:
    """A turn (the beat still there at a low frequency), a fly-back (no light) or a fade (the reference dark,
    the measurement channel lit: one interferometer's polarisation, :func:`calib.pipeline.reference.bridge_phase`)
    between grid points; or a step of the phase (a mode hop: the band signal's two sides cancel for the band
    filter's transient): a break no longer than two transients (:data:`calib.pipeline.reference.EDGE_GRID` each),
    which no turn or fly-back can be, the beat never having left the band."""
    if start - end <= 2 * EDGE_GRID:
        return "step"
    lo, hi = int((end + EDGE_GRID) * band.spacing), int((start - EDGE_GRID) * band.spacing)
    if hi - lo < 16:
        lo, hi = int(end * band.spacing), int(start * band.spacing)
    if is_lit(reference[lo:hi], band):
        return "turn"
    return "fly-back" if measurement is None or is_dark(measurement, slice(lo, hi)) else "fade"


def _join(runs: list[tuple[int, int]],
          kinds: list[str]) -> tuple[list[tuple[int, int]], list[str], list[tuple[int, int]]]:
    """The runs with those a step of the phase or a fade of the reference (:func:`_boundary`) separates joined
    (one sweep, whose phase the hop search reads, :func:`_before_hops`, and whose fades are bridged), the
    boundaries left, and the fades' grid ranges."""
    joined, between, fades = [runs[0]], [], []
    for kind, run in zip(kinds, runs[1:]):
        if kind in ("step", "fade"):
            if kind == "fade":
                fades.append((joined[-1][1], run[0]))
            joined[-1] = (joined[-1][0], run[1])
        else:
            joined.append(run)
            between.append(kind)
    return joined, between, fades


def _fade_bridges(band: BandSignal, fades: list[tuple[int, int]], bandwidth: float) -> list[tuple[int, int]]:
    """Of each fade's grid range, what must be bridged (:func:`calib.pipeline.reference.fade_bridge`, as a single
    capture's fades are; a fade the phase survives needs none)."""
    if not fades:
        return []
    amplitude = np.abs(band.values)
    floor = phase_floor(amplitude, band.spacing * bandwidth)
    return [b for b in (fade_bridge(amplitude, floor, lo, hi) for lo, hi in fades) if b is not None]


def _before_hops(spans: list[Span], spacing: float, fs: float, size: int,
                 turns: list[int]) -> tuple[list[Span], str]:
    """The sweeps before the first mode hop (:func:`calib.pipeline.reference.phase_steps` on each sweep's phase),
    and what was left out. After a hop the laser's optical frequency is not the one it had (a hop is seen only
    as its step modulo whole turns), so no later sweep shares the first one's frame: they are left out. A hop in
    the first sweep leaves that sweep's part before it, as a single capture's clock
    (:func:`calib.pipeline.reference.before_hop`). ``size``: the record's raw samples; ``turns``: per boundary,
    the grid points a turn keeps the beat out of its band (0: no turn). Within that much of a turn the sweep
    decelerates into it, and a jump in its acceleration (a drive that turns it abruptly) shifts the band
    filter's phase as a step would: the search leaves those ends out (a hop there is not seen)."""
    for i, span in enumerate(spans):
        clock = span.clock
        head = turns[i - 1] if i > 0 and i - 1 < len(turns) else 0
        tail = turns[i] if i < len(turns) else 0
        inner = clock.phase[head:clock.phase.size - tail]
        bridged = [(int(b["first"]) - head, int(b["stop"]) - head) for b in clock.bridges]
        steps = [(at + head, step, sigmas) for at, step, sigmas in
                 phase_steps(inner, bridged=bridged, flat=flat_top(clock.band_hz, fs, spacing))] if inner.size else []
        if not steps:
            continue
        at = span.start / fs + (clock.offset + steps[0][0]) * spacing / fs
        later = f" and the {len(spans) - i - 1} after it" if i + 1 < len(spans) else ""
        if i == 0:
            phase, hops = before_hop(clock.phase, steps, spacing, fs, clock.offset)
            first = replace(span, clock=replace(clock, phase=phase, hops=hops,
                                                bridges=tuple(b for b in clock.bridges if b["stop"] <= phase.size)),
                            stop=min(span.stop, span.start + int(round((clock.offset + phase.size) * spacing))))
            return [first], (f"a mode hop at {at:.6g} s inside the first sweep: {hops[0]['note']}; the sweeps after "
                            "it are left out (after a hop the laser's frequency is not the one it had)"
                            if len(spans) > 1 else "")
        note = (f"a mode hop at {at:.6g} s ({steps[0][2]:.1f} sigma): sweep {i + 1}{later} left out (after a "
                "hop the laser's frequency is not the one it had, so no later sweep shares the first one's frame)")
        kept = spans[:i]
        if i == 1:      # one sweep is left: calibrated as a single capture's, whose hops say this
            hop = dict(time_s=at, step_rad=steps[0][1], sigmas=steps[0][2],
                       kept_fraction=float(kept[0].clock.phase.size * spacing / size), note=note)
            kept = [replace(kept[0], clock=replace(kept[0].clock, hops=(hop,)))]
        return kept, note
    return spans, ""


def _cuts(reference: np.ndarray, band: BandSignal, runs: list[tuple[int, int]],
          kinds: list[str]) -> list[tuple[float, ...]]:
    """Per boundary: the raw sample where the sweep before ends and the one (on the grid) where the next
    starts; after a fly-back also the raw sample where the light came back (the next sweep's frame origin)."""
    cuts: list[tuple[float, ...]] = []
    for i, kind in enumerate(kinds):
        end, start = runs[i][1], runs[i + 1][0]
        if kind == "turn":
            centre = _turning_point(reference, int(end * band.spacing), int(start * band.spacing))
            reach = max(centre - (end - EDGE_GRID) * band.spacing, (start + EDGE_GRID) * band.spacing - centre)
            begin = int(math.ceil((centre + reach) / band.spacing)) * band.spacing     # on the grid
            cuts.append((2 * centre - begin, begin))         # the end mirrors the start about the turning point
        else:
            onset = light_onset(reference, int(start * band.spacing), band.spacing)
            begin = int(math.ceil(onset / band.spacing) + EDGE_GRID) * band.spacing
            cuts.append((int((end - EDGE_GRID) * band.spacing), begin, onset))
    return cuts


def _turning_point(reference: np.ndarray, lo: int, hi: int) -> float:
    """Raw sample (to half a sample) about which the reference is even: where the sweep turns.

    Near the turn the beat is ``cos(Phi_max - a (t - t0)**2)``: ``x(t0 + j) x(t0 - j)`` adds up, which the
    self-convolution of the stretch shows at ``2 t0``.
    """
    import scipy.signal

    width = hi - lo
    first, last = max(0, lo - width), min(reference.size, hi + width)     # the turn and as much either side
    x = np.asarray(reference[first:last], dtype=np.float64)
    x = x - x.mean()
    folded = scipy.signal.fftconvolve(x, x)            # folded[m] = sum_j x[j] x[m - j]: centre first + m / 2
    candidates = slice(2 * (lo - first), 2 * (hi - first))                # centres inside the turn
    m = 2 * (lo - first) + int(np.argmax(folded[candidates]))
    return first + m / 2.0


def _spans(reference: np.ndarray, band: BandSignal, runs: list[tuple[int, int]], kinds: list[str],
           cuts: list[tuple[float, ...]], band_hz: tuple[float, float], *, fades: Sequence[tuple[int, int]] = (),
           fs: float = 1.0, measurement: np.ndarray | None = None) -> list[Span]:
    """Each sweep's raw stretch (on the band signal's grid), its direction and frame index, and its slice of
    the reference phase, the ``fades`` inside it (grid ranges, :func:`_fade_bridges`) bridged
    (:func:`calib.pipeline.reference.bridge_fades`)."""
    spacing = band.spacing
    spans: list[Span] = []
    phases: list[np.ndarray] = []          # each sweep's phase from its first grid point to its run's end
    firsts: list[int] = []
    anchors: list[tuple[int, float]] = []  # per sweep: an index into its phase and the frame index there
    for i, (run_start, run_stop) in enumerate(runs):
        frame_std = 0.0
        if i == 0:
            first, direction, frame = 0, 1, 0.0
        elif kinds[i - 1] == "turn":
            first = int(round(cuts[i - 1][1] / spacing))
            prev = spans[-1]
            at = cuts[i - 1][0] / spacing - firsts[-1]        # where the sweep before was cut: this start's mirror
            index, there = anchors[-1]
            advance = (np.interp(at, np.arange(phases[-1].size), phases[-1]) - phases[-1][index]) / math.pi
            direction, frame = -prev.direction, there + prev.direction * advance
        else:
            first = max(run_start, int(round(cuts[i - 1][1] / spacing)))
            direction = spans[-1].direction
            frame, frame_std = half_cycles_since(band, first, cuts[i - 1][2])       # from the light's return
        last = run_stop - 1 if i == len(cuts) else min(run_stop - 1, int(math.floor(cuts[i][0] / spacing)))
        phase = band_phase(band, first, run_stop)
        inside = [(a - first, b - first) for a, b in fades if first < a and b < run_stop]
        phase, bridged = bridge_fades(phase, inside, band, fs, reference, measurement,
                                      bandwidth=(band_hz[1] - band_hz[0]) / fs, first=first)
        if i == 0:      # trimmed where the beat fades in, as a single capture's clock is
            skip, before, before_std = sweep_start(reference, band, run_start, phase)
        else:           # its frame start is the span's; the uncertainty of where that begins is the clock's
            skip, before, before_std = 0, 0.0, frame_std
        stop = last + 1 - first
        bridges = tuple(dict(b, first=b["first"] - skip, stop=b["stop"] - skip) for b in bridged
                        if b["first"] >= skip and b["stop"] <= stop)
        clock = ClockPhase(phase=phase[skip:stop], spacing=spacing, band_hz=band_hz, offset=skip,
                           start_half_cycles=before, start_half_cycles_std=before_std, bridges=bridges)
        spans.append(Span(start=int(round(first * spacing)), stop=min(reference.size, int(round((last + 1) * spacing))),
                          direction=direction, frame_start=float(frame), after="" if i == 0 else kinds[i - 1],
                          clock=clock))
        phases.append(phase)
        firsts.append(first)
        # the first sweep's frame counts from its start: at its first present point, the half cycles before it
        anchors.append((skip, clock.start_half_cycles) if i == 0 else (0, float(frame)))
    return spans


def _half_cycles(span: Span) -> float:
    return float(abs(span.clock.phase[-1] - span.clock.phase[0]) / math.pi + span.clock.start_half_cycles)


def sweep_capture(capture: Capture, span: Span) -> Capture:
    """The part of ``capture`` one sweep spans, as a capture of its own (views of the channels)."""
    return replace(capture, reference=capture.reference[span.start:span.stop],
                   measurement=capture.measurement[span.start:span.stop],
                   metadata={**capture.metadata, "sweep": {"start": span.start, "stop": span.stop}})


def select(layout: SweepLayout, sweeps: str | int = "auto", sweep_index: int | None = None) -> SweepLayout:
    """The sweeps asked for: all (``"auto"``), the first ``N``, or the one at ``sweep_index``."""
    spans = layout.spans
    if sweep_index is not None:
        if not 0 <= sweep_index < len(spans):
            raise InputError(f"--sweep-index {sweep_index}: the record holds {layout.describe()}; "
                             f"give 0..{len(spans) - 1}")
        return replace(layout, spans=(spans[sweep_index],))
    if sweeps != "auto":
        count = int(sweeps)
        if count < 1 or count > len(spans):
            raise InputError(f"--sweeps {count}: the record holds {layout.describe()}")
        return replace(layout, spans=spans[:count])
    return layout
