"""Scenes: presets carry the paper's check values; TOML loads; bad scenes say what to fix."""

import math

import pytest

import calib
from calib import InputError
from calib.core.physics import C_M_PER_S
from calib.sim.scene import load_scene, scene_from_dict


def test_table1_check_values(table1_scene):
    s = table1_scene
    assert s.reference.tau_ref_s == pytest.approx(3.33564e-7, rel=1e-5)
    assert s.coefficient == pytest.approx(2.2135e-11, rel=1e-4, abs=0)
    assert s.coefficient == pytest.approx(math.pi * 23e-27 * 2.0437e8 / (2 * s.reference.tau_ref_s), rel=1e-6, abs=0)
    assert s.sweep.bandwidth_hz == pytest.approx(1.376e12, rel=1e-3)
    assert s.resampled_length == pytest.approx(9.2e5, rel=0.01)
    assert s.reference.max_range_m == pytest.approx(50.0)
    assert s.total_range_m(s.targets[0]) == pytest.approx(16.5)
    assert s.n_samples == 16_000_000


def test_experiment_reading():
    s = calib.preset("paper-experiment")
    assert s.sweep.direction == "down"
    assert s.sweep.bandwidth_hz == pytest.approx(2.48e12, rel=1e-3)
    assert s.coefficient == pytest.approx(3.04e-12, rel=1e-6)       # as reported, positive
    assert C_M_PER_S * s.reference.tau_ref_s == pytest.approx(728.1, rel=1e-3)
    assert s.truth()["rectangular_fwhm_m"] == pytest.approx(73e-6, rel=0.01)
    assert s.reference.tau_ref_s * s.max_speed_hz_per_s < s.fs_hz / 2


def test_toml_file_round_trip(tmp_path):
    text = """
name = "mini"
fs_hz = 1e6
[sweep]
nu0_hz = 193e12
mu_hz_per_s = [5e11]
duration_s = 0.1
[reference]
tau_ref_s = 3e-7
[[reflectors]]
kind = "end-face"
range_m = 10.0
[[reflectors]]
kind = "target"
range_m = 3.0
amplitude = 0.5
[noise]
measurement_snr_db = 10.0
"""
    path = tmp_path / "mini.toml"
    path.write_text(text)
    scene = load_scene(path)
    assert scene.name == "mini" and scene.targets[0].amplitude == 0.5
    assert scene.noise.measurement_snr_db == 10.0
    assert scene.total_range_m(scene.targets[0]) == 13.0


@pytest.mark.parametrize("change, message", [
    (lambda d: d["sweep"].update(direction="sideways"), "direction"),
    (lambda d: d["reflectors"].pop(0), "end-face"),
    (lambda d: d["reflectors"][1].update(range_m=45.0), "unambiguous range"),
    (lambda d: d.update(fs_hz=3e5), "Nyquist"),
    (lambda d: d["reference"].update(tau_ref_s=-1.0), "positive"),
    (lambda d: d["sweep"].update(colour="red"), "unknown key"),
    (lambda d: d["reflectors"].append({"kind": "port", "range_m": 12.0}), "nearer than the end face"),
])
def test_bad_scenes_say_what_to_fix(change, message):
    data = {
        "fs_hz": 1e6,
        "sweep": {"nu0_hz": 193e12, "mu_hz_per_s": [6.3e11], "duration_s": 0.1},
        "reference": {"tau_ref_s": 100 / C_M_PER_S},
        "reflectors": [{"kind": "end-face", "range_m": 10.0}, {"kind": "target", "range_m": 6.5}],
    }
    change(data)
    with pytest.raises(InputError, match=message):
        scene_from_dict(data)


def test_unknown_preset():
    with pytest.raises(InputError, match="neither a preset"):
        load_scene("paper-table2")
