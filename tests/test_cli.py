"""Command line: JSON on stdout and nothing else, exit 2 with one line for bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest

import calib
from calib.cli.main import main

REQUIRED = {"coefficient", "distance_m", "fwhm_m", "reference_fwhm_m", "uncompensated_distance_m",
            "uncompensated_fwhm_m", "fiber_range_m", "nfev", "elapsed_s", "method", "success",
            "coefficient_std", "distance_std_m"}


def run(*args):
    return subprocess.run([sys.executable, "-m", "calib", *args], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def capture_file(tmp_path_factory, small_capture):
    path = tmp_path_factory.mktemp("cli") / "capture.npz"
    calib.save_capture(small_capture, path)
    return path


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("scene") / "small.toml"
    text = calib.sim.scene.resources.files("calib.sim").joinpath("presets", "paper-table1.toml").read_text()
    path.write_text(text.replace("fs_hz = 8.0e6", "fs_hz = 1.0e6"))
    return path


def test_calibrate_json(capture_file):
    proc = run("calibrate", str(capture_file), "--json", "--points", "5")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.strip().splitlines()
    assert len(lines) == 1
    record = json.loads(lines[0])
    assert REQUIRED <= set(record)
    assert abs(record["distance_m"] - 6.5) < 1e-6 and record["success"] is True
    assert "NaN" not in proc.stdout


@pytest.mark.parametrize("args, status", [
    (["--method", "nlopt", "--algorithm", "LN_COBYLA"], "converged"),
    (["--method", "optimistix", "--solver", "golden", "--bounds", "1e-11", "4e-11"], "converged"),
    # 60 steps of 16 walkers are fewer than 50 autocorrelation times: a status, exit 1, and still a result
    (["--method", "emcee", "--walkers", "16", "--steps", "60", "--bounds", "1e-11", "4e-11"], "chain_short"),
])
def test_calibrate_any_method_json(capture_file, args, status):
    proc = run("calibrate", str(capture_file), "--json", *args)
    assert proc.returncode == (0 if status == "converged" else 1), proc.stderr
    record = json.loads(proc.stdout)
    assert record["status"] == status and record["success"] is (status == "converged")
    assert REQUIRED <= set(record) and record["coefficient_std"] > 0 and record["distance_std_m"] > 0
    assert abs(record["distance_m"] - 6.5) < 1e-6


@pytest.mark.slow
def test_compare_prints_one_object_per_strategy(capture_file):
    proc = run("compare", str(capture_file), "--json", "--steps", "100", "--bounds", "1e-11", "4e-11")
    records = [json.loads(line) for line in proc.stdout.strip().splitlines()]
    assert len(records) == 12      # ten strategies, then two of them on the FWHM criterion
    # 100 emcee steps are too short a chain: its status says so, and the exit status is 1 for it alone
    assert [r["label"] for r in records if not r["success"]] == ["emcee"] and records[9]["status"] == "chain_short"
    assert [r["criterion"] for r in records] == ["amplitude"] * 10 + ["fwhm"] * 2
    assert all("noise replicates" in r["message"] for r in records[10:])
    assert proc.returncode == 1, proc.stderr
    assert {r["method"].split(":")[0].split("(")[0] for r in records} >= {"sweep", "brent", "nlopt", "optimistix",
                                                                          "emcee"}
    for r in records:
        assert REQUIRED <= set(r)
        if r["status"] != "grid":  # the paper's unpolished 5-point sweep keeps a grid point
            assert abs(r["distance_m"] - 6.5) < 1e-6, r["label"]
    table = run("compare", str(capture_file), "--steps", "100", "--bounds", "1e-11", "4e-11", "--no-fwhm")
    assert "optimistix BFGS" in table.stdout and "status" in table.stdout


def test_simulate_then_calibrate_text(tmp_path, scene_file, capsys):
    out = tmp_path / "sim.npz"
    assert main(["simulate", str(scene_file), "-o", str(out), "--seed", "1", "--measurement-snr-db", "20"]) == 0
    assert calib.load_capture(out).metadata["truth"]["coefficient"] > 0
    assert main(["calibrate", str(out), "--points", "5"]) == 0
    text = capsys.readouterr().out
    assert "target distance" in text and "before" in text and "after" in text


def test_demo_json_on_a_small_scene(scene_file, capsys):
    assert main(["demo", "--scene", str(scene_file), "--json", "--points", "5"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert REQUIRED <= set(record)
    assert record["truth"]["target_air_ranges_m"] == [6.5]
    assert abs(record["distance_m"] - 6.5) < 1e-6


@pytest.mark.parametrize("args, message", [
    (["calibrate", "missing.npz"], "no such capture"),
    (["calibrate"], "needs a capture file"),
    (["calibrate", "CAPTURE", "--method", "simplex"], "unknown method"),
    (["calibrate", "CAPTURE", "--bounds", "1", "0"], "do not bracket"),
    (["calibrate", "CAPTURE", "--window", "gaussian"], "unknown window"),
    (["simulate", "nowhere.toml", "-o", "x.npz"], "neither a preset"),
    (["frobnicate"], "invalid choice"),
    (["calibrate", "CAPTURE", "--method", "nlopt", "--algorithm", "LN_NEWUOA_BOUND"], "two or more"),
    (["calibrate", "CAPTURE", "--method", "brent", "--walkers", "4"], "no option"),
    (["calibrate", "CAPTURE", "--bounds", "1", "2", "3"], "2 numbers"),
])
def test_bad_input_exits_2_with_one_line(args, message, capture_file):
    args = [str(capture_file) if a == "CAPTURE" else a for a in args]
    proc = run(*args)
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in proc.stderr


def test_corrupt_capture_exits_2(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, reference=np.zeros(5000), measurement=np.zeros(4000), fs=1e6, reference_delay_s=1e-7)
    proc = run("calibrate", str(bad), "--json")
    assert proc.returncode == 2 and proc.stdout == "" and "same length" in proc.stderr


def test_import_does_not_touch_jax():
    code = "import sys, calib; print('jax' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.strip() == "False"
    code = "import calib, jax; print(jax.config.jax_enable_x64)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.strip() == "False"


def test_help_lists_choices_and_defaults(capsys):
    for command in ("calibrate", "demo"):
        with pytest.raises(SystemExit) as done:
            main([command, "--help"])
        assert done.value.code == 0
        text = " ".join(capsys.readouterr().out.split())
        assert "{sweep,brent,nlopt,optimistix,emcee}" in text and "(default: sweep)" in text
        assert "{rectangular,hann," in text and "(default: rectangular)" in text
        assert "emcee: walkers (default 32)" in text
    assert "(default: 0)" in text                                     # demo --seed: a default of 0 is shown too


def test_quiet_silences_the_notes(tmp_path, scene_file, capsys):
    out = tmp_path / "q.npz"
    assert main(["simulate", str(scene_file), "-o", str(out), "--seed", "1", "-q"]) == 0
    assert capsys.readouterr().err == "" and out.exists()
    assert main(["convert", str(out), str(tmp_path / "q.h5")]) == 0
    assert "wrote" in capsys.readouterr().err                          # without -q the note is there


def test_channel_skew_is_taken_out_and_saved(capture_file, tmp_path):
    """``--channel-skew S`` reaches the preparation and the calibration file keeps it for ``calib measure``."""
    saved = tmp_path / "cal.json"
    proc = run("calibrate", str(capture_file), "--json", "--points", "5", "--channel-skew", "2e-7",
               "--save", str(saved))
    assert proc.returncode == 0, proc.stderr
    assert json.loads(saved.read_text())["channel_skew_s"] == 2e-7
    bad = run("calibrate", str(capture_file), "--channel-skew", "1e3")
    assert bad.returncode == 2 and "channel skew" in bad.stderr


def test_peak_map_from_a_calibration_file(capture_file, tmp_path):
    """``--peak-map CAL.json``: the stored end face is matched first, the match in the record's peaks."""
    saved = tmp_path / "cal.json"
    assert run("calibrate", str(capture_file), "--points", "5", "--save", str(saved)).returncode == 0
    proc = run("calibrate", str(capture_file), "--json", "--points", "5", "--peak-map", str(saved))
    assert proc.returncode == 0, proc.stderr
    rows = [p for p in json.loads(proc.stdout)["peaks"] if p.get("role") == "peak-map"]
    assert rows and rows[0]["matched"]
    missing = run("calibrate", str(capture_file), "--peak-map", str(tmp_path / "none.json"))
    assert missing.returncode == 2 and "no such calibration file" in missing.stderr


def test_a_named_fibre_reaches_the_calibration_file_and_measure(capture_file, tmp_path):
    """``--fiber NAME`` (any case) takes the table's priors; the result and the calibration file name the fibre
    with its test, and ``calib measure`` with that file reports the fibre its coefficients rest on. An unknown
    name exits 2 naming the table's fibres."""
    saved = tmp_path / "cal.json"
    proc = run("calibrate", str(capture_file), "--json", "--fiber", "g.652", "--save", str(saved))
    assert proc.returncode == 0, proc.stderr
    record = json.loads(proc.stdout)
    assert record["fiber"]["name"] == "G.652" and {"k", "delta", "false_alarm"} <= set(record["fiber"])
    stored = json.loads(saved.read_text())
    assert stored["fiber"]["name"] == "G.652" and stored["order"] == record["order"]
    measured = run("measure", str(capture_file), "--calibration", str(saved), "--json")
    assert measured.returncode == 0, measured.stderr
    assert json.loads(measured.stdout.splitlines()[0])["fiber"]["name"] == "G.652"
    bad = run("calibrate", str(capture_file), "--fiber", "SMF-99")
    assert bad.returncode == 2 and "G.652" in bad.stderr and "DCF" in bad.stderr
    forced = run("calibrate", str(capture_file), "--fiber", "G.652", "--order", "1")
    assert forced.returncode == 2 and "give one of them" in forced.stderr


def test_a_target_velocity_on_the_command_line(capture_file, tmp_path):
    """``--target-velocity-std`` (a target at rest within S) with ``--wavelength``: the budget has its row and
    ``calib measure`` takes the same options, its result a budget too; without a wavelength, exit 2 naming it."""
    saved = tmp_path / "cal.json"
    proc = run("calibrate", str(capture_file), "--json", "--wavelength", "1.55e-6", "--target-velocity-std",
               "1e-10", "--save", str(saved))
    assert proc.returncode == 0, proc.stderr
    record = json.loads(proc.stdout)
    names = [row["name"] for row in record["uncertainty_budget"]["contributions"]]
    assert "target velocity (--target-velocity-std)" in names and record["motion"]["given"] is True
    measured = run("measure", str(capture_file), "--calibration", str(saved), "--json", "--wavelength", "1.55e-6",
                   "--target-velocity", "0", "--target-velocity-std", "1e-10")
    assert measured.returncode == 0, measured.stderr
    row = json.loads(measured.stdout.splitlines()[0])
    assert "target velocity (--target-velocity-std)" in [r["name"] for r in row["uncertainty_budget"]["contributions"]]
    assert row["uncertainty_budget"]["combined_m"] == pytest.approx(row["distance_std_m"], rel=1e-12)
    bad = run("calibrate", str(capture_file), "--target-velocity", "1e-6")
    assert bad.returncode == 2 and "--wavelength" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    joint = run("calibrate", str(capture_file), "--joint", str(capture_file), "--wavelength", "1.55e-6",
                "--target-velocity-std", "1e-9")
    assert joint.returncode == 2 and "not taken by a joint calibration" in joint.stderr


def test_a_scene_naming_its_fibre_takes_the_table_and_demo_its_priors(tmp_path, capsys):
    """``[reference] fiber = "G.652"`` without beta2 or beta3: the scene's fibre has the table's nominal
    dispersion, and ``calib demo`` calibrates it with that fibre's priors; an unknown fibre is refused."""
    from calib.core.fibres import FIBRES

    text = calib.sim.scene.resources.files("calib.sim").joinpath("presets", "paper-table1.toml").read_text()
    text = text.replace("fs_hz = 8.0e6", "fs_hz = 1.0e6")
    lines = [line for line in text.splitlines() if not line.strip().startswith(("beta2_s2_per_m", "beta3_s3_per_m"))]
    at = lines.index("[reference]") + 1
    path = tmp_path / "fibre.toml"
    path.write_text("\n".join(lines[:at] + ['fiber = "g.652"'] + lines[at:]) + "\n")
    scene = calib.sim.scene.load_scene(path)
    assert scene.reference.fiber == "G.652"
    assert scene.reference.beta3_s3_per_m == FIBRES["G.652"].beta3_s3_per_m
    assert main(["demo", "--scene", str(path), "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["fiber"]["name"] == "G.652" and record["order"] == 2
    assert abs(record["distance_m"] - 6.5) < 3 * record["distance_std_m"] + 50e-9
    path.write_text(path.read_text().replace('"g.652"', '"SMF-99"'))
    with pytest.raises(calib.InputError, match="unknown fibre"):
        calib.sim.scene.load_scene(path)
