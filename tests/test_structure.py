"""Module boundaries and contracts: no import cycles, no private names across modules, one estimator
contract, one result type whose flags follow from its status."""

import ast
import dataclasses
import pathlib
import sys

import pytest

import estimators
from calib import Status
from calib.calibration import calibrate_prepared

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("calib", "estimators")


def _modules() -> dict[str, pathlib.Path]:
    mods = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return mods


def _imports(name: str, path: pathlib.Path, mods) -> list[tuple[str, str | None]]:
    """(module imported, name imported from it) for every import in the file, in functions too."""
    out = []
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(a.name, None) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")[: len(package.split(".")) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            for a in node.names:
                out.append((f"{module}.{a.name}", None) if f"{module}.{a.name}" in mods else (module, a.name))
    return out


def _graph():
    mods = _modules()
    edges, private = {m: set() for m in mods}, []
    for name, path in mods.items():
        for module, imported in _imports(name, path, mods):
            target = module
            while target and target not in mods:
                target = target.rpartition(".")[0]
            if not target or target == name:
                continue
            edges[name].add(target)
            if imported and imported.startswith("_") and not imported.startswith("__"):
                private.append(f"{name} imports {imported} from {target}")
            if target.rpartition(".")[2].startswith("_") and not target.rpartition(".")[2].startswith("__"):
                private.append(f"{name} imports the private module {target}")
    return edges, private


def test_no_import_cycles():
    edges, _ = _graph()
    state: dict[str, int] = {}   # 1 on the current path, 2 done

    def visit(node, path):
        state[node] = 1
        for nxt in sorted(edges[node]):
            if state.get(nxt) == 1:
                raise AssertionError("import cycle: " + " -> ".join(path[path.index(nxt):] + [nxt]))
            if nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = 2

    for module in sorted(edges):
        if module not in state:
            visit(module, [module])


def test_no_private_names_across_modules():
    _, private = _graph()
    assert private == []


def test_the_checker_sees_a_cycle(tmp_path, monkeypatch):
    """The cycle test can fail: two modules importing each other inside functions are found."""
    for package in PACKAGES:
        (tmp_path / package).mkdir()
        (tmp_path / package / "__init__.py").write_text("")
    (tmp_path / "calib" / "a.py").write_text("def f():\n    from .b import g\n")
    (tmp_path / "calib" / "b.py").write_text("def g():\n    from calib.a import f\n")
    (tmp_path / "estimators" / "c.py").write_text("from calib.a import _hidden\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    with pytest.raises(AssertionError, match="calib.a -> calib.b -> calib.a"):
        test_no_import_cycles()
    assert _graph()[1] == ["estimators.c imports _hidden from calib.a"]


@pytest.mark.parametrize("name", estimators.METHODS)
def test_every_estimator_meets_the_contract(name):
    """A frozen dataclass of settings only, with its method name, and ``minimize(objective, bounds)``."""
    estimator = estimators.get(name)
    assert isinstance(estimator, estimators.Estimator)
    assert type(estimator).name == name and "name" not in {f.name for f in dataclasses.fields(estimator)}
    first = dataclasses.fields(estimator)[0].name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(estimator, first, None)


def test_success_and_message_follow_the_status(small_prepared):
    result = calibrate_prepared(small_prepared, "nlopt", algorithm="LN_COBYLA")
    assert result.success and result.message.startswith(Status.CONVERGED.value) and "nlopt code" in result.message
    edge = result.with_status(Status.EDGE)
    assert not edge.success and edge.message == Status.EDGE.value
    record = edge.to_dict()
    assert record["success"] is False and record["status"] == "edge" and record["message"] == Status.EDGE.value


def test_gradient_evaluations_are_counted_apart(small_prepared, small_scene):
    k0 = small_scene.coefficient
    bounds = [(0.3 * k0, 3 * k0)]
    grid = estimators.Optimistix().grid
    bfgs = calibrate_prepared(small_prepared, "optimistix", bounds=bounds, order=1)
    assert bfgs.nit > 0 and bfgs.njev == bfgs.nit
    # the start grid, one value per step, the value at the solution, the final report
    assert bfgs.nfev == grid + bfgs.nit + 2
    golden = calibrate_prepared(small_prepared, "optimistix", bounds=bounds, order=1, solver="golden")
    assert golden.njev == 0 and golden.nfev == grid + golden.nit + 2
    assert calibrate_prepared(small_prepared, "brent", bounds=bounds, order=1).njev == 0


def test_result_repr_is_short_and_readable(small_prepared):
    result = calibrate_prepared(small_prepared, "emcee", walkers=16, steps=40)
    text = repr(result)
    assert len(text) < 2300 and len(text.splitlines()) < 45            # a line a set field
    lines = dict(line.strip().split(": ", 1) for line in text.splitlines())
    assert lines["status"] == "chain_short" and lines["success"] == "False"
    assert float(lines["distance_m"]) == result.distance_m            # floats in full
    assert lines["samples"].startswith("<array float64")               # arrays summarised
    assert "grid" not in lines                                          # unset fields left out


def test_a_default_calibration_imports_no_jax_scipy_or_dask():
    """The first calibration in a fresh process pays only for what it runs (issue: lazy imports)."""
    import subprocess
    import sys

    code = ("import sys, calib; from calib.scene import Noise\n"
            "scene = calib.preset('paper-table1').replace(fs_hz=1e6, noise=Noise(measurement_snr_db=20.0))\n"
            "assert calib.calibrate(calib.simulate(scene, rng=1)).success\n"
            "print(sorted(m for m in ('jax', 'scipy', 'distributed', 'matplotlib', 'h5py', 'httpx', 'sqlalchemy') "
            "if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
