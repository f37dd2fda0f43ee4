"""Many captures on Dask (calib batch): a row each, written as each finishes; the same numbers as calibrate."""

import json

import numpy as np
import pytest

import calib
from calib.cli.main import main
from calib.sim.scene import Noise

from conftest import small_table1

pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    folder = tmp_path_factory.mktemp("batch")
    scene = small_table1(noise=Noise(measurement_snr_db=20.0))
    paths = [calib.save_capture(calib.simulate(scene, rng=10 + i), folder / f"run{i}.npz") for i in range(3)]
    data = paths[0].read_bytes()
    cut = folder / "cut.npz"
    cut.write_bytes(data[: len(data) // 3])
    return folder, paths, cut


def _rows(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_keep_going_gives_a_row_each_and_calibrate_s_numbers(captures, tmp_path, capsys):
    folder, paths, cut = captures
    out = tmp_path / "rows.jsonl"
    assert main(["batch", str(folder), "--output", str(out), "--keep-going", "--workers", "2", "-q"]) == 1
    rows = {r["file"]: r for r in _rows(out)}
    assert sorted(rows) == sorted(str(p) for p in [*paths, cut])
    assert "truncated" in rows[str(cut)]["error"] and "coefficient" not in rows[str(cut)]
    for path in paths:
        alone = calib.calibrate(calib.load_capture(path))
        row = rows[str(path)]
        assert row["success"] and row["coefficient"] == pytest.approx(alone.coefficient, rel=1e-9, abs=0)
        assert row["distance_m"] == pytest.approx(alone.distance_m, rel=1e-12) and len(row["sha256"]) == 64
    # --resume runs only what has no row: drop one, run again
    kept = [r for r in _rows(out) if r["file"] != str(paths[1])]
    out.write_text("".join(json.dumps(r) + "\n" for r in kept))
    assert main(["batch", str(folder), "--output", str(out), "--keep-going", "--resume", "--workers", "1"]) == 0
    assert "3 of 4 captures already have a row" in capsys.readouterr().err
    again = _rows(out)
    assert len(again) == 4 and again[-1]["file"] == str(paths[1]) and again[-1]["success"]


def test_the_first_failure_stops_a_batch(captures, tmp_path, capsys):
    _, _, cut = captures
    out = tmp_path / "rows.csv"
    assert main(["batch", str(cut), "--output", str(out), "--workers", "1", "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("calib: error: ") and "truncated" in err and len(err.splitlines()) == 1
    header, row = out.read_text().splitlines()
    assert header.startswith("file,sha256,success,status") and "truncated" in row
    assert main(["batch", str(tmp_path / "nothing*.npz"), "--output", str(out), "-q"]) == 2


def test_python_api_with_an_existing_client(captures):
    distributed = pytest.importorskip("distributed")
    folder, paths, _ = captures
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        rows = calib.batch([str(p) for p in paths[:2]], client=client, method="brent", order=1)
        assert client.status == "running"            # the caller's client is left open
    rows = rows.to_dict("records") if hasattr(rows, "to_dict") else rows
    assert [r["file"] for r in rows] == [str(p) for p in paths[:2]]
    assert all(r["success"] and r["method"].startswith("brent") for r in rows)
    assert np.isfinite([r["coefficient_std"] for r in rows]).all()


def test_a_real_scheduler_and_a_worker_killed_mid_batch(captures, dask_cluster, tmp_path):
    """The same rows on an existing cluster; a worker killed while the batch runs: every row still comes."""
    import os
    import signal

    distributed = pytest.importorskip("distributed")
    folder, paths, _ = captures
    with distributed.Client(dask_cluster, timeout="30s") as client:
        client.wait_for_workers(2, timeout=60)
        pids = list(client.run(os.getpid).values())
        killed = []

        def kill_one(row):
            if not killed:                       # after the first row: a worker dies with work queued
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])

        from calib.calibration.batches import batch_spec, run_batch
        files = [str(p) for p in paths] * 2       # six captures (three files twice)
        rows = list(run_batch(files, batch_spec(calibrate_options={"method": "brent", "order": 1}), client=client,
                              keep_going=True, on_row=kill_one))
    assert killed and len(rows) == 6 and all(r["success"] for r in rows)
    out = tmp_path / "rows.jsonl"
    assert main(["batch", *map(str, paths), "--output", str(out), "--scheduler", dask_cluster, "--method", "brent",
                 "--order", "1", "-q"]) == 0
    by_file = {r["file"]: r for r in _rows(out)}
    for row in rows:
        assert by_file[row["file"]]["coefficient"] == pytest.approx(row["coefficient"], rel=1e-12, abs=0)


def test_batch_joint_groups_by_instrument(captures, tmp_path):
    """Two instruments (reference delays 1 and 1.2 tau) and one lone capture of a third: a joint row for each
    of the first two, each as calibrate_joint gives it; the lone one an error row; exit 1."""
    from calib.sim.scene import Reference

    folder, paths, _ = captures
    scene = small_table1(noise=Noise(measurement_snr_db=20.0))
    other = scene.replace(reference=Reference(tau_ref_s=1.2 * scene.reference.tau_ref_s))
    third = scene.replace(reference=Reference(tau_ref_s=0.8 * scene.reference.tau_ref_s))
    extra = [calib.save_capture(calib.simulate(other, rng=30 + i), tmp_path / f"b{i}.npz") for i in range(2)]
    lone = calib.save_capture(calib.simulate(third, rng=40), tmp_path / "lone.npz")
    out = tmp_path / "joint.jsonl"
    files = [str(p) for p in (*paths[:2], *extra, lone)]
    assert main(["batch", *files, "--joint", "--output", str(out), "--workers", "2", "-q"]) == 1
    rows = _rows(out)
    assert len(rows) == 3
    by_files = {tuple(r["instrument"]["files"]): r for r in rows}
    first = by_files[tuple(files[:2])]
    direct = calib.calibrate_joint([calib.load_capture(p) for p in paths[:2]], labels=files[:2])
    assert first["success"] and first["coefficient"] == pytest.approx(direct.coefficient, rel=1e-9, abs=0)
    assert by_files[tuple(files[2:4])]["success"]
    assert "only capture of its instrument" in by_files[(files[4],)]["error"]
