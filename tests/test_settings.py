"""The settings of a calibration (calib.calibration.settings): built and checked once, split by the stages'
fields, the same whether given by name or as objects; the work spec batches and service jobs share."""

import dataclasses
import pickle

import numpy as np
import pytest

import calib
import estimators
from calib import InputError
from calib.calibration.settings import SearchSettings, Settings
from calib.calibration.single import calibrate_prepared
from calib.calibration.work import WorkSpec, run_one
from calib.pipeline.preparation import PREPARE_OPTIONS, PrepareSettings


def test_options_are_split_by_the_fields_of_their_stage():
    settings = Settings.build("nlopt", algorithm="LN_COBYLA", window="hann", clock="end-face", order=1,
                              bounds=[(1e-11, 4e-11)], criterion="fwhm", sweeps="2", sweep_index=1)
    assert settings.prepare == PrepareSettings(window="hann", clock="end-face")
    assert settings.search.estimator == estimators.NLopt(algorithm="LN_COBYLA")
    assert settings.search.options() == {"algorithm": "LN_COBYLA"} and settings.search.method == "nlopt"
    assert (settings.search.order, settings.search.bounds, settings.search.criterion) == (1, ((1e-11, 4e-11),), "fwhm")
    assert (settings.sweeps, settings.sweep_index) == (2, 1)
    assert PREPARE_OPTIONS == tuple(f.name for f in dataclasses.fields(PrepareSettings))


@pytest.mark.parametrize("options, message", [
    ({"pointz": 5}, r"method 'sweep' has no option\(s\) \['pointz'\]"),
    ({"points": "many"}, "option points takes int"),
    ({"window": "square"}, "window"),
    ({"clock": "atomic"}, "clock"),
    ({"reference_delay_std_s": -1.0}, "reference_delay_std_s must be >= 0"),
    ({"criterion": "beauty"}, "criterion"),
    ({"order": 3}, "order must be 1 or 2"),
    ({"bounds": [(1, 2), (3, 4)]}, "for an order the data choose"),
    ({"bounds": [(2, 1)], "order": 1}, "do not bracket anything"),
    ({"sweeps": "many"}, "--sweeps takes 'auto' or a number"),
])
def test_a_bad_option_is_refused_when_the_settings_are_built(options, message):
    with pytest.raises(InputError, match=message):
        Settings.build(**options)


def test_the_fwhm_criterion_needs_a_point_estimator():
    with pytest.raises(InputError, match="emcee samples the likelihood"):
        Settings.build("emcee", criterion="fwhm")


def test_an_estimator_object_is_a_method_with_its_settings():
    by_object = SearchSettings.build(estimators.GridSweep(points=5, finish=None))
    by_name = SearchSettings.build("sweep", points=5, finish="none")
    assert by_object.estimator == by_name.estimator and by_object.options() == by_name.options()
    assert SearchSettings.build(estimators.GridSweep()).is_default_sweep
    assert not by_name.is_default_sweep and not SearchSettings.build("sweep", points=None).is_default_sweep
    with pytest.raises(InputError, match="an estimator object holds its own settings"):
        SearchSettings.build(estimators.Brent(), points=5)


def test_calibrate_takes_an_estimator_object_as_it_takes_a_name(small_capture, small_prepared):
    by_object = calib.calibrate(small_capture, estimators.NLopt(algorithm="LN_COBYLA"), order=1)
    by_name = calib.calibrate(small_capture, "nlopt", algorithm="LN_COBYLA", order=1)
    assert by_object.coefficient == by_name.coefficient and by_object.distance_m == by_name.distance_m
    assert by_object.nfev == by_name.nfev and by_object.method == by_name.method
    default = calibrate_prepared(small_prepared, estimators.GridSweep())      # the order test's own fit, reused
    assert default.nfev == calibrate_prepared(small_prepared).nfev
    with pytest.raises(InputError, match="not both"):
        calib.calibrate(small_capture, "brent", settings=Settings.build())


def test_a_joint_calibration_takes_the_preparation_order_and_bounds_only():
    assert Settings.joint(order=2, window="hann").prepare.window == "hann"
    with pytest.raises(InputError, match="a joint calibration takes no option points"):
        Settings.joint(points=5)
    assert Settings.from_record({"method": "brent", "order": 1}).search.method == "brent"
    with pytest.raises(InputError, match="options must be a JSON object"):
        Settings.from_record(["points"])


def test_a_work_spec_travels_to_a_worker_and_calibrates_as_the_library_does(tmp_path, small_capture):
    path = calib.save_capture(small_capture, tmp_path / "capture.npz")
    spec = WorkSpec(settings=Settings.build("brent", order=1), keep_calibration=True)
    row = run_one(str(path), pickle.loads(pickle.dumps(spec)))
    direct = calib.calibrate(small_capture, "brent", order=1)
    assert "error" not in row and row["coefficient"] == direct.coefficient
    assert np.isclose(row["distance_m"], direct.distance_m, rtol=0, atol=0)
    assert row["calibration_record"]["method"] == "brent" and row["calibration_record"]["settings"] == {}
    bad = run_one(str(tmp_path / "missing.npz"), spec)
    assert "error" in bad and "coefficient" not in bad
