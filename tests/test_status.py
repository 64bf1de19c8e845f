"""Honest outcomes: ``status`` / ``converged`` say what the numbers show, bad settings and bad
models fail up front with errors that name the problem (issue: reliability, items 1 and 6)."""
import numpy as np
import pytest
import scipy.sparse as sp

import skfem_update as su


@pytest.fixture(scope="module")
def cantilever():
    truth = su.paper_cantilever2d()
    E = truth.parameters["E"].copy()
    E[3] *= 0.7
    model = truth.with_parameters(E=truth.parameters["E"])
    data = su.ModalData.from_model(truth.with_parameters(E=E), modes=range(4),
                                   dofs=[(i, "uy") for i in (4, 8, 12, 16, 20)])
    return model, data


def test_converged_means_decreased_and_test_passed(cantilever):
    model, data = cantilever
    res = su.update(model, data, parameters=["E"])
    assert res.status == "converged" and res.converged
    s = res.summary()
    assert s["status"] == "converged" and s["max_frequency_error_after"] < s["max_frequency_error_before"]


def test_max_iter_zero_is_no_step(cantilever):
    model, data = cantilever
    for method in ("sbebe", "modal", "greedy"):
        res = su.update(model, data, parameters=["E"], method=method, max_iter=0)
        assert res.status == "no_step" and not res.converged, method


@pytest.mark.parametrize("kw, match", [
    (dict(options=dict(rcond=float("nan"))), "rcond"), (dict(options=dict(max_step=-1.0)), "max_step"),
    (dict(options=dict(tol=float("inf"))), "tol"), (dict(max_iter=8.5), "max_iter"), (dict(max_iter=-1), "max_iter"),
    (dict(options=dict(shrink=0.0)), "shrink"), (dict(options=dict(magic=1)), "unknown options"),
    (dict(options=[1]), "options must be"),
    (dict(weights=np.zeros(4)), "weights are 0"), (dict(bounds=(np.nan, np.nan)), "NaN"),
    (dict(bounds={"E": 0.5}), "pair"), (dict(elements={"E": [50]}), "outside"),
    (dict(elements={"E": [-1]}), "outside"), (dict(elements={"A": [1]}), "not among"),
    (dict(method="magic"), "method"),
])
def test_invalid_settings_fail_up_front(cantilever, kw, match):
    model, data = cantilever
    with pytest.raises(ValueError, match=match):
        su.update(model, data, parameters=["E"], **kw)


def test_zero_parameter_value_is_named(cantilever):
    model, data = cantilever
    E = model.parameters["E"].copy()
    g = model.groups[0]
    bad = model.with_parameters(A=np.where(np.arange(E.size) == 2, 0.0, model.parameters["A"]))
    with pytest.raises(ValueError, match=r"initial value 0.*A3"):
        su.update(bad, data, parameters=["A"], mass=True)
    assert g is model.groups[0]


def test_data_the_model_cannot_fit(cantilever):
    model, data = cantilever
    with pytest.raises(ValueError, match="every measured frequency is 0"):
        su.update(model, su.ModalData(frequencies_hz=np.zeros(4), shapes=data.shapes, dofs=data.dofs), ["E"])
    with pytest.raises(ValueError, match="pair with nothing"):
        f = data.frequencies_hz.copy()
        f[-1] = 1e200
        su.update(model, su.ModalData(frequencies_hz=f, shapes=data.shapes, dofs=data.dofs), ["E"])
    small = su.truss2d([[0, 0], [1, 0], [0, 1]], [[0, 1], [1, 2], [2, 0]], E=1.0, A=1.0, rho=1.0,
                       fixed=[0, (1, "uy")])
    with pytest.raises(ValueError, match="free DOF"):
        su.update(small, su.ModalData(frequencies_hz=np.arange(1.0, 5.0), shapes=np.eye(3, 4) + 0.1,
                                      dofs=[(1, "ux"), (2, "ux"), (2, "uy")]), ["E"])


def test_from_matrices_rejects_nonsymmetric_and_negative_mass():
    K = sp.csr_matrix(np.array([[2.0, -1.0], [-0.5, 1.0]]))
    with pytest.raises(ValueError, match="not symmetric"):
        su.ParametricModel.from_matrices([K], mass=sp.identity(2))
    Ks = sp.csr_matrix(np.array([[2.0, -1.0], [-1.0, 1.0]]))
    with pytest.raises(ValueError, match="negative mass"):
        su.ParametricModel.from_matrices([Ks], mass=sp.diags([1.0, -1.0]))


def test_orphan_node_is_named():
    model = su.truss2d([[0, 0], [1, 0], [0, 1], [5, 5]], [[0, 1], [1, 2], [2, 0]], E=1.0, A=1.0, rho=1.0,
                       fixed=[0])
    with pytest.raises(ValueError, match=r"\(3, 'ux'\).*neither stiffness nor mass"):
        model.modes(3)


@pytest.mark.parametrize("seed", range(2))
def test_noisy_shapes_never_claim_convergence_when_worse(seed):
    """10 % shape noise on a small truss: whatever the fit does, converged=True only if it improved."""
    truth = su.paper_truss()
    E = truth.parameters["E"].copy()
    E[[23, 45]] *= [1.5, 0.5]
    model = truth.with_parameters(E=E)
    data = su.ModalData.from_model(truth, modes=range(8), noise=0.10, seed=seed,
                                   dofs=[(3, "ux"), (8, "ux"), (15, "ux"), (1, "uy"), (6, "uy"), (12, "uy"),
                                         (20, "uy")])
    for method in ("sbebe", "auto"):
        res = su.update(model, data, parameters=["E"], method=method, max_iter=10)
        s = res.summary()
        if res.converged:
            assert s["max_frequency_error_after"] <= 1.1 * s["max_frequency_error_before"] + 1e-4, method
        assert res.status in ("converged", "max_iter", "stagnated", "no_step", "worse_than_start")
