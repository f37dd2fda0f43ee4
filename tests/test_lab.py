"""From the bench to the lab: calibration files, measurement without search, repeats, reports, progress."""

import dataclasses
import io
import json
import subprocess
import sys

import pytest

import calib
from calib import Calibration, InputError
from calib.cli.main import main
from calib.sim.scene import Noise, Reflector

from conftest import small_table1


def _at(distance, **changes):
    scene = small_table1(**changes)
    return scene.replace(reflectors=scene.reflectors[:3] + (Reflector("target", distance, 0.6),))


@pytest.fixture(scope="module")
def rail(tmp_path_factory):
    """The paper's rail: five target positions 1 mm apart (target 10 dB per sample)."""
    folder = tmp_path_factory.mktemp("rail")
    paths = []
    for i in range(5):
        scene = _at(6.5 + 1e-3 * i, noise=Noise(measurement_snr_db=10.0))
        paths.append(calib.save_capture(calib.simulate(scene, rng=i), folder / f"pos{i}.npz"))
    return paths


def test_calibrate_once_then_measure_without_search(rail, tmp_path):
    record = tmp_path / "cal.json"
    assert main(["calibrate", str(rail[0]), "--save", str(record), "-q"]) == 0
    data = json.loads(record.read_text())
    assert data["schema"] == "fmcw-calib.calibration" and data["schema_version"] == 1
    for key in ("coefficient", "coefficient_std", "reference_delay_s", "method", "settings", "versions",
                "created_utc", "validity"):
        assert key in data
    assert data["source"]["file"] == "pos0.npz" and len(data["source"]["sha256"]) == 64
    assert data["created_utc"].endswith("+00:00")
    assert data["validity"]["air_distance_m"][0] == pytest.approx(6.5, abs=1e-5)

    calibration = Calibration.load(record)
    for i, path in enumerate(rail[1:], start=1):
        result = calibration.apply(calib.load_capture(path))
        assert result.nfev == 1 and result.method == "calibration"
        assert abs(result.distance_m - (6.5 + 1e-3 * i)) < 4 * result.distance_std_m
    # The stated std carries the stored coefficient's uncertainty in its model (coefficient_std_stat): the same
    # as calibrating this capture itself in that model (the same SNR); with the data's choice of one
    # coefficient (open_covariance: (k, k2) in the two-coefficient model) more; with a perfectly known
    # coefficient, clearly smaller.
    capture = calib.load_capture(rail[1])
    assert calibration.order == 1 and 0 < calibration.coefficient_std_stat < calibration.coefficient_std
    in_model = dataclasses.replace(calibration, open_covariance=None)
    measured = in_model.apply(capture).distance_std_m
    assert measured == pytest.approx(calib.calibrate(capture, order=calibration.order).distance_std_m, rel=0.1)
    assert calibration.apply(capture).distance_std_m > measured
    exact = dataclasses.replace(in_model, coefficient_std=0.0, coefficient_std_stat=0.0).apply(capture).distance_std_m
    assert 0 < exact < 0.7 * measured


def test_measure_cli_one_object_per_capture(rail, tmp_path, capsys):
    record = tmp_path / "cal.json"
    assert main(["calibrate", str(rail[0]), "--save", str(record), "-q", "--json"]) == 0
    capsys.readouterr()
    assert main(["measure", *map(str, rail[1:]), "--calibration", str(record), "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 4
    errors = [json.loads(line)["distance_m"] - (6.5 + 1e-3 * i) for i, line in enumerate(lines, start=1)]
    # the paper's rail reports errors within 20 um; this simulated one (target 10 dB per sample) within 2 um
    assert max(abs(e) for e in errors) < 2e-6


def test_repeat_statistics(tmp_path, capsys):
    paths = [calib.save_capture(calib.simulate(_at(6.5, noise=Noise(measurement_snr_db=0.0)), rng=50 + i),
                                tmp_path / f"r{i}.npz") for i in range(4)]
    assert main(["repeat", *map(str, paths), "--json"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()]
    assert len(lines) == 5 and "summary" in lines[-1]
    summary = lines[-1]["summary"]
    assert summary["before"]["mean_m"] < summary["after"]["mean_m"]             # uncompensated reads short
    assert summary["after"]["mean_m"] == pytest.approx(6.5, abs=1e-6)
    assert summary["after"]["std_m"] < 1e-6


def test_refusals(tmp_path, small_capture):
    (tmp_path / "junk.json").write_text("{}")
    with pytest.raises(InputError, match="not a calibration file"):
        Calibration.load(tmp_path / "junk.json")
    (tmp_path / "future.json").write_text(json.dumps({"schema": "fmcw-calib.calibration", "schema_version": 99}))
    with pytest.raises(InputError, match="schema version"):
        Calibration.load(tmp_path / "future.json")
    other = Calibration(coefficient=2e-11, coefficient_std=1e-14, reference_delay_s=4e-7)
    with pytest.raises(InputError, match="another reference"):
        other.apply(small_capture)
    failed = calib.calibrate(small_capture, bounds=[(3e-11, 6e-11)], points=7)
    with pytest.raises(InputError, match="did not succeed"):
        Calibration.from_result(failed, small_capture)


def test_report_is_one_self_contained_page(tmp_path, small_capture, small_scene):
    """One HTML file: provenance (version, UTC time, every input with its sha256, the settings), a table of
    every capture, the figures as data URIs, and no reference to any other file."""
    pytest.importorskip("matplotlib")
    import hashlib
    import re

    first = calib.save_capture(small_capture, tmp_path / "first.npz")
    second = calib.save_capture(calib.simulate(small_scene, rng=4), tmp_path / "second.npz")
    out = tmp_path / "out" / "report.html"
    assert main(["report", str(first), str(second), "-o", str(out), "--method", "emcee", "--steps", "700",
                 "--walkers", "16", "-q"]) == 0
    assert sorted(p.name for p in out.parent.iterdir()) == ["report.html"]
    page = out.read_text()
    sources = re.findall(r'(?:src|href)\s*=\s*"([^"]*)"', page)
    assert len(sources) == 5 and all(s.startswith("data:image/png;base64,") for s in sources)
    assert "url(" not in page and "<link" not in page and "<script" not in page
    for path in (first, second):
        assert hashlib.sha256(path.read_bytes()).hexdigest() in page and path.name in page
    assert f"fmcw-calib {calib.__version__}" in page and "created (UTC)" in page and "method=emcee" in page
    assert "<th>file</th>" in page and "second.npz</td>" in page and "µm" in page
    assert main(["report", str(first), "-o", str(tmp_path / "dir"), "-q", "--instrument", "bench-7",
                 "--reference-delay-std", "1e-15"]) == 0
    page = (tmp_path / "dir" / "index.html").read_text()
    # the certificate's table: the instrument, the input's sha256, the date and every contribution
    certificate = page[page.index("Uncertainty budget (JCGM 100:2008)"):page.index("<h2>Record")]
    assert "bench-7" in certificate and hashlib.sha256(first.read_bytes()).hexdigest() in certificate
    assert "date (UTC)" in certificate and "white noise" in certificate and "reference delay tau_ref" in certificate
    assert "expanded uncertainty U = 2 u_c" in certificate and "k = 2" in certificate


def test_spectrum_labels_do_not_overlap():
    from calib.report.plots import label_levels

    assert label_levels([0.1, 0.5, 0.9]) == [0, 0, 0]
    assert label_levels([0.10, 0.12, 0.14, 0.40, 0.41]) == [0, 1, 2, 0, 1]


def test_every_figure_has_labels_units_and_a_title(small_prepared):
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from calib.report import plots

    result = calib.calibration.single.calibrate_prepared(small_prepared, "emcee", steps=150, walkers=16)
    axes = [plots.plot_spectrum(small_prepared), plots.plot_peaks(small_prepared, result),
            plots.plot_objective(small_prepared, result),
            plots.plot_repeat([{"uncompensated_distance_m": 6.4998, "distance_m": 6.5}] * 3)]
    for ax in axes:
        assert ax.get_title() and "(" in ax.get_xlabel() and "(" in ax.get_ylabel()
    fig = plots.plot_corner(result)
    assert fig._suptitle.get_text() and all(a.get_xlabel() for a in fig.axes[-2:])
    given = plt.subplots()[1]
    assert plots.plot_spectrum(small_prepared, ax=given) is given
    plt.close("all")


def test_progress_only_on_a_terminal(monkeypatch):
    """tqdm on a (fake) terminal, with its count and ETA; nothing with quiet, on a plain stream, or for a step
    shorter than DELAY_S."""
    from calib.core import progress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    monkeypatch.setattr(progress, "DELAY_S", 0.0)
    progress.configure()
    for _ in progress.tracked(range(3), "work"):
        pass
    drawn = tty.getvalue()
    assert "work:" in drawn and "/3 [00:00<" in drawn, drawn     # the count, the time and the ETA
    progress.configure(quiet=True)
    tty.truncate(0), tty.seek(0)
    with progress.progress(3, "work") as bar:
        bar.update()
    assert tty.getvalue() == ""
    progress.configure()
    monkeypatch.setattr(progress, "DELAY_S", 60.0)
    with progress.progress(3, "work") as bar:
        bar.update()
    assert tty.getvalue() == ""                    # a short step draws nothing
    plain = io.StringIO()
    monkeypatch.setattr(sys, "stderr", plain)
    monkeypatch.setattr(progress, "DELAY_S", 0.0)
    with progress.progress(3, "work") as bar:
        bar.update()
    assert plain.getvalue() == ""


def test_cli_progress_on_a_terminal_not_with_json_or_quiet(rail):
    """A pseudo-terminal on stderr: the bars of a calibration show (the sweep's grid, with its ETA); with -q
    nothing, and with --json stdout holds the JSON object alone."""
    import os
    import pty

    def run(*extra):
        master, slave = pty.openpty()
        env = dict(os.environ, CALIB_PROGRESS_DELAY_S="0", COLUMNS="120")
        proc = subprocess.Popen([sys.executable, "-m", "calib", "calibrate", str(rail[0]), "--points", "5", *extra],
                                stdout=subprocess.PIPE, stderr=slave, env=env)
        os.close(slave)
        chunks = []
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:
                break
            if not chunk:
                break
            chunks.append(chunk)
        out, _ = proc.communicate(timeout=300)
        os.close(master)
        return proc.returncode, out.decode(), b"".join(chunks).decode(errors="replace")

    code, out, err = run()
    assert code == 0 and "sweep grid" in err and ("it/s" in err or "s/it" in err), err
    code, out, err = run("-q")
    assert code == 0 and err == ""
    code, out, err = run("--json")
    assert code == 0 and json.loads(out)["success"] and "sweep grid" in err


def test_quiet_verbose_and_clean_json(rail):
    proc = subprocess.run([sys.executable, "-m", "calib", "calibrate", str(rail[0]), "--json", "-v", "--points", "5"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0
    json.loads(proc.stdout)                           # stdout: the JSON object only
    assert "stages:" in proc.stderr                   # --verbose logs on stderr
    quiet = subprocess.run([sys.executable, "-m", "calib", "calibrate", str(rail[0]), "-q", "--points", "5"],
                           capture_output=True, text=True, timeout=300)
    assert quiet.returncode == 0 and quiet.stderr == ""


def test_notebook_reprs_are_short_and_html_tables(small_capture, small_prepared):
    """Capture, the prepared capture and the result: short text reprs (arrays and records summarised) and a
    small HTML table each; result.summary() is the text ``calib calibrate`` prints."""
    from calib.calibration.single import calibrate_prepared

    result = calibrate_prepared(small_prepared, "brent", order=1)
    big = small_capture.__class__(reference=small_capture.reference, measurement=small_capture.measurement,
                                  fs=small_capture.fs, reference_delay_s=small_capture.reference_delay_s,
                                  metadata={f"key{i}": "x" * 500 for i in range(20)})
    for obj in (small_capture, big, small_prepared, result):
        text = repr(obj)
        assert len(text) < 2000, (type(obj).__name__, len(text))
        page = obj._repr_html_()
        assert page.startswith("<table>") and page.endswith("</table>") and len(page) < 4000
    assert "<array float64 (" in repr(small_capture) and "... (20 keys)" in repr(big)
    page = result._repr_html_()
    for shown in ("coefficient k", f"{result.coefficient:.6e} ± {result.coefficient_std:.2e}", "distance",
                  "FWHM before / after", "status", "converged", "method", "time"):
        assert shown in page, shown
    assert "end face" in small_prepared._repr_html_() and "clock" in repr(small_prepared)
    text = result.summary("title line")
    assert text.splitlines()[0] == "title line" and "coefficient  k = " in text and "distance std (um)" in text


def test_the_cli_prints_the_summary(rail, capsys):
    from calib.cli.main import main

    assert main(["calibrate", str(rail[0]), "--points", "5", "-q"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[1].startswith("method       sweep(5)") and printed[2].startswith("coefficient  k = ")


def test_applying_to_the_prepared_capture_it_was_made_on_is_the_same(small_capture, small_prepared):
    """``calib report`` measures the calibrating capture on its own preparation (no second one)."""
    result = calib.calibration.single.calibrate_prepared(small_prepared)
    calibration = calib.Calibration.from_result(result, small_capture)
    again = calibration.apply(small_capture)
    reused = calibration.apply(small_capture, prepared=small_prepared)
    assert reused.distance_m == again.distance_m and reused.distance_std_m == again.distance_std_m
