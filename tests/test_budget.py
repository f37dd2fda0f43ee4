"""The GUM budget (calib.core.budget): its arithmetic in closed form, and that it is the result's stated std,
contribution by contribution, on captures built with plain numpy (tests/realistic.py)."""

import math
import sys
from pathlib import Path

import numpy as np
import pytest

import calib
from calib.core.budget import Contribution, budget, combined, effective_dof, with_contribution
from calib.pipeline.uncertainty import PROCESSING_FLOOR
from tests.conftest import small_table1

sys.path.insert(0, str(Path(__file__).parent))
from realistic import Instrument, build  # noqa: E402


def test_welch_satterthwaite_in_closed_form():
    """u_1 = 3 m (4 dof) and u(x_2) = 2 s (infinite, a type B bound) through c = 2 m/s: u_c = sqrt(9 + 16) = 5 and
    nu_eff = u_c**4 / (81 / 4); every contribution infinite: infinite (None in the record); U = 2 u_c."""
    rows = [Contribution("a", 3.0, kind="A", dof=4), Contribution("b", 2.0, "s", 2.0)]
    assert combined(rows) == pytest.approx(5.0, rel=1e-15)
    assert effective_dof(rows) == pytest.approx(625.0 / (81.0 / 4), rel=1e-15)
    record = budget(rows)
    assert record["expanded_m"] == pytest.approx(2 * 5.0, rel=1e-15)
    assert [r["name"] for r in record["contributions"]] == ["b", "a"]         # largest first
    assert record["contributions"][0]["sensitivity_unit"] == "m/s"
    assert sum(r["share"] for r in record["contributions"]) == pytest.approx(1.0, rel=1e-15)
    assert budget([Contribution("c", 1.0)])["dof_effective"] is None
    more = with_contribution(record, Contribution("d", 6.0))
    assert more["combined_m"] == pytest.approx(math.sqrt(61.0), rel=1e-15)
    assert more["dof_effective"] == pytest.approx(61.0 ** 2 / (81.0 / 4), rel=1e-15)


@pytest.fixture(scope="module")
def smf_capture():
    inst = Instrument(target_snr_db=10.0, beta3_s3_per_m=1.3e-40)
    return inst, build(inst, rng=2)


@pytest.mark.parametrize("options", [{}, dict(fiber="G.652"), dict(order=1, reference_delay_std_s=3e-15),
                                     dict(order=1, criterion="fwhm"), dict(clock="end-face")],
                         ids=["default", "fibre", "tau_ref", "fwhm", "end-face"])
def test_the_budget_is_the_stated_std(smf_capture, options):
    """The combined standard uncertainty is the result's ``distance_std_m`` (to rounding), and the white noise
    with what the choice of order adds is its statistical part; the tau_ref row is ``distance / tau_ref`` times
    the std given; the FWHM criterion's replicates give finite degrees of freedom."""
    inst, capture = smf_capture
    r = calib.calibrate(capture, **options)
    b = r.uncertainty_budget
    assert b["combined_m"] == pytest.approx(r.distance_std_m, rel=1e-12, abs=0)
    assert b["expanded_m"] == pytest.approx(2 * r.distance_std_m, rel=1e-12, abs=0)
    names = {row["name"]: row for row in b["contributions"]}
    noise = next(row for name, row in names.items() if name.startswith("white noise"))
    order = [row for name, row in names.items() if name.startswith(("model order", "fibre"))]
    stat = math.hypot(noise["u_m"], *(row["u_m"] for row in order))
    assert stat == pytest.approx(r.distance_std_stat_m, rel=1e-9, abs=0)
    if "reference_delay_std_s" in options:
        row = names["reference delay tau_ref (--reference-delay-std)"]
        assert row["sensitivity"] == pytest.approx(r.distance_m / capture.reference_delay_s, rel=1e-12, abs=0)
        assert row["u_m"] == pytest.approx(r.distance_m * 3e-15 / capture.reference_delay_s, rel=1e-9, abs=0)
    if options.get("criterion") == "fwhm":
        assert noise["dof"] == 23 and b["dof_effective"] is not None and b["dof_effective"] >= 23
    if "fiber" in options:
        assert order and order[0]["name"].startswith("fibre G.652")
    assert "uncertainty budget (GUM)" in r.summary() and "expanded U" in r.summary()


@pytest.mark.parametrize("clock", ["auto", "synthetic"])
def test_a_skew_tolerance_covers_the_skew_it_is_the_tolerance_of(clock):
    """A noise-free capture whose measurement channel lags the reference by 0.2 us, calibrated as if it did not
    (the skew unknown) with a tolerance of 0.2 us. The budget's skew row, measured by calibrating once more with
    the skew moved by the tolerance, is the shift the skew made (to 10 %, against the same capture without
    skew): ~3 nm on the end-face clock (auto's choice: the coefficient absorbs most of the chirp), ~190 nm on
    a forced synthetic clock, whose end face carries the chirp too (its test flags that clock, status
    ``clock``). Without the tolerance the synthetic clock's error is many of its stds: one capture cannot see a
    skew, the budget must carry it."""
    inst = Instrument()
    clean = calib.calibrate(build(inst, rng=0), order=1, clock=clock)
    capture = build(inst.with_(skew_s=2e-7), rng=0)
    bare = calib.calibrate(capture, order=1, clock=clock)
    shift = bare.distance_m - clean.distance_m
    covered = calib.calibrate(capture, order=1, clock=clock, channel_skew_std_s=2e-7)
    row = next(r for r in covered.uncertainty_budget["contributions"] if r["name"].startswith("channel skew"))
    assert row["u_m"] == pytest.approx(abs(shift), rel=0.1, abs=0)
    assert abs(covered.distance_m - inst.distance_m) < 2 * covered.distance_std_m
    assert covered.uncertainty_budget["combined_m"] == pytest.approx(covered.distance_std_m, rel=1e-12, abs=0)
    if clock == "synthetic":
        assert abs(bare.distance_m - inst.distance_m) > 10 * bare.distance_std_m
        assert covered.status is calib.Status.CLOCK
    else:
        assert covered.success and covered.clock == "end-face"
    with pytest.raises(calib.InputError, match="channel_skew_std_s"):
        calib.calibrate(capture, channel_skew_std_s=-1e-9)
    assert np.isfinite(row["sensitivity"])


def _noise_free(kind):
    """A noise-free capture and its target's distance, from one of three builders: this tool's simulator,
    tests/realistic.py, and tests/test_sweeps.py's plain-numpy sweep (a delay fibre unlike the reference: the
    end-face clock)."""
    from cases import IMPERFECTIONS
    from realistic import build

    from tests.test_sweeps import BETA2, numpy_triangle

    if kind == "simulator":
        capture = calib.simulate(small_table1().with_overrides(measurement_snr_db=300.0, reference_snr_db=300.0),
                                 rng=1)
        return capture, capture.metadata["truth"]["target_air_ranges_m"][0]
    if kind.startswith("realistic"):
        case = next(c for c in IMPERFECTIONS if c.name.startswith(kind.partition(": ")[2]))
        return build(case.instrument, rng=1), case.instrument.distance_m
    changes = {"numpy": {}, "numpy, delay fibre +1 %": {"delay_beta2": 1.01 * BETA2},
               "numpy, no beta3": {"beta3": 0.0}, "numpy, 0.5 s sweep": {"duration": 0.5}}[kind]
    return numpy_triangle(1, snr_db=None, reference_noise=0.0, **changes), 6.5


@pytest.mark.parametrize("kind", ["simulator", "realistic: clean, noise-free",
                                  "realistic: standard fibre's beta3, down-sweep", "numpy",
                                  "numpy, delay fibre +1 %", "numpy, no beta3", "numpy, 0.5 s sweep"])
def test_the_processing_floor_is_in_the_stated_std(kind):
    """The processing has a floor (interpolation at the reference's crossings, the band's edges, the step):
    on a capture without noise the distance is off by that much. The stated std carries it: the noise
    estimate reads the processed spectrum's floor next to the target, which on a noise-free capture is the
    processing's own residue. Measured on noise-free captures of three builders: within 3 sigma, no slack,
    and the std no larger than tens of nanometres (a floor, not a refusal to say)."""
    capture, truth = _noise_free(kind)
    result = calib.calibrate(capture)
    assert result.success, result.message
    error = result.distance_m - truth
    assert abs(error) < 3 * result.distance_std_m, (error, result.distance_std_m)
    assert result.distance_std_m < 25e-9
    rows = {row["name"]: row for row in result.uncertainty_budget["contributions"]}
    noise = next(row for name, row in rows.items() if name.startswith("white noise"))
    assert rows[PROCESSING_FLOOR]["u_m"] > 10 * noise["u_m"]     # the floor states it, not the (absent) noise
    assert result.uncertainty_budget["combined_m"] == pytest.approx(result.distance_std_m, rel=1e-12)


def test_a_noisy_capture_has_no_processing_floor_in_its_budget():
    """At 20 dB per sample the measured noise is all: the floor's row is absent (share 0)."""
    result = calib.calibrate(calib.simulate(small_table1().with_overrides(measurement_snr_db=20.0), rng=1), order=1)
    names = [row["name"] for row in result.uncertainty_budget["contributions"]]
    assert PROCESSING_FLOOR not in names and any(name.startswith("white noise") for name in names)
