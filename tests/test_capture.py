"""Captures: the .npz file format, read back exactly, refused clearly when wrong."""

import json

import numpy as np
import pytest

from calib import Capture, InputError, load_capture, save_capture


def _arrays(n=4096):
    t = np.arange(n)
    return {"reference": np.cos(0.3 * t), "measurement": np.cos(0.05 * t), "fs": 1e6, "reference_delay_s": 3e-7}


def test_round_trip(tmp_path):
    capture = Capture(**_arrays(), metadata={"note": "x"})
    path = save_capture(capture, tmp_path / "c.npz")
    back = load_capture(path)
    np.testing.assert_array_equal(back.reference, capture.reference)
    assert back.fs == 1e6 and back.reference_delay_s == 3e-7 and back.metadata == {"note": "x"}
    assert not list(tmp_path.glob("*.part"))


def test_plain_numpy_file_with_any_real_dtype(tmp_path):
    data = _arrays()
    data["reference"] = (data["reference"] * 1000).astype(np.int16)
    data["measurement"] = data["measurement"].astype(np.float32)
    np.savez(tmp_path / "plain.npz", **data, extra=np.arange(3))
    capture = load_capture(tmp_path / "plain.npz")
    assert capture.reference.dtype == np.int16 and capture.metadata == {}


@pytest.mark.parametrize("change, message", [
    (lambda d: d.pop("fs"), "(?s)missing fs; .* --fs-key .*reference_delay_s \\(\\) float64"),
    (lambda d: d.update(reference=np.zeros((2, 2048))), "not one channel; .* --channels-in reference"),
    (lambda d: d.update(measurement=d["measurement"][:-1]), "same length"),
    (lambda d: d["measurement"].__setitem__(7, np.nan), "NaN or inf"),
    (lambda d: d.update(reference=d["reference"].astype(complex)), "real numeric"),
    (lambda d: d.update(fs=-1.0), "positive"),
    (lambda d: d.update(reference_delay_s=0.0), "positive"),
    (lambda d: d.update(fs=np.array([1.0, 2.0])), "one number"),
    (lambda d: d.update(reference=np.array(["a"] * 4096)), "real numeric"),
    (lambda d: d.update(reference=np.zeros(10), measurement=np.zeros(10)), "at least"),
])
def test_bad_captures_name_the_key(tmp_path, change, message):
    data = _arrays()
    change(data)
    np.savez(tmp_path / "bad.npz", **data)
    with pytest.raises(InputError, match=message):
        load_capture(tmp_path / "bad.npz")


def test_not_a_capture_and_truncated(tmp_path):
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(InputError, match="not a readable"):
        load_capture(tmp_path / "text.npz")
    path = save_capture(Capture(**_arrays(100000)), tmp_path / "full.npz")
    blob = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(blob[: len(blob) // 2])
    with pytest.raises(InputError):
        load_capture(tmp_path / "cut.npz")
    with pytest.raises(InputError, match="no such"):
        load_capture(tmp_path / "missing.npz")
    with pytest.raises(InputError, match="unsupported"):
        load_capture(path.with_suffix(".wav").write_bytes(b"") or path.with_suffix(".wav"))


def test_simulated_capture_carries_its_truth(small_capture):
    truth = small_capture.metadata["truth"]
    assert truth["coefficient"] == pytest.approx(2.2135e-11, rel=1e-4, abs=0)
    json.dumps(small_capture.metadata, allow_nan=False)
