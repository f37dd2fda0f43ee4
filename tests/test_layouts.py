"""Lab files as DAQ software and MATLAB write them (written here with plain numpy, h5py and scipy.io):
each read through the mapping options gives the coefficient of the .npz of the same signals."""

import json

import numpy as np
import pytest

import calib
from calib import InputError, load_capture
from calib.cli.main import main
from calib.io.layout import Layout

METHOD = dict(method="brent", order=1, clock="synthetic")


@pytest.fixture(scope="module")
def signals(small_capture):
    c = small_capture
    return c.reference, c.measurement, c.fs, c.reference_delay_s


@pytest.fixture(scope="module")
def reference_coefficient(signals, tmp_path_factory):
    ref, meas, fs, tau = signals
    path = tmp_path_factory.mktemp("npz") / "plain.npz"
    np.savez(path, reference=ref, measurement=meas, fs=fs, reference_delay_s=tau)
    return calib.calibrate(load_capture(path), **METHOD).coefficient


def _counts(x):
    """int16 counts of ``x`` and their scale."""
    scale = float(np.max(np.abs(x))) / 32000
    return np.round(x / scale).astype(np.int16), scale


def _hdf5_group(path, ref, meas, fs, tau):
    import h5py
    with h5py.File(path, "w") as f:
        run = f.create_group("acq/run_001")
        run["aux"], run["signal"] = ref, meas
        run.attrs["sample_rate"] = fs
        f["acq/tau_ref"] = tau
    return Layout(reference_key="/acq/run_001/aux", measurement_key="signal", fs_key="sample_rate",
                  reference_delay_key="tau_ref"), {}


def _npz_names(path, ref, meas, fs, tau):
    np.savez(path, ch1=ref, ch2=meas, fs=fs)
    return Layout(reference_key="ch1", measurement_key="ch2"), {"reference_delay_s": tau}


def _npz_columns(path, ref, meas, fs, tau):
    np.savez(path, data=np.column_stack([ref, meas]), fs=fs, reference_delay_s=tau)
    return Layout(channels_in="data"), {}


def _hdf5_rows(path, ref, meas, fs, tau):
    import h5py
    with h5py.File(path, "w") as f:
        f["scope/traces"] = np.vstack([meas, ref])            # (2, N): the measurement first
        f["scope/traces"].attrs["fs"] = fs
        f.attrs["reference_delay_s"] = tau
    return Layout(channels_in="traces", reference_channel=1, measurement_channel=0), {}


def _mat_struct(path, ref, meas, fs, tau):
    import scipy.io
    scipy.io.savemat(path, {"data": {"aux": ref.reshape(-1, 1), "signal": meas.reshape(-1, 1), "fs": fs,
                                     "tau": tau}})
    return Layout(reference_key="data.aux", measurement_key="data.signal", fs_key="data.fs",
                  reference_delay_key="data.tau"), {}


def _mat73_struct(path, ref, meas, fs, tau):
    """MATLAB 7.3: HDF5 after a 512-byte header, a struct as a group, column vectors stored as (1, N)."""
    import h5py
    with h5py.File(path, "w", userblock_size=512) as f:
        data = f.create_group("data")
        data.attrs["MATLAB_class"] = np.bytes_("struct")
        for name, value in (("aux", ref), ("signal", meas), ("fs", [fs]), ("tau", [tau])):
            data[name] = np.asarray(value, dtype=float).reshape(1, -1)
            data[name].attrs["MATLAB_class"] = np.bytes_("double")
    with open(path, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Dec 14 2026".ljust(116)
                 + b"\x00" * 8 + b"\x00\x02IM")
    return Layout(reference_key="data.aux", measurement_key="data.signal", fs_key="data.fs",
                  reference_delay_key="data.tau"), {}


def _csv_time(path, ref, meas, fs, tau):
    t = np.arange(ref.size) / fs
    with open(path, "w") as fh:
        fh.write("# exported by the scope\n# sample_rate = %r\nTime;Aux;Signal\n" % fs)
        np.savetxt(fh, np.column_stack([t, ref, meas]), delimiter=";", fmt="%.17g")
    return Layout(columns=("Aux", "Signal"), fs_key="sample_rate"), {"reference_delay_s": tau}


def _txt_indices(path, ref, meas, fs, tau):
    with open(path, "w") as fh:
        fh.write("index\tsignal\taux\n")
        np.savetxt(fh, np.column_stack([np.arange(ref.size), meas, ref]), delimiter="\t", fmt="%.17g")
    return Layout(columns=("2", "1")), {"fs": fs, "reference_delay_s": tau}


def _raw_float32(path, ref, meas, fs, tau):
    header = b"DAQ v2".ljust(256, b"\0")
    frames = np.column_stack([ref, meas]).astype("<f4")
    path.write_bytes(header + frames.tobytes())
    return Layout(format="raw", dtype="float32", offset=256), {"fs": fs, "reference_delay_s": tau}


FLOAT_LAYOUTS = {"hdf5 group, attribute, scalar dataset": (_hdf5_group, "run.h5"),
                 "npz ch1/ch2": (_npz_names, "scope.npz"), "npz (N, 2)": (_npz_columns, "cols.npz"),
                 "hdf5 (2, N), measurement first": (_hdf5_rows, "rows.hdf5"),
                 "MATLAB v5 struct": (_mat_struct, "struct.mat"), "MATLAB v7.3 struct": (_mat73_struct, "s73.mat"),
                 "CSV with a time column": (_csv_time, "scope.csv"), "TXT, columns by index": (_txt_indices, "t.txt"),
                 "raw float32 after a header": (_raw_float32, "daq.dat")}


@pytest.mark.parametrize("name", FLOAT_LAYOUTS)
def test_each_layout_gives_the_coefficient_of_the_npz(name, signals, reference_coefficient, tmp_path):
    write, filename = FLOAT_LAYOUTS[name]
    layout, options = write(tmp_path / filename, *signals)
    capture = load_capture(tmp_path / filename, layout=layout, **options)
    np.testing.assert_array_equal(capture.reference.astype(float), signals[0].astype(np.float32)
                                  if layout.dtype == "float32" else signals[0])
    coefficient = calib.calibrate(capture, **METHOD).coefficient
    tolerance = 1e-6 if layout.dtype == "float32" else 1e-9          # float32 samples: rounded to 6e-8
    assert coefficient == pytest.approx(reference_coefficient, rel=tolerance, abs=0)


def test_raw_int16_of_four_channels_big_endian(signals, reference_coefficient, tmp_path):
    ref, meas, fs, tau = signals
    (r, _), (m, scale) = _counts(ref), _counts(meas)
    frames = np.column_stack([np.zeros_like(r), np.ones_like(r), r, m]).astype(">i2")
    (tmp_path / "daq.bin").write_bytes(b"\x7f" * 64 + frames.tobytes())
    layout = Layout(format="raw", dtype="int16", channels=4, offset=64, byteorder="big", reference_channel=2,
                    measurement_channel=3)
    capture = load_capture(tmp_path / "daq.bin", layout=layout, fs=fs, reference_delay_s=tau, measurement_scale=scale)
    assert capture.reference.dtype == np.int16 and np.array_equal(capture.measurement, m)
    coefficient = calib.calibrate(capture, **METHOD).coefficient
    assert coefficient == pytest.approx(reference_coefficient, rel=1e-3, abs=0)


def test_unexpected_names_exit_2_listing_the_file(signals, tmp_path, capsys):
    import h5py
    ref, meas, fs, tau = signals
    with h5py.File(tmp_path / "odd.h5", "w") as f:
        f["acq/run_001/aux"], f["acq/run_001/signal"] = ref, meas
        f["acq/run_001"].attrs["sample_rate"] = fs
    assert main(["calibrate", str(tmp_path / "odd.h5")]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "--reference-key" in err
    for shown in ("/acq/run_001/aux (", "/acq/run_001/signal (", "/acq/run_001@sample_rate = "):
        assert shown in err, err
    assert main(["calibrate", str(tmp_path / "odd.h5"), "--reference-key", "aux", "--measurement-key", "signal"]) == 2
    err = capsys.readouterr().err
    assert "missing fs, reference_delay_s" in err and "--fs-key" in err and "sample_rate" in err
    np.savez(tmp_path / "two.npz", data=np.column_stack([ref, meas, ref]), fs=fs, reference_delay_s=tau)
    with pytest.raises(InputError, match="has 3 channels; --measurement-channel 5"):
        load_capture(tmp_path / "two.npz", layout=Layout(channels_in="data", measurement_channel=5))
    with h5py.File(tmp_path / "twice.h5", "w") as f:
        f["a/aux"], f["b/aux"], f["measurement"] = ref, ref, meas
    with pytest.raises(InputError, match="'aux' names 2 datasets: /a/aux, /b/aux"):
        load_capture(tmp_path / "twice.h5", layout=Layout(reference_key="aux"), fs=fs, reference_delay_s=tau)


def test_disagreeing_scalars_are_refused(signals, tmp_path):
    import h5py
    ref, meas, fs, tau = signals
    with h5py.File(tmp_path / "two_fs.h5", "w") as f:
        f["reference"], f["measurement"] = ref, meas
        f.attrs["fs"], f["reference"].attrs["fs"], f.attrs["reference_delay_s"] = fs, 2 * fs, tau
    with pytest.raises(InputError, match="fs is given in 2 places that disagree"):
        load_capture(tmp_path / "two_fs.h5")


def test_the_calibration_remembers_the_layout(signals, small_scene, tmp_path, capsys):
    """calibrate --save on an HDF5 layout, then measure --calibration on a second file of that layout with
    no mapping options."""
    second = calib.simulate(small_scene, rng=5)
    for name, (ref, meas) in {"first.h5": signals[:2], "second.h5": (second.reference, second.measurement)}.items():
        _hdf5_group(tmp_path / name, ref, meas, signals[2], signals[3])
    mapping = ["--reference-key", "/acq/run_001/aux", "--measurement-key", "signal", "--fs-key", "sample_rate",
               "--reference-delay-key", "tau_ref"]
    cal = tmp_path / "cal.json"
    assert main(["calibrate", str(tmp_path / "first.h5"), *mapping, "--save", str(cal), "--json", "-q"]) == 0
    calibrated = json.loads(capsys.readouterr().out)
    stored = json.loads(cal.read_text())
    assert stored["input_layout"] == {"reference_key": "/acq/run_001/aux", "measurement_key": "signal",
                                      "fs_key": "sample_rate", "reference_delay_key": "tau_ref"}
    assert main(["measure", str(tmp_path / "second.h5"), "--calibration", str(cal), "--json", "-q"]) == 0
    measured = json.loads(capsys.readouterr().out)
    assert measured["success"] and abs(measured["distance_m"] - calibrated["distance_m"]) < 1e-6


def test_inspect_shows_the_layout_and_what_is_read(signals, tmp_path, capsys):
    layout, _ = _hdf5_group(tmp_path / "run.h5", *signals)
    assert main(["inspect", str(tmp_path / "run.h5")]) == 2
    out = capsys.readouterr().out
    assert "/acq/run_001/aux (" in out and "cannot read a capture" in out and "--reference-key" in out
    assert main(["inspect", str(tmp_path / "run.h5"), "--reference-key", "aux", "--measurement-key", "signal",
                 "--fs-key", "sample_rate", "--reference-delay-key", "tau_ref"]) == 0
    out = capsys.readouterr().out
    assert "reference <- /acq/run_001/aux" in out and "fs <- /acq/run_001@sample_rate" in out
    assert "reference_delay_s <- /acq/tau_ref" in out


def test_nothing_is_read_from_the_wrong_place(signals, tmp_path):
    """A scalar or a channel found by its last name only where it belongs to the channels; numbers in headers
    whole; stored mappings overridden by what is typed, defaults included (found in review)."""
    import h5py
    import scipy.io

    ref, meas, fs, tau = signals
    with h5py.File(tmp_path / "space.h5", "w") as f:       # a group name with a space, a decoy fs nearby
        f["run 1/reference"], f["run 1/measurement"] = ref, meas
        f["run 1"].attrs["fs"], f.create_group("run").attrs["fs"] = fs, 5 * fs
    assert load_capture(tmp_path / "space.h5", reference_delay_s=tau).fs == fs
    with h5py.File(tmp_path / "sibling.h5", "w") as f:     # fs only beside another run's channels
        f["run_001/reference"], f["run_001/measurement"] = ref, meas
        f["run_002/fs"], f["run_002/reference_delay_s"] = 2 * fs, tau
    with pytest.raises(InputError, match="only away from the channels' group"):
        load_capture(tmp_path / "sibling.h5")
    with h5py.File(tmp_path / "split.h5", "w") as f:
        f["run_001/reference"], f["run_002/measurement"] = ref, meas
    with pytest.raises(InputError, match="in different groups"):
        load_capture(tmp_path / "split.h5", fs=fs, reference_delay_s=tau)
    (tmp_path / "mhz.csv").write_text("# fs = 1.5 MHz\n" + "\n".join(f"{a},{b}" for a, b in zip(ref, meas)))
    with pytest.raises(InputError, match="'# fs = 1.5 MHz' is '1.5 MHz', not a number"):
        load_capture(tmp_path / "mhz.csv", reference_delay_s=tau)
    with pytest.raises(InputError, match="twice"):
        Layout(columns=("a", "a"))
    with pytest.raises(InputError, match="both 'x'"):
        Layout(reference_key="x", measurement_key="x")
    stored = Layout(channels_in="data", reference_channel=1, measurement_channel=0)
    assert stored.merged({"reference_channel": 0, "measurement_channel": 1}).reference_channel == 0
    assert stored.merged({"reference_key": "a", "measurement_key": "b"}).channels_in is None
    for bad in ({"offset": "abc"}, {"offset": None}, {"channels": [2]}, {"reference_key": 3}, {"nope": 1}):
        with pytest.raises(InputError):
            Layout.from_record(bad)
    scipy.io.savemat(tmp_path / "complex.mat", {"reference": ref.astype(complex), "measurement": meas, "fs": fs,
                                                "reference_delay_s": tau})
    with pytest.raises(InputError, match="real numeric"):
        load_capture(tmp_path / "complex.mat")
    calib.save_capture(calib.Capture(reference=ref, measurement=meas, fs=fs, reference_delay_s=tau),
                       tmp_path / "c.i16")
    side = tmp_path / "c.i16.json"
    side.write_text(side.read_text().replace(f'"fs": {fs!r}', '"fs": "fast"'))
    assert main(["convert", str(tmp_path / "c.i16"), str(tmp_path / "out.npz"), "--fs", "1e6", "-q"]) == 2
