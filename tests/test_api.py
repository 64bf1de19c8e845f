"""The public API of DESIGN.md: every name importable and exercised; later work listed."""
import numpy as np
import pytest

import skfem_update as su

API = ["ParametricModel", "truss2d", "frame2d", "frame3d", "ModalData", "update", "UpdateResult",
       "discover", "report", "place_sensors", "mac", "pair_modes"]


@pytest.mark.parametrize("name", API)
def test_name_importable(name):
    assert hasattr(su, name) and name in su.__all__


def test_contract_on_small_truss():
    nodes = [[0, 0], [1, 0], [2, 0], [0, 1], [1, 1], [2, 1]]
    members = [[0, 1], [1, 2], [3, 4], [4, 5], [0, 3], [1, 4], [2, 5], [0, 4], [1, 5]]
    model = su.truss2d(nodes, members, E=1.0e3, A=1.0, rho=1.0, mass="lumped", fixed=[0, (3, "ux")])
    assert model.K().shape == model.M().shape == (model.ndofs, model.ndofs)
    assert isinstance(model.dof(5, "uy"), int)
    f, V = model.modes(4)
    assert np.all(np.diff(f) >= 0) and V.shape == (model.ndofs, 4)
    E = model.parameters["E"].copy()
    E[7] *= 0.7
    truth = model.with_parameters(E=E)
    assert model.parameters["E"][7] == 1.0e3          # the original is unchanged
    data = su.ModalData.from_model(truth, modes=[0, 1, 2, 3], dofs=[(2, "uy"), (4, "uy"), (5, "ux"), (1, "uy")])
    res = su.update(model, data, parameters=["E"], method="greedy")
    s = res.summary()
    for key in ("frequency_error_before", "frequency_error_after", "mac_before", "mac_after", "iterations",
                "converged", "seconds", "changes"):
        assert key in s
    assert res.changes["E"].shape == (9,)
    assert abs(res.changes["E"][7] - (0.7 - 1)) < 1e-6
    assert res.expanded_shapes.shape == (model.ndofs, 4)


def test_bad_input_errors():
    model = su.truss2d([[0, 0], [1, 0], [0, 1]], [[0, 1], [1, 2], [2, 0]], E=1.0, A=1.0, rho=1.0)
    data = su.ModalData.from_model(model, modes=[3, 4], dofs=[(1, "ux"), (2, "uy")])
    with pytest.raises(ValueError, match="non-empty set of parameters"):
        su.update(model, data, parameters=[])
    with pytest.raises(ValueError, match="unknown parameter"):
        su.update(model, data, parameters=["Q"])
    with pytest.raises(ValueError, match="unknown node"):
        su.update(model, su.ModalData(frequencies_hz=[1.0], shapes=[[1.0]], dofs=[(9, "ux")]), parameters=["E"])
    with pytest.raises(ValueError, match="NaN"):
        su.ModalData(frequencies_hz=[1.0, np.nan], shapes=np.ones((2, 2)), dofs=[(1, "ux"), (2, "uy")])
    with pytest.raises(ValueError, match="columns"):
        su.ModalData(frequencies_hz=[1.0], shapes=np.ones((2, 2)), dofs=[(1, "ux"), (2, "uy")])
    with pytest.raises(ValueError, match="duplicate"):
        su.ModalData(frequencies_hz=[1.0], shapes=np.ones((2, 1)), dofs=[(1, "ux"), (1, "ux")])
    with pytest.raises(ValueError, match="method"):
        su.update(model, data, parameters=["E"], method="magic")


def test_non_convergence_carries_partial_result():
    x = np.linspace(0, 100, 21)
    model = su.frame2d(np.c_[x, 0 * x], np.c_[np.arange(20), np.arange(1, 21)], E=1e5, A=2.5, I=0.52,
                       rho=2.588e-4, fixed=[0])
    truth = model.with_parameters(E=1.1e5)
    data = su.ModalData.from_model(truth, modes=range(3), dofs=[(k, "uy") for k in (5, 10, 15, 20)])
    with pytest.raises(su.UpdateNotConverged) as e:
        su.update(model, data, parameters=["E"], method="sbebe", zoom=False, max_iter=1, strict=True,
                  options={"max_step": 0.01})
    assert e.value.result is not None and e.value.result.iterations == 1
    assert not e.value.result.converged
