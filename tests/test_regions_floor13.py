"""Noise-free regions that stall short of the floor (issue #20 items 1 and 3): the third start of the
element finish, a continuation under a roughness prior (``refine.smooth_finish``).

Measured in ``docs/notes/floor13.md``: where the finish and its second start stall, the element field
wanders along directions the data see weakly; the continuation, its prior on the facet differences
lowered tenfold per step on a Jacobian taken at each point, reaches the floor on the 2,000-DOF root
plate (the truth is used only to make the data and to score)."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest
import skfem

from skfem_update.methods.refine import (Budget, Fit, MeshAdjacency, Partition, StopRule, _facet_differences,
                                         smooth_finish)
import skfem_update as su
from skfem_update.methods.regions import share_inside
from skfem_update.model.geometry import element_measures
from conftest import LinearInLogStiffness
from test_regions_floor12 import _plate

ROOT = Path(__file__).resolve().parent.parent


def _mesh():
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 1, 9), np.linspace(0, 1, 9))
    return mesh, MeshAdjacency(mesh.t.T, cell_type="triangle")


def test_the_facet_differences_see_only_the_jumps_of_a_field():
    """A field constant on a set U and zero outside it: the differences over the facets inside U vanish,
    those over the facets from U to the outside equal the constant; one row per facet."""
    mesh, adj = _mesh()
    cen = mesh.p[:, mesh.t].mean(axis=1).T
    U = np.flatnonzero(np.linalg.norm(cen - [0.5, 0.5], axis=1) < 0.3)
    D = _facet_differences(adj, U)
    G = adj.facet_graph()
    inside = np.zeros(adj.n_elements, dtype=bool)
    inside[U] = True
    n_inner = (G[U][:, U].nnz - U.size) // 2
    n_edge = int(np.sum(G[U][:, ~inside]))
    assert D.shape == (n_inner + n_edge, U.size)
    d = D @ np.full(U.size, -0.5)
    assert np.allclose(np.sort(np.abs(d))[:n_inner], 0.0) and np.allclose(np.sort(np.abs(d))[n_inner:], 0.5)


def test_the_continuation_is_not_made_where_the_support_outnumbers_the_data():
    """Regions whose elements and facet ring hold at least as many elements as the data have numbers:
    no continuation (None), nothing spent."""
    mesh, adj = _mesh()
    n = adj.n_elements
    labels = np.zeros(n, dtype=np.int64)
    labels[: n // 2] = 1
    part = Partition(labels=labels, factors=np.array([-0.4]))
    prob = LinearInLogStiffness(np.random.default_rng(0).standard_normal((20, n)), np.log1p(part.x))
    counters = {}
    rule = StopRule(n=20, whitened=False, cost0=1.0)
    got = smooth_finish(prob, Fit(point=prob.at(part.x), partition=part), np.full(n, -1.0), np.full(n, np.inf),
                        rule, adj, counters, Budget(counters, 5, 20))
    assert got is None and counters == {}


def test_the_continuation_reaches_the_floor_of_a_residual_linear_in_the_log_stiffness():
    """Exact linearization, 120 residuals, a 14-element truth at -40 %, the start a 10-element region at
    -30 % inside it: the floor within (3 Jacobians, 6 eigen-solutions), the truth's field to 1e-4."""
    mesh, adj = _mesh()
    n = adj.n_elements
    cen = mesh.p[:, mesh.t].mean(axis=1).T
    order = np.argsort(np.linalg.norm(cen - [0.45, 0.55], axis=1))
    u_true = np.zeros(n)
    u_true[order[:14]] = np.log(0.6)
    prob = LinearInLogStiffness(np.random.default_rng(1).standard_normal((120, n)), u_true)
    labels = np.zeros(n, dtype=np.int64)
    labels[order[:10]] = 1
    part = Partition(labels=labels, factors=np.array([-0.3]))
    rule = StopRule(n=120, whitened=False, cost0=prob.at(np.zeros(n)).cost)
    counters = {}
    x, p, why = smooth_finish(prob, Fit(point=prob.at(part.x), partition=part), np.full(n, -1.0),
                              np.full(n, np.inf), rule, adj, counters, Budget(counters, 3, 6), rings=2)
    assert why == "floor" and rule.at_floor(p.cost)
    assert np.abs(np.log1p(x) - u_true).max() < 1e-4


@pytest.fixture(scope="module")
def lp():
    spec = importlib.util.spec_from_file_location("localize_plate", ROOT / "examples" / "localize_plate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _targets(model, res, patch, change=-0.4):
    """Issue #20 item 3's noise-free targets: converged at the floor, share >= 0.9 in the patch + one
    ring, the patch mean and the largest region's within 5 % of the truth, frequency error >= 100x down."""
    ch = res.changes["E"]
    s = res.summary()
    meas = element_measures(model)
    p_mean = float(np.sum(ch[patch] * meas[patch]) / meas[patch].sum())
    assert res.status == "converged", res.status_reason
    assert res.cost["residual_ratio"] <= 1e-6
    assert share_inside(model, ch, patch, 1) >= 0.9
    assert abs(p_mean - change) <= 0.05 * abs(change)
    assert abs(res.regions[0]["mean_change"] - change) <= 0.05 * abs(change)
    assert s["max_frequency_error_before"] / s["max_frequency_error_after"] >= 100


def test_the_900_triangle_plate_reaches_the_floor():
    """The 900-triangle plate of ``test_regions_floor12`` (a 50-element square patch at -40 %, 6 exact
    modes at 20 sensors), where the finish and its second start stall (``docs/notes/floor12.md``): with
    the continuation the default call ends converged with item 3's targets."""
    model, data, patch = _plate()
    res = su.update(model, data, parameters=["E"])
    _targets(model, res, patch)
    assert "a continuation under a roughness prior" in res.message


@pytest.mark.slow
def test_the_root_plate_reaches_the_floor(lp):
    """The 2,000-DOF plate with its 29-element patch at the clamped root (seed 1), 6 exact modes at 38
    sensors: the finish and its second start stall there (``docs/notes/floor12.md``); with the
    continuation the default call ends converged at the floor, share >= 0.9, the patch mean and the
    largest region's within 5 % of -40 %, the largest frequency error >= 100x down."""
    case = lp.build_case(2000, patch_elements=29, seed=1, where="root")
    _targets(case.model, lp.run(case), case.patch, case.change)
