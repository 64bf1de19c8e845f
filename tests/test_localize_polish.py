"""The element-level finish of the region search (``refine.polish_elements``) and the shared BIC
(``optimize.selection``): exact recovery when the linearization is exact, no fitting of noise, and
the default call on a small plate.

The FE case is a small version of ``benchmarks/bench_regions.py``; the truth model makes the data
and is used only to score."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest
import skfem

from skfem_update.methods.refine import Budget, Fit, MeshAdjacency, Partition, StopRule, polish_elements
from skfem_update.methods.regions import share_inside
from skfem_update.optimize.selection import bic, bic_need
from conftest import LinearInLogStiffness

ROOT = Path(__file__).resolve().parent.parent


# ------------------------------------------------------------------ the BIC
def test_bic_need_is_the_decrease_at_which_the_bic_ties():
    for n, rss, dk in ((234, 10.0, 1.0), (30, 1e-6, 2.0), (500, 3.0, 7.5)):
        need = bic_need(rss, n, dk)
        np.testing.assert_allclose(bic(rss - need, n, dk), bic(rss, n, 0), rtol=0, atol=1e-9)
        need = bic_need(100.0, n, dk, sigma2=2.0)
        assert need == pytest.approx(2.0 * dk * np.log(n))
        np.testing.assert_allclose(bic(100.0 - need, n, dk, 2.0), bic(100.0, n, 0, 2.0), rtol=1e-12)


def test_stop_rule_uses_the_shared_bic():
    rule = StopRule(n=120, whitened=False, cost0=4.0)
    assert rule.need(2.0, 3.0) == pytest.approx(bic_need(2.0, 120, 3.0))
    wrule = StopRule(n=120, whitened=True, cost0=4.0)
    assert wrule.need(2.0, 3.0) == pytest.approx(3.0 * np.log(120))


@pytest.mark.parametrize("args, word", [((1.0, 0, 1), "residual"), ((-1.0, 10, 1), ">= 0"),
                                        ((1.0, 10, 1, 0.0), "variance")])
def test_bic_rejects_bad_input(args, word):
    with pytest.raises(ValueError, match=word):
        bic(*args)


# ------------------------------------------------------------------ the finish on a linear problem
def _setup(noise=0.0, n_rows=80, seed=3):
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 1, 13), np.linspace(0, 1, 13))
    cells = mesh.t.T
    cen = mesh.p[:, mesh.t].mean(axis=1).T
    n = cells.shape[0]
    core = np.sort(np.argsort(np.linalg.norm(cen - [0.55, 0.4], axis=1))[:6])
    mask = np.zeros(n, dtype=bool)
    mask[core] = True
    truth = np.flatnonzero(MeshAdjacency(cells).grow_facets(mask, 1))          # the core and its facet ring
    u_true = np.zeros(n)
    u_true[truth] = np.log(0.6)
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n_rows, n))
    prob = LinearInLogStiffness(A, u_true, noise * rng.standard_normal(n_rows))
    return cells, n, truth, core, prob


def _partition(n, elements, factor):
    labels = np.zeros(n, dtype=np.int64)
    labels[elements] = 1
    return Partition(labels=labels, factors=np.array([factor]))


def test_polish_fixes_the_size_change_split_of_a_region_exactly():
    """A region smaller and stronger than the truth (its 6 core elements at -55 % for -40 % in the
    core and its facet ring): the element finish inside the region and two rings reaches the floor
    at the truth, the second ring unchanged."""
    cells, n, truth, core, prob = _setup()
    adj = MeshAdjacency(cells)
    assert truth.size > 2 * core.size
    part = _partition(n, core, -0.55)
    rule = StopRule(n=80, whitened=False, cost0=prob.at(np.zeros(n)).cost)
    counters = {}
    x, pt, why = polish_elements(prob, Fit(point=prob.at(part.x), partition=part), np.full(n, -1.0),
                                 np.full(n, np.inf), rule, adj, counters, Budget(counters, 5, 20), rings=2)
    assert why == "floor" and rule.at_floor(pt.cost)
    np.testing.assert_allclose(x[truth], -0.4, atol=1e-5)
    assert np.all(x[np.setdiff1d(np.arange(n), truth)] == pytest.approx(0.0, abs=1e-5))
    assert counters["jacobians"] <= 2 and counters["eigensolutions"] <= 6


def test_polish_does_not_fit_noise_with_element_parameters():
    """Unknown variance (no std), data = truth + noise, start at the true partition: no singular
    direction pays its BIC price, nothing moves."""
    cells, n, truth, _core, prob = _setup(noise=1e-2)
    part = _partition(n, truth, -0.4)
    rule = StopRule(n=80, whitened=False, cost0=prob.at(np.zeros(n)).cost)
    counters = {}
    x, pt, why = polish_elements(prob, Fit(point=prob.at(part.x), partition=part), np.full(n, -1.0),
                                 np.full(n, np.inf), rule, MeshAdjacency(cells), counters, Budget(counters, 5, 20))
    assert why == "no significant step"
    np.testing.assert_array_equal(x, part.x)
    assert counters.get("eigensolutions", 0) == 0


# ------------------------------------------------------------------ the default call
def _example(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_default_call_with_the_finish_on_an_edge_plate(monkeypatch):
    """2,000-DOF plate, 29-element patch on the bottom edge, exact data, the boundary relaxation
    switched off (the element finish is the fallback): located (share >= 0.9), the largest
    frequency error >= 100x down; not called converged short of the floor."""
    import functools

    import skfem_update.methods.regions as loc

    monkeypatch.setattr(loc, "localize_regions", functools.partial(loc.localize_regions, relax=False))
    lp = _example("localize_plate")
    case = lp.build_case(2000, patch_elements=29, seed=1, where="edge")
    res = lp.run(case)
    ch = res.changes["E"]
    s = res.summary()
    assert res.method == "regions"
    assert share_inside(case.model, ch, case.patch, 1) >= 0.9
    assert s["max_frequency_error_before"] / s["max_frequency_error_after"] >= 100
    assert "element finish" in res.message
    if res.cost["residual_ratio"] > 1e-6:
        assert res.status != "converged" and "above its floor" in res.message
