"""Module boundaries and contracts: the layer order of the packages, no import cycles, no private names across
modules, one estimator contract, one result type whose flags follow from its status."""

import ast
import dataclasses
import pathlib
import sys

import pytest

import estimators
from calib import Status
from calib.calibration.single import calibrate_prepared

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


LAYERS = {
    "calib.core": 0,
    "calib.dsp": 1, "calib.io": 1, "calib.sim": 1,
    "calib.pipeline": 2,
    "estimators": 3,
    "calib.calibration": 4,
    "calib.report": 5, "calib.service": 5,
    "calib.cli": 6,
    "calib.__main__": 7,
    "calib": 7,
}
"""The layer of each package: a module imports modules of its own package and of packages in lower layers only.
Packages of one layer are siblings and do not import each other; ``calib.__main__`` belongs to the command line,
which nothing else imports; ``calib`` itself (its ``__init__``, the public API) sits on top, imported by none
of the packages."""
ONLY_FROM = {"calib.cli": {"calib.cli", "calib.__main__"}, "calib": set()}
"""Packages that only these may import (beyond the layer rule): the command line, and the public API."""


def package_of(module: str) -> str:
    """The entry of :data:`LAYERS` ``module`` belongs to: the longest that is it or a package above it."""
    for name in sorted(LAYERS, key=len, reverse=True):
        if module == name or module.startswith(name + "."):
            return name
    raise AssertionError(f"{module} is in no package of the layer table: add its package to LAYERS")


def layer_violations() -> list[str]:
    edges, _ = _graph()
    found = []
    for module, targets in sorted(edges.items()):
        here = package_of(module)
        for target in sorted(targets):
            there = package_of(target)
            if there == here:
                continue
            if here not in ONLY_FROM.get(there, {here}):
                found.append(f"{module} imports {target}: nothing in {here} may import {there}")
            elif LAYERS[there] >= LAYERS[here]:
                kind = "a sibling" if LAYERS[there] == LAYERS[here] else "a higher layer"
                found.append(f"{module} ({here}, layer {LAYERS[here]}) imports {target} ({there}, layer "
                             f"{LAYERS[there]}): {kind}")
    return found


def test_packages_import_only_their_own_and_lower_layers():
    assert layer_violations() == []


def test_every_module_is_in_a_package_of_the_table():
    for module in _modules():
        package_of(module)
    assert set(LAYERS) - {"calib", "calib.__main__"} <= set(_modules())


def test_the_layer_checker_sees_every_kind_of_violation(tmp_path, monkeypatch):
    """The layer test can fail: an import upwards, one between siblings, one of the command line and one of the
    public API from inside are each reported; imports downwards and within a package are not."""
    for package in ("calib", "calib/core", "calib/dsp", "calib/io", "calib/pipeline", "calib/cli", "estimators"):
        (tmp_path / package).mkdir(parents=True)
        (tmp_path / package / "__init__.py").write_text("")
    (tmp_path / "calib" / "core" / "a.py").write_text("def f():\n    from calib.pipeline.b import g\n")
    (tmp_path / "calib" / "pipeline" / "b.py").write_text("from calib.core.a import f\nfrom .c import h\n"
                                                          "def g():\n    import calib.cli.d\n")
    (tmp_path / "calib" / "pipeline" / "c.py").write_text("from calib import prepare\n")
    (tmp_path / "calib" / "dsp" / "e.py").write_text("from ..io import k\n")
    (tmp_path / "calib" / "io" / "k.py").write_text("import numpy\n")
    (tmp_path / "calib" / "cli" / "d.py").write_text("import estimators\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert layer_violations() == [
        "calib.core.a (calib.core, layer 0) imports calib.pipeline.b (calib.pipeline, layer 2): a higher layer",
        "calib.dsp.e (calib.dsp, layer 1) imports calib.io.k (calib.io, layer 1): a sibling",
        "calib.pipeline.b imports calib.cli.d: nothing in calib.pipeline may import calib.cli",
        "calib.pipeline.c imports calib: nothing in calib.pipeline may import calib",
    ]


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
    assert len(text) < 2600 and len(text.splitlines()) < 48            # a line a set field
    lines = dict(line.strip().split(": ", 1) for line in text.splitlines())
    assert lines["status"] == "chain_short" and lines["success"] == "False"
    assert float(lines["distance_m"]) == result.distance_m            # floats in full
    assert lines["samples"].startswith("<array float64")               # arrays summarised
    assert "grid" not in lines                                          # unset fields left out


def test_a_default_calibration_imports_no_jax_scipy_or_dask():
    """The first calibration in a fresh process pays only for what it runs (issue: lazy imports)."""
    import subprocess
    import sys

    code = ("import sys, calib; from calib.sim.scene import Noise\n"
            "scene = calib.preset('paper-table1').replace(fs_hz=1e6, noise=Noise(measurement_snr_db=20.0))\n"
            "assert calib.calibrate(calib.simulate(scene, rng=1)).success\n"
            "print(sorted(m for m in ('jax', 'scipy', 'distributed', 'matplotlib', 'h5py', 'httpx', 'sqlalchemy') "
            "if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
