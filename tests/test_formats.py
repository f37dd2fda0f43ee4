"""Capture formats: every reader and writer round-trips, and all end in the same validation."""

import dataclasses
import json

import numpy as np
import pytest

import calib
from calib import InputError, load_capture, save_capture

FORMATS = [".npz", ".h5", ".mat", ".csv", ".i16"]


def _capture(n=4096, dtype=np.float64):
    t = np.arange(n)
    return calib.Capture(reference=np.cos(0.3 * t).astype(dtype), measurement=(0.5 * np.cos(0.05 * t)).astype(dtype),
                         fs=2.5e6, reference_delay_s=3.3e-7, metadata={"note": "round trip"})


@pytest.mark.parametrize("suffix", FORMATS)
def test_round_trip(tmp_path, suffix):
    capture = _capture()
    path = save_capture(capture, tmp_path / f"capture{suffix}")
    back = load_capture(path)
    assert back.fs == capture.fs and back.reference_delay_s == capture.reference_delay_s
    tolerance = 1e-4 if suffix == ".i16" else 1e-12           # int16 counts: quantised
    np.testing.assert_allclose(back.reference * back.reference_scale, capture.reference, atol=tolerance)
    np.testing.assert_allclose(back.measurement * back.measurement_scale, capture.measurement, atol=tolerance)
    assert back.metadata == capture.metadata
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [path.name] + ([path.name + ".json"] if suffix == ".i16" else []))


@pytest.mark.parametrize("suffix", FORMATS + ["v7.3.mat"])
def test_the_lasers_wavelength_is_a_capture_key_of_every_format(tmp_path, suffix):
    """``wavelength_m`` (the laser's, m) is read and written by every format, as the scales are; a capture
    without it has none; a value that is no laser's (nanometres given as metres) is refused naming the key."""
    capture = dataclasses.replace(_capture(), wavelength_m=1.5501e-6)
    options = {"mat_version": "7.3"} if suffix.startswith("v7.3") else {}
    path = save_capture(capture, tmp_path / f"capture.{suffix.rpartition('.')[2]}", **options)
    assert load_capture(path).wavelength_m == 1.5501e-6
    assert load_capture(save_capture(_capture(), tmp_path / f"plain{path.suffix}", **options)).wavelength_m is None
    with pytest.raises(InputError, match="wavelength_m.*1550 m is no laser's"):
        dataclasses.replace(_capture(), wavelength_m=1550.0)
    np.savez(tmp_path / "nm.npz", reference=capture.reference, measurement=capture.measurement, fs=2.5e6,
             reference_delay_s=3.3e-7, wavelength_m=1550.0)
    with pytest.raises(InputError, match="nm.npz: key 'wavelength_m' 1550 m is no laser's"):
        load_capture(tmp_path / "nm.npz")


def test_matlab_v73_is_hdf5_and_column_major(tmp_path):
    import h5py
    import scipy.io

    capture = _capture()
    path = save_capture(capture, tmp_path / "capture.mat", mat_version="7.3")
    with pytest.raises(NotImplementedError):
        scipy.io.loadmat(path)                                  # what scipy says of v7.3
    with h5py.File(path, "r") as f:
        assert f["reference"].shape == (1, capture.n_samples)  # an N x 1 MATLAB column, seen from HDF5
    back = load_capture(path)
    np.testing.assert_array_equal(back.reference, capture.reference)
    assert back.fs == capture.fs


def test_csv_without_header_needs_the_options(tmp_path):
    capture = _capture()
    path = tmp_path / "daq.csv"
    np.savetxt(path, np.column_stack([capture.reference, capture.measurement]), delimiter=",")
    with pytest.raises(InputError, match="fs.*--fs"):
        load_capture(path)
    back = load_capture(path, fs=2.5e6, reference_delay_s=3.3e-7)
    np.testing.assert_allclose(back.measurement, capture.measurement)
    with pytest.raises(InputError, match="option says"):
        load_capture(save_capture(capture, tmp_path / "with.csv"), fs=1e6)


def test_raw_int16_counts_with_a_scale(tmp_path):
    counts = (np.cos(0.3 * np.arange(8192)) * 20000).astype("<i2")
    interleaved = np.empty(2 * counts.size, dtype="<i2")
    interleaved[0::2], interleaved[1::2] = counts, counts // 2
    path = tmp_path / "daq.i16"
    interleaved.tofile(path)
    with pytest.raises(InputError, match="reference_delay_s"):
        load_capture(path, fs=1e6)
    capture = load_capture(path, fs=1e6, reference_delay_s=3e-7, measurement_scale=1e-4)
    assert capture.measurement.dtype == np.int16 and capture.measurement_scale == 1e-4
    (tmp_path / "odd.i16").write_bytes(b"\x00\x01\x02")
    with pytest.raises(InputError, match="not whole frames of 2 int16 samples"):
        load_capture(tmp_path / "odd.i16", fs=1e6, reference_delay_s=3e-7)


@pytest.mark.parametrize("suffix", [".h5", ".mat"])
def test_the_same_validation_for_every_format(tmp_path, suffix):
    bad = calib.Capture.__new__(calib.Capture)     # bypass the checks to write a broken file
    object.__setattr__(bad, "reference", np.zeros(2048))
    object.__setattr__(bad, "measurement", np.zeros(1500))
    for name, value in (("fs", 1e6), ("reference_delay_s", 3e-7), ("metadata", {}), ("reference_scale", 1.0),
                        ("measurement_scale", 1.0)):
        object.__setattr__(bad, name, value)
    from calib.io import formats

    path = tmp_path / f"bad{suffix}"
    formats.write(path, path, bad)
    with pytest.raises(InputError, match="same length"):
        load_capture(path)


def test_unknown_suffix(tmp_path):
    (tmp_path / "x.wav").write_bytes(b"")
    with pytest.raises(InputError, match="unsupported capture format"):
        load_capture(tmp_path / "x.wav")
    with pytest.raises(InputError, match="cannot write"):
        save_capture(_capture(), tmp_path / "x.wav")


def test_cli_convert_between_formats(tmp_path, small_capture):
    from calib.cli.main import main

    src = save_capture(small_capture, tmp_path / "a.npz")
    assert main(["convert", str(src), str(tmp_path / "a.h5"), "-q"]) == 0
    assert main(["convert", str(tmp_path / "a.h5"), str(tmp_path / "a.mat"), "--mat-version", "7.3", "-q"]) == 0
    back = load_capture(tmp_path / "a.mat")
    np.testing.assert_array_equal(back.measurement, small_capture.measurement)
    assert json.dumps(back.metadata) == json.dumps(small_capture.metadata)


def test_a_stored_npz_is_mapped_not_copied(tmp_path):
    """numpy.savez stores its arrays uncompressed: the channels are read-only maps of the file (no second
    copy in memory), equal to what numpy reads; a compressed archive is read as before; replacing the file
    (as every writer here does, atomically) leaves a loaded capture as it was."""
    rng = np.random.default_rng(7)
    ref, meas = rng.standard_normal(1 << 19), rng.integers(-2000, 2000, 1 << 19).astype(np.int16)
    stored, packed = tmp_path / "stored.npz", tmp_path / "packed.npz"
    np.savez(stored, reference=ref, measurement=meas, fs=1e6, reference_delay_s=3.3e-7)
    np.savez_compressed(packed, reference=ref, measurement=meas, fs=1e6, reference_delay_s=3.3e-7)
    mapped, read = load_capture(stored), load_capture(packed)
    for capture in (mapped, read):
        assert np.array_equal(capture.reference, ref) and np.array_equal(capture.measurement, meas)
        assert capture.measurement.dtype == np.int16
    assert _mapped(mapped.reference) and _mapped(mapped.measurement) and not mapped.reference.flags.writeable
    assert not _mapped(read.reference)
    with pytest.raises(ValueError, match="read-only"):
        mapped.reference[0] = 0.0
    save_capture(calib.Capture(reference=-ref, measurement=meas, fs=1e6, reference_delay_s=3.3e-7), stored)
    assert np.array_equal(mapped.reference, ref) and np.array_equal(load_capture(stored).reference, -ref)
    small = tmp_path / "small.npz"        # below MAP_FROM_BYTES: read
    np.savez(small, reference=ref[:2048], measurement=meas[:2048], fs=1e6, reference_delay_s=3.3e-7)
    assert not _mapped(load_capture(small).reference)


def _mapped(array) -> bool:
    """Whether an array's memory is a map of a file (somewhere down its chain of bases)."""
    import mmap

    while array is not None:
        if isinstance(array, (np.memmap, mmap.mmap)):
            return True
        array = getattr(array, "base", None)
    return False
