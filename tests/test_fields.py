"""Several fields per element on continua (issue #20 items 4-5): E and rho of one mesh in one region
search, the uniform E / rho tie said in words, and the default upper bound on element properties.

The measured data come from a separate truth model; the checks score the result against the truth."""
import numpy as np
import pytest
import skfem

import skfem_update as su
from skfem_update.methods.regions import field_dictionary, field_mesh, region_dictionary
from skfem_update.model.forms import plane_stress_forms
from skfem_update.parameters import DEFAULT_UPPER, ParameterSpace
from skfem_update.updating import choose_method


def _plate(nx=16, ny=8):
    """P1 plane-stress plate 2 x 1 clamped at x = 0, E = rho = 1."""
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, nx + 1), np.linspace(0, 1, ny + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = plane_stress_forms(nu=0.3)
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                         fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())


def _nearest(model, centre, n):
    c = model.points[model.cells].mean(axis=1)
    return np.sort(np.argsort(np.linalg.norm(c - centre, axis=1))[:n])


def _sensors(model, n, seed):
    labels = model.dof_labels()
    rng = np.random.default_rng(seed)
    return [labels[i] for i in sorted(rng.choice(len(labels), n, replace=False))]


def _with(model, name, els, factor):
    v = model.parameters[name].copy()
    v[els] *= factor
    return model.with_parameters(**{name: v})


def test_field_dictionary_and_mesh_keep_the_fields_apart():
    model = _plate(8, 4)
    ps = ParameterSpace(model, ["E", "rho"])
    fm = field_mesh(ps)
    adj = fm.adjacency()
    assert adj.n_elements == ps.size == 2 * model.nelements
    # no element of the E copy neighbours one of the rho copy
    G = adj.facet_graph().tocoo()
    assert np.all((G.row < model.nelements) == (G.col < model.nelements))
    d = field_dictionary(region_dictionary(model.points[model.cells].mean(axis=1)), ["E", "rho"])
    B = d.B.tocsc()
    for j in range(d.size):
        rows = B[:, j].nonzero()[0]
        assert np.all(rows // model.nelements == d.fields[j])


def test_auto_sends_two_fields_of_a_continuum_to_regions():
    model = _plate()
    data = su.ModalData.from_model(model, modes=range(4), dofs=_sensors(model, 20, 0))
    method, why = choose_method(model, data, ParameterSpace(model, ["E", "rho"]))
    assert method == "regions" and "2 fields" in why


def test_an_E_patch_and_a_rho_patch_are_both_located():
    model = _plate(12, 6)
    pe = _nearest(model, np.array([0.45, 0.3]), 8)
    pr = _nearest(model, np.array([1.5, 0.7]), 8)
    truth = _with(_with(model, "E", pe, 0.7), "rho", pr, 1.4)
    data = su.ModalData.from_model(truth, modes=range(8), dofs=_sensors(model, 30, 1))
    res = su.update(model, data, parameters=["E", "rho"], mass=True)
    assert res.method == "regions"
    dE, dr = res.changes["E"], res.changes["rho"]
    for d, patch, truth_change in ((dE, pe, -0.3), (dr, pr, 0.4)):
        assert np.sum(np.abs(d[patch])) >= 0.9 * np.sum(np.abs(d))
        assert abs(np.mean(d[patch]) - truth_change) <= 0.05 * abs(truth_change)
    s = res.summary()
    assert s["max_frequency_error_after"] <= 0.01 * s["max_frequency_error_before"]
    assert {g["parameter"] for g in res.regions} == {"E", "rho"}


@pytest.mark.parametrize("noise", [0, 1])
def test_a_uniform_E_and_rho_scale_is_named_not_identifiable(noise):
    model = _plate()
    truth = _with(model, "E", np.arange(model.nelements), 0.9)
    kw = {"noise": 0.01, "frequency_noise": 0.001, "seed": 3} if noise else {}
    data = su.ModalData.from_model(truth, modes=range(6), dofs=_sensors(model, 30, 2), **kw)
    res = su.update(model, data, parameters=["E", "rho"], mass=True)
    assert res.method == "regions"
    assert res.status == "not_identifiable"
    assert "cannot be told apart from a uniform" in res.status_reason or (
        "a uniform E and a uniform rho scale cannot be told apart" in res.status_reason
        or "a uniform rho and a uniform E scale cannot be told apart" in res.status_reason)
    # the combination the data determine is fixed: E / rho = 0.9 (within the noise)
    ratio = (1 + res.changes["E"]) / (1 + res.changes["rho"])
    assert abs(np.median(ratio) - 0.9) <= (0.01 if noise else 1e-6)
    s = res.summary()
    assert s["max_frequency_error_after"] <= (0.1 if noise else 1e-4) * s["max_frequency_error_before"]


def test_default_upper_bound_is_reported_and_bounds_override_it():
    model = _plate(8, 4)
    ps = ParameterSpace(model, ["E"])
    lo, hi = ps.bounds(None)
    assert np.all(hi == DEFAULT_UPPER) and np.all(lo == -1)
    assert np.all(np.isinf(ps.bounds((None, None))[1]))
    assert np.all(np.isinf(ps.bounds({"E": (-0.5, None)})[1]))
    tiny = _plate(2, 1)                      # 4 triangles, 8 free DOF: a determined fit of 4 moduli
    truth = _with(tiny, "E", np.arange(tiny.nelements), 20.0)
    data = su.ModalData.from_model(truth, modes=range(4), dofs=tiny.dof_labels())
    res = su.update(tiny, data, parameters=["E"], method="modal")
    assert np.allclose(res.changes["E"], DEFAULT_UPPER)
    assert res.status != "converged" and "default upper bound" in res.status_reason
    free = su.update(tiny, data, parameters=["E"], method="modal", bounds=(-1, None))
    assert np.allclose(free.changes["E"], 19.0, rtol=1e-5) and "default upper bound" not in free.status_reason
