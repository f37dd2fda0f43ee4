"""Joint calibration: one coefficient over the captures of one instrument, a distance each."""

import json
import math

import numpy as np
import pytest

import calib
from calib import InputError
from calib.cli.main import main
from calib.sim.scene import Noise, Reference

from conftest import small_table1


@pytest.fixture(scope="module")
def five():
    scene = small_table1(noise=Noise(measurement_snr_db=0.0))
    return scene, [calib.simulate(scene, rng=200 + i) for i in range(5)]


def test_the_coefficient_std_shrinks_as_one_over_root_m(five):
    scene, captures = five
    result = calib.calibrate_joint(captures, labels=[f"c{i}" for i in range(5)])
    assert result.success and result.order == 1
    # the model's own std, and with what the choice of order leaves open (each capture's, and the joint one's)
    for key, joint in (("coefficient_std_stat", result.coefficient_std_stat), ("coefficient_std", result.coefficient_std)):
        single = np.mean([s[key] for s in result.single])
        assert joint == pytest.approx(single / math.sqrt(5), rel=0.2, abs=0), key
    assert result.coefficient_std > 2 * result.coefficient_std_stat    # one coefficient chosen: the spread shows
    assert abs(result.coefficient - scene.coefficient) < 3 * result.coefficient_std
    truth = scene.truth()["target_air_ranges_m"][0]
    for record in result.captures:
        assert abs(record["distance_m"] - truth) < 3 * record["distance_std_m"], record
    # a distance at the shared coefficient is more precise than the capture's own calibration's
    alone = calib.calibrate(captures[0])
    assert result.captures[0]["distance_std_m"] < alone.distance_std_m


def test_two_instruments_are_refused(five, tmp_path, capsys):
    scene, captures = five
    other = scene.replace(reference=Reference(tau_ref_s=1.2 * scene.reference.tau_ref_s))
    with pytest.raises(InputError, match="different instruments share no coefficient"):
        calib.calibrate_joint([captures[0], calib.simulate(other, rng=1)], labels=["a", "b"])
    paths = [calib.save_capture(c, tmp_path / f"c{i}.npz") for i, c in enumerate(captures[:2])]
    odd = calib.save_capture(calib.simulate(other, rng=1), tmp_path / "odd.npz")
    assert main(["calibrate", "--joint", str(paths[0]), str(odd), "-q"]) == 2
    assert "different instruments" in capsys.readouterr().err
    assert main(["calibrate", str(paths[0]), "--joint", str(paths[1]), "--json", "-q"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["success"] and [c["file"] for c in record["captures"]] == [str(p) for p in paths]
    assert {"coefficient", "coefficient_std"} <= set(record)
    assert all({"distance_m", "distance_std_m", "fwhm_m"} <= set(c) for c in record["captures"])
