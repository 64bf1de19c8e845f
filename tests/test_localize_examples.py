"""Small, fast versions of the localization examples (examples/localize_plate.py, localize_bracket.py).

The default call ``su.update(model, data, parameters=["E"])`` on a ~2,000-DOF plate (1,924
triangles, 29-element patch: 1.5 % as at 20,400 DOF) and a ~2,600-DOF solid block (3,600 tets,
54-element ball) with E -40 % in the patch, 6 noise-free modes, ~40 sensors. Full sizes:
benchmarks/bench_localize.py.
"""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent


def _example(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _patch_radius(model, patch):
    dim = model.points.shape[1]
    lo, hi = model.points.min(axis=0), model.points.max(axis=0)
    unit = np.pi if dim == 2 else 4 * np.pi / 3
    return (patch.size / model.nelements * np.prod(hi - lo) / unit) ** (1 / dim)


def _run(name, **kw):
    mod = _example(name)
    case = mod.build_case(**kw)
    res = mod.run(case)
    return mod, case, res


@pytest.fixture(scope="module")
def plate():
    return _run("localize_plate", ndofs=2000, patch_elements=29)


@pytest.fixture(scope="module")
def solid():
    return _run("localize_bracket", ndofs=2600)


def test_bracket_case_shape():
    lb = _example("localize_bracket")
    case = lb.build_case(ndofs=2600)
    assert case.model.ndofs == 2625 and case.model.nelements == 3600
    assert case.patch.size == 54
    assert len(case.data.frequencies_hz) == 6 and len(case.data.dofs) == 42
    f_truth = case.data.frequencies_hz
    f_model, _ = case.model.modes(6)
    assert np.all(f_truth < f_model)                   # a softer patch lowers every frequency
    assert np.all(np.diff(f_model) > 1e-3 * f_model[1:])    # no repeated pair (non-square section)


@pytest.mark.parametrize("which", ["plate", "solid"])
def test_default_call_localizes_the_patch(which, request):
    mod, case, res = request.getfixturevalue(which)
    res.summary()                       # the summary of a region result serializes
    assert res.method == "regions"
    share = mod.patch_share(case.model, res.changes["E"], case.patch)
    assert share >= 0.6, f"share of |dE| in the patch + 1 ring {share:.2f}"
    assert res.regions, "no region reported"
    cen = case.model.points[case.model.cells].mean(axis=1)[case.patch].mean(axis=0)
    d = np.linalg.norm(np.asarray(res.regions[0]["centroid"]) - cen)
    assert d <= 2 * _patch_radius(case.model, case.patch)


@pytest.mark.parametrize("which", ["plate", "solid"])
def test_default_call_reduces_frequency_error_to_the_noise_level(which, request):
    """The largest frequency error falls >= 10x (measured: plate 81x, solid 1,057x)."""
    mod, case, res = request.getfixturevalue(which)
    s = res.summary()
    e0, e1 = s["max_frequency_error_before"], s["max_frequency_error_after"]
    assert e0 >= 10 * e1, f"max frequency error {e0:.3e} -> {e1:.3e} ({e0 / e1:.1f}x)"
