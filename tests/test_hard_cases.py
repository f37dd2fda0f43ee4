"""Hard but valid cases come out right; wrong input is refused clearly (the table is tests/cases.py)."""

import functools
import subprocess
import sys

import numpy as np
import pytest

import calib
from calib import InputError
from calib.pipeline.preparation import PREPARE_OPTIONS
from calib.calibration.single import calibrate_prepared

from cases import HARD_CASES, WRONG_FILES, WRONG_OPTIONS, check

PARAMS = [(case, strategy) for case in HARD_CASES for strategy in case.strategies]


@functools.lru_cache(maxsize=4)
def _prepared(name):
    case = next(c for c in HARD_CASES if c.name == name)
    scene = case.scene()
    capture = calib.simulate(scene, rng=case.seed)
    if case.capture is not None:
        capture = case.capture(capture)
    options = {k: v for k, v in case.options.items() if k in PREPARE_OPTIONS}
    return scene, calib.prepare(capture, **options), None      # the order: from the data


@pytest.mark.parametrize("case, strategy", PARAMS, ids=[f"{c.name} | {s}" for c, s in PARAMS])
def test_hard_case(case, strategy):
    scene, prepared, order = _prepared(case.name)
    options = {k: v for k, v in case.options.items() if k not in PREPARE_OPTIONS}
    result = calibrate_prepared(prepared, strategy, order=order, **options)
    check(case, scene, result)


@pytest.mark.parametrize("name, build, message", WRONG_FILES, ids=[w[0] for w in WRONG_FILES])
def test_wrong_file_is_refused(tmp_path, name, build, message):
    path = tmp_path / "capture.npz"
    np.savez(path, **build())
    with pytest.raises(InputError, match=message):
        calib.calibrate(calib.load_capture(path))


@pytest.mark.parametrize("name, options, message", WRONG_OPTIONS, ids=[w[0] for w in WRONG_OPTIONS])
def test_wrong_options_are_refused(small_capture, name, options, message):
    with pytest.raises(InputError, match=message):
        calib.calibrate(small_capture, **options)


@pytest.mark.parametrize("name, build, message", WRONG_FILES[::3], ids=[w[0] for w in WRONG_FILES[::3]])
def test_cli_refuses_with_exit_2_and_writes_nothing(tmp_path, name, build, message):
    path = tmp_path / "capture.npz"
    np.savez(path, **build())
    out = tmp_path / "result.json"
    proc = subprocess.run([sys.executable, "-m", "calib", "calibrate", str(path), "--json", "-o", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert lines[0].startswith("calib: error: ") and message in lines[0] and "Traceback" not in proc.stderr
    assert all(line.startswith("  ") for line in lines[1:])      # what the file holds, if anything, indented
    assert not out.exists() and list(tmp_path.iterdir()) == [path]


def test_truncated_and_foreign_files_exit_2(tmp_path, small_capture):
    good = calib.save_capture(small_capture, tmp_path / "good.npz")
    (tmp_path / "cut.npz").write_bytes(good.read_bytes()[:100000])
    (tmp_path / "notes.npz").write_text("not a capture")
    for name in ("cut.npz", "notes.npz"):
        proc = subprocess.run([sys.executable, "-m", "calib", "calibrate", str(tmp_path / name)],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr and len(proc.stderr.splitlines()) == 1


def test_results_are_written_atomically(tmp_path, monkeypatch):
    """An interrupted write leaves the old file (or none), never half of one."""
    import json

    from calib.core.fileio import write_json

    path = write_json(tmp_path / "result.json", {"distance_m": 6.5})
    real_write = type(path).write_text

    def interrupted(self, text, *args, **kwargs):
        real_write(self, text[: len(text) // 2])
        raise KeyboardInterrupt

    monkeypatch.setattr(type(path), "write_text", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_json(path, {"distance_m": 7.0, "padding": "x" * 1000})
    monkeypatch.undo()
    assert json.loads(path.read_text()) == {"distance_m": 6.5}
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]
    with pytest.raises(KeyboardInterrupt):
        monkeypatch.setattr(type(path), "write_text", interrupted)
        write_json(tmp_path / "fresh.json", {"a": 1})
    monkeypatch.undo()
    assert not (tmp_path / "fresh.json").exists()
