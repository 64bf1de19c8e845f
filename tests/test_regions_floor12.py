"""Noise-free regions that stop short of the floor (issue #20 item 3): the element finish's stop says
where the residual left lies, and the finish itself reaches the floor from inside the truth's basin.

The plate: P1 triangles on 2 x 1, clamped at x = 0, E -40 % in the square x 2/3..1, y 1/3..2/3
(50 of 900 triangles), 6 exact modes at 20 random sensors (the truth is used only to make the data and
to score). Measured in ``docs/notes/floor12.md``: the default call stops short there, in a basin of
the misfit around a region smaller and stronger than the patch."""
import numpy as np
import pytest
import skfem

import skfem_update as su
import skfem_update.methods.regions as R
from skfem_update.methods.refine import SEEN, Budget, Fit, MeshAdjacency, Partition, _weak_share, polish_elements
from skfem_update.model.forms import plane_stress_forms
from skfem_update.model.geometry import element_measures


def _plate(nx=30, seed=0):
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, nx + 1), np.linspace(0, 1, nx // 2 + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = plane_stress_forms(nu=0.3)
    model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())
    c = model.points[model.cells].mean(axis=1)
    patch = np.flatnonzero((c[:, 0] > 2 / 3) & (c[:, 0] < 1) & (c[:, 1] > 1 / 3) & (c[:, 1] < 2 / 3))
    E = model.parameters["E"].copy()
    E[patch] *= 0.6
    rng = np.random.default_rng(seed)
    labels = [lab for lab in model.dof_labels()]
    dofs = [labels[i] for i in sorted(rng.choice(len(labels), 20, replace=False))]
    data = su.ModalData.from_model(model.with_parameters(E=E), modes=range(6), dofs=dofs)
    return model, data, patch


def test_the_weak_share_counts_the_directions_seen_and_the_step_along_them():
    """A residual whose removable part lies in one direction seen at 1e-5 of the strongest: all of it
    beyond the seen directions; one seen at 1e-2 with coefficient 1e-2: a unit log-change step."""
    W, Zt = np.eye(4), np.eye(4)
    s = np.array([1.0, 1e-2, 1e-5, 1e-7])
    assert _weak_share((W, s, Zt), np.array([0.0, 0.0, 1.0, 0.0])) == (2, 4, 1.0, 0.0)
    k, m, share, step = _weak_share((W, s, Zt), np.array([0.0, 1e-2, 0.0, 0.0]), w=np.full(4, 2.0))
    assert (k, m, share) == (2, 4, 0.0) and step == pytest.approx(0.5)
    assert SEEN == 1e-3


def test_a_noise_free_plate_reaches_the_floor_or_says_where_its_residual_lies():
    """The default call on the 900-triangle plate: either converged at the floor with issue #20 item
    3's noise-free targets (share >= 0.9 in the patch + one ring, patch mean within 5 %, frequency
    error >= 100x down), or short of it with the finish's words: how many directions the data see
    at the stop, the share of the residual beyond them and the Gauss-Newton step along them."""
    model, data, patch = _plate()
    res = su.update(model, data, parameters=["E"])
    s = res.summary()
    w = element_measures(model)
    ch = res.changes["E"]
    mean = float(np.sum(ch[patch] * w[patch]) / np.sum(w[patch]))
    if res.status == "converged":
        share = R.share_inside(model, ch, patch, rings=1)
        assert share >= 0.9 and abs(mean + 0.4) <= 0.05 * 0.4
        assert s["max_frequency_error_before"] >= 100 * s["max_frequency_error_after"]
        return
    assert res.status in ("stalled", "max_iter", "not_identifiable")
    assert "directions of the element changes" in res.status_reason
    words = res.status_reason.split("the data see ")[1]
    k, m = int(words.split(" of the ")[0]), int(words.split(" of the ")[1].split(" ")[0])
    assert 0 < k <= m


def test_the_finish_reaches_the_floor_from_inside_the_truths_basin(monkeypatch):
    """The same plate, the element finish started from the truth's patch at -37 % (the truth -40 %):
    the floor in at most 2 Jacobians and 4 eigen-solutions, the patch mean within 1 % -- the finish
    converges where its start lies in the truth's basin; short of the floor elsewhere is the start's
    basin, not the finish's steps (``docs/notes/floor12.md``)."""
    model, data, patch = _plate()
    cap = {}
    orig = R._finish

    def finish(prob, out, lo, hi, rule, counters, budget, rings, log, max_iter=8):
        cap.update(prob=prob, lo=lo, hi=hi, rule=rule)
        orig(prob, out, lo, hi, rule, counters, budget, rings, log, max_iter)

    monkeypatch.setattr(R, "_finish", finish)
    su.update(model, data, parameters=["E"])
    prob, rule = cap["prob"], cap["rule"]
    labels = np.zeros(model.nelements, dtype=np.int64)
    labels[patch] = 1
    part = Partition(labels=labels, factors=np.array([-0.37]))
    counters = {}
    x, p, why = polish_elements(prob, Fit(point=prob.at(part.x), partition=part), cap["lo"], cap["hi"], rule,
                                MeshAdjacency(model.cells, model.points.shape[0], model.cell_type), counters,
                                Budget(counters, 2, 4), measure=element_measures(model), ring_scale=R.RING_SCALE)
    w = element_measures(model)
    assert why == "floor" and rule.at_floor(p.cost)
    assert counters["jacobians"] <= 2 and counters["eigensolutions"] <= 4
    assert abs(float(np.sum(x[patch] * w[patch]) / np.sum(w[patch])) + 0.4) <= 0.004


def test_the_second_start_leaves_the_small_strong_basin():
    """The default call on the 900-triangle plate: the search's region (30 elements at -61 % for the
    50-element patch at -40 %) is a local minimum of the region-level misfit; the second start from it
    grown by a facet ring ends in the truth's basin: patch mean within 5 % of the truth, share >= 0.9,
    the frequency error >= 100x down (before the second start: mean -31 %)."""
    model, data, patch = _plate()
    res = su.update(model, data, parameters=["E"])
    s = res.summary()
    w = element_measures(model)
    ch = res.changes["E"]
    assert "a second start from the regions grown by a facet ring" in res.message or res.status == "converged"
    assert abs(float(np.sum(ch[patch] * w[patch]) / np.sum(w[patch])) + 0.4) <= 0.05 * 0.4
    assert R.share_inside(model, ch, patch, rings=1) >= 0.9
    assert s["max_frequency_error_before"] >= 100 * s["max_frequency_error_after"]
