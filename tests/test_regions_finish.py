"""Regions that finish (issue #20 item 3): the relaxed field rounded back to regions.

``refine.relax_and_round`` relaxes the boundary of the regions (one parameter per boundary element,
one per region core), takes Levenberg-Marquardt steps and rounds the boundary back, checked on the
model. The unit
tests use a residual linear in ``u = ln(1 + x)`` (the relaxed problem is then solved exactly); the
default-call test builds its data from a separate truth model and scores against the truth only."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest
import skfem

from skfem_update.methods.refine import (
    Budget,
    Fit,
    MeshAdjacency,
    Partition,
    StopRule,
    _facet_components,
    _split_components,
    relax_and_round,
)
from skfem_update.methods.regions import share_inside
from skfem_update.model.geometry import element_measures
from conftest import LinearInLogStiffness

ROOT = Path(__file__).resolve().parent.parent


def _grid(n=12):
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    return mesh.t.T, mesh.p[:, mesh.t].mean(axis=1).T


def test_facet_components_split_two_patches():
    cells, cen = _grid()
    adj = MeshAdjacency(cells, cell_type="triangle")
    a = np.linalg.norm(cen - [0.2, 0.2], axis=1) < 0.12
    b = np.linalg.norm(cen - [0.75, 0.7], axis=1) < 0.12
    lab = _facet_components(adj, a | b)
    assert lab.max() == 2
    assert len(set(lab[a])) == 1 and len(set(lab[b])) == 1 and lab[a][0] != lab[b][0]
    assert np.all(lab[~(a | b)] == 0)


def test_split_gives_each_patch_its_own_factor_and_keeps_specks_with_their_patch():
    cells, cen = _grid()
    adj = MeshAdjacency(cells, cell_type="triangle")
    a = np.linalg.norm(cen - [0.2, 0.2], axis=1) < 0.12
    b = np.linalg.norm(cen - [0.75, 0.7], axis=1) < 0.12
    # an element touching patch a by a vertex only
    speck = np.flatnonzero(adj.grow(a, 1) & ~adj.grow_facets(a, 1))[0]
    labels = np.zeros(a.size, dtype=np.int64)
    labels[a | b] = 1
    labels[speck] = 1
    part = _split_components(Partition(labels=labels, factors=np.array([-0.3])), adj)
    assert part.n_regions == 2
    np.testing.assert_allclose(part.factors, [-0.3, -0.3])
    assert len(set(part.labels[a])) == 1 and len(set(part.labels[b])) == 1
    assert part.labels[speck] == part.labels[a][0] != part.labels[b][0]


def test_relax_and_round_finishes_a_displaced_region_exactly():
    """From a region displaced from the truth patch, the boundary relaxation and rounding reach
    the floor with the truth's elements and factor, within the budget."""
    cells, n, truth, prob = _patch_problem()
    fit, why, counters = _relax_from_displaced(prob, cells, n, (4, 30))
    assert why == "floor"
    np.testing.assert_array_equal(np.flatnonzero(fit.partition.labels), np.sort(truth))
    np.testing.assert_allclose(fit.partition.factors, [-0.4], atol=1e-5)
    assert counters["jacobians"] <= 4 and counters["eigensolutions"] <= 30


def _example(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def lp():
    return _example("localize_plate")


def test_default_call_reaches_the_floor_on_an_edge_plate(lp):
    """2,000-DOF plate, 29-element patch on the bottom edge (E -40 %), 6 exact modes at 38 sensors:
    the default call ends converged (the residual at its floor), one region, its mean change within
    5 % of the truth, share >= 0.9, the largest frequency error >= 100x down."""
    case = lp.build_case(2000, patch_elements=29, seed=0, where="edge")
    res = lp.run(case)
    ch = res.changes["E"]
    s = res.summary()
    meas = element_measures(case.model)
    p_mean = float(np.sum(ch[case.patch] * meas[case.patch]) / meas[case.patch].sum())
    assert res.method == "regions"
    assert res.status == "converged", res.status_reason
    assert res.cost["residual_ratio"] <= 1e-6
    assert share_inside(case.model, ch, case.patch, 1) >= 0.9
    assert abs(p_mean - case.change) <= 0.05 * abs(case.change)
    assert abs(res.regions[0]["mean_change"] - case.change) <= 0.05 * abs(case.change)
    assert s["max_frequency_error_before"] / s["max_frequency_error_after"] >= 100


def _patch_problem(n_res=80, seed=3):
    cells, cen = _grid()
    n = cells.shape[0]
    truth = np.argsort(np.linalg.norm(cen - [0.55, 0.4], axis=1))[:14]
    u_true = np.zeros(n)
    u_true[truth] = np.log(0.6)
    prob = LinearInLogStiffness(np.random.default_rng(seed).standard_normal((n_res, n)), u_true)
    return cells, n, truth, prob


def _relax_from_displaced(prob, cells, n, budget):
    """relax_and_round from a 10-element region displaced from the truth patch, factor -0.3:
    (fit, stop reason, counters)."""
    cen = _grid()[1]
    start = np.argsort(np.linalg.norm(cen - [0.52, 0.41], axis=1))[:10]
    labels = np.zeros(n, dtype=np.int64)
    labels[start] = 1
    part = Partition(labels=labels, factors=np.array([-0.3]))
    rule = StopRule(n=80, whitened=False, cost0=prob.at(np.zeros(n)).cost)
    counters = {}
    fit, why = relax_and_round(prob, Fit(point=prob.at(part.x), partition=part), np.full(n, -1.0),
                               np.full(n, np.inf), rule, MeshAdjacency(cells, cell_type="triangle"), counters,
                               Budget(counters, *budget))
    return fit, why, counters


def test_factor_steps_on_a_chord_take_one_eigensolution_a_step():
    """The region factors refitted from the columns of a Jacobian taken at another point (the
    chord of the boundary passes) and their secant update: the floor in at most 3 eigen-solutions,
    where forward differences spend K + 1 = 2 per step."""
    from skfem_update.methods.refine import _factor_steps

    cells, n, truth, prob = _patch_problem()
    labels = np.zeros(n, dtype=np.int64)
    labels[truth] = 1
    part = Partition(labels=labels, factors=np.array([-0.25]))
    rule = StopRule(n=80, whitened=False, cost0=prob.at(np.zeros(n)).cost)
    lo, hi = np.full(n, -1.0), np.full(n, np.inf)
    x_chord = Partition(labels=labels, factors=np.array([-0.1])).x      # the chord: another point
    chord = (prob.jacobian_at(prob.at(x_chord)), np.arange(n))
    counters = {}
    fit, _ = _factor_steps(prob, Fit(point=prob.at(part.x), partition=part), lo, hi, rule, counters,
                           Budget(counters, 0, 10), chord=chord)
    assert rule.at_floor(fit.point.cost)
    np.testing.assert_allclose(fit.partition.factors, [-0.4], atol=1e-6)
    assert counters["eigensolutions"] <= 3
    # without the chord: difference columns, two eigen-solutions a step
    counters = {}
    fit, _ = _factor_steps(prob, Fit(point=prob.at(part.x), partition=part), lo, hi, rule, counters,
                           Budget(counters, 0, 10))
    assert rule.at_floor(fit.point.cost) and counters["eigensolutions"] % 2 == 0


def test_relax_and_round_reuses_its_last_jacobian_across_passes():
    """Each pass's first step runs on the previous pass's last Jacobian (it covers the band: the
    Jacobians span the regions and two facet rings), so a pass of two steps costs one Jacobian, and
    the passes end with the factors finished (the labels right, the floor reached)."""
    cells, n, truth, prob = _patch_problem()
    calls = []
    jac = prob.jacobian_at

    def counted(point, cols=None):
        calls.append(None if cols is None else len(cols))
        return jac(point, cols)
    prob.jacobian_at = counted
    fit, why, counters = _relax_from_displaced(prob, cells, n, (10, 40))
    assert why == "floor"
    np.testing.assert_array_equal(np.flatnonzero(fit.partition.labels), np.sort(truth))
    passes = counters["roundings"]
    assert counters["jacobians"] == len(calls) <= passes + 1      # 2 steps a pass, one fresh Jacobian


def _fine_mesh_problem(seed=0, n_grid=24):
    """A mesh much finer than the data resolve: 30 smooth responses, a truth disk of radius 0.25 (~220
    elements of 1,152 at ``n_grid`` 24: one element's move is worth ~1/150 of the misfit, below the
    price of one decision), the search's region the inner disk of radius 0.15."""
    cells, cen = _grid(n_grid)
    n = cells.shape[0]
    d = np.linalg.norm(cen - [0.5, 0.5], axis=1)
    truth, start = np.flatnonzero(d < 0.25), np.flatnonzero(d < 0.15)
    u_true = np.zeros(n)
    u_true[truth] = np.log(0.6)
    # smooth responses (as a fine mesh's columns are: neighbours respond alike), 30 of them
    rng = np.random.default_rng(seed)
    k, phase = rng.uniform(-2.5 * np.pi, 2.5 * np.pi, (30, 2)), rng.uniform(0, 2 * np.pi, 30)
    A = np.cos(k @ cen.T + phase[:, None])
    prob = LinearInLogStiffness(A, u_true)
    labels = np.zeros(n, dtype=np.int64)
    labels[start] = 1
    part = Partition(labels=labels, factors=np.array([-0.4]))
    return cells, n, truth, prob, part


def _assert_grew_towards(fit, part, truth, n, outside):
    """The region of ``fit`` grew from ``part`` towards the truth disk: most of what was missing
    joined (less than 60 % left out), and its elements outside the truth are fewer than ``outside``
    times those inside."""
    inside = np.zeros(n, dtype=bool)
    inside[truth] = True
    got = fit.partition.labels > 0
    missing0 = np.count_nonzero(inside & (part.labels == 0))
    assert np.count_nonzero(inside & ~got) < 0.6 * missing0
    assert np.count_nonzero(got & ~inside) < outside * np.count_nonzero(got & inside)


def test_boundary_moves_in_groups_where_no_single_element_pays(monkeypatch):
    """On a mesh finer than the data resolve no single element's move pays the price of a decision;
    stretches of the boundary moved together (``refine.MAX_GROUP``: the largest group size) do, and
    bring the region to the truth disk. Without groups the search can only refit the factor."""
    from skfem_update.methods import refine
    from skfem_update.methods.refine import _candidates, _greedy_moves, _Linear, refine_partition

    cells, n, truth, prob, part = _fine_mesh_problem()
    adj = MeshAdjacency(cells, cell_type="triangle")
    rule = StopRule(n=30, whitened=False, cost0=prob.at(np.zeros(n)).cost)
    pt = prob.at(part.x)
    lin = _Linear(prob.jacobian_at(pt), np.arange(n), pt.r, part)
    cand_e, cand_k = _candidates(part, adj, np.ones(n, dtype=bool))
    assert _greedy_moves(lin, cand_e, cand_k, lambda c: rule.need(c, 1.0), 50) == []

    def run(largest):
        monkeypatch.setattr(refine, "MAX_GROUP", largest)
        counters = {}
        fit, _ = refine_partition(prob, Fit(point=prob.at(part.x), partition=part), np.full(n, -1.0),
                                  np.full(n, np.inf), rule, adj, counters, max_iter=8)
        return fit, counters

    fit0, c0 = run(0)
    fit1, c1 = run(64)
    assert c0.get("moves", 0) == 0 and c1["moves"] > 0
    assert fit1.point.cost < 1e-2 * fit0.point.cost
    _assert_grew_towards(fit1, part, truth, n, outside=0.25)


def test_group_size_grows_until_a_stretch_of_the_boundary_pays(monkeypatch):
    """16x finer than :func:`test_boundary_moves_in_groups_where_no_single_element_pays` (18,432
    elements, the truth disk 3,620): no group of up to 64 elements pays the price of a decision, the
    search with those sizes only refits the factor; the group sizes grow geometrically
    (:func:`refine._group_sizes`, up to the candidate set) until a stretch of the boundary pays, and
    the region takes about half of what it was missing, with little outside the truth."""
    from skfem_update.methods import refine
    from skfem_update.methods.refine import refine_partition

    cells, n, truth, prob, part = _fine_mesh_problem(n_grid=96)
    adj = MeshAdjacency(cells, cell_type="triangle")
    rule = StopRule(n=30, whitened=False, cost0=prob.at(np.zeros(n)).cost)

    def run():
        counters = {}
        fit, _ = refine_partition(prob, Fit(point=prob.at(part.x), partition=part), np.full(n, -1.0),
                                  np.full(n, np.inf), rule, adj, counters, max_iter=8)
        return fit, counters

    fit1, c1 = run()
    monkeypatch.setattr(refine, "MAX_GROUP", 64)
    fit0, c0 = run()
    assert c0.get("moves", 0) == 0 and c1["group_moves"] > 0
    assert fit1.point.cost < 1e-2 * fit0.point.cost
    _assert_grew_towards(fit1, part, truth, n, outside=0.05)


def test_relaxing_an_empty_band_takes_no_step_and_no_jacobian():
    """No region and no boundary element (a partition with nothing changed): the relaxation has no
    parameter, returns at once (it divided by the band's zero width before)."""
    from skfem_update.methods.refine import Partition, _relax_boundary

    class NoJacobian:
        def jacobian_at(self, point, cols=None):
            raise AssertionError("no Jacobian for an empty band")

    part = Partition(labels=np.zeros(5, dtype=np.int64), factors=np.zeros(0))
    counters = {}
    v, point, chord, capped = _relax_boundary(NoJacobian(), part, "point", np.zeros(0, dtype=np.int64),
                                              np.zeros(5, dtype=bool), counters, steps=2)
    assert v.size == 0 and point == "point" and chord is None and capped is False and counters == {}
