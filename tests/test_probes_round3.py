"""Regressions of the third held-out probe round (``benchmarks/heldout_probes.py`` mass-errors, two-types,
plates, irregular, stiff-clamp, api, design): each failed before its fix."""
from types import SimpleNamespace

import numpy as np
import pytest
import skfem

import skfem_update as su
from skfem_update.identifiability import _tie_words
from skfem_update.status import _cannot_fit, _created_mechanism, _worse


def _plate(nx=12, ny=6):
    basis = skfem.Basis(skfem.MeshTri.init_tensor(np.linspace(0, 2, nx + 1), np.linspace(0, 1, ny + 1)),
                        skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms(nu=0.3)
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                         fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())


def _sensors(model, n, seed):
    labels = model.dof_labels()
    return [labels[i] for i in sorted(np.random.default_rng(seed).choice(len(labels), n, replace=False))]


@pytest.mark.parametrize("name, factor", [("rho", 1.1), ("E", 0.9)])
def test_a_change_of_the_whole_model_is_found(name, factor):
    """E or rho off by the same factor in every element (a wrong material constant): the region search
    had no candidate larger than a quarter of the mesh and ended "stalled" / "max_iter" with 24-123
    elements changed by up to 60 % (67-74 s); the whole model is now one of its candidates."""
    model = _plate()
    truth = model.with_parameters(**{name: model.parameters[name] * factor})
    data = su.ModalData.from_model(truth, modes=range(6), dofs=_sensors(model, 20, 0))
    res = su.update(model, data, parameters=[name], mass=name == "rho")
    assert res.method == "regions" and res.status == "converged"
    assert np.allclose(res.changes[name], factor - 1, atol=1e-4)


def _result(model, unpaired_before, unpaired_after, f_before, f_after, err_after, err_before=(0.02, 0.01, 0.01)):
    """The attributes the status rules read, of an update of a 3-mode data set."""
    data = SimpleNamespace(frequencies_hz=np.array([1.0, 2.0, 3.0]), names=("mode 1", "mode 2", "mode 3"),
                           shape_std=None, frequency_std=None)
    return SimpleNamespace(data=data, model=model, unpaired_before=list(unpaired_before),
                           unpaired_after=list(unpaired_after), frequency_error_before=np.asarray(err_before, float),
                           frequency_error_after=np.asarray(err_after, float),
                           before=SimpleNamespace(model_frequencies=np.asarray(f_before, float)),
                           after=SimpleNamespace(model_frequencies=np.asarray(f_after, float)))


def test_a_pair_lost_by_the_update_is_worse_than_the_start():
    """Noisy data through method="greedy" / "sbebe" (which take the sensor values as exact): the fit
    left measured modes unpaired that paired at the start, and the status said "model_cannot_fit"
    ("pair with no mode of the updated model"), i.e. that the model cannot reach the data, of a model
    that can. A pair the update lost is the update's failure: worse_than_start, named."""
    model = _plate(4, 2)
    res = _result(model, [], [2], [1.0, 2.0, 3.0], [1.0, 2.0, 3.5], [0.0, 0.0, np.nan])
    assert _cannot_fit(res) == ""
    assert "mode 3" in _worse(res, 1.0, 0.5) and "did at the start" in _worse(res, 1.0, 0.5)
    # unpaired at the start and after: the model cannot reach that mode
    res = _result(model, [2], [2], [1.0, 2.0, 9.0], [1.0, 2.0, 9.0], [0.02, 0.01, np.nan], [0.02, 0.01, np.nan])
    assert "mode 3" in _cannot_fit(res) and _worse(res, 1.0, 0.5) == ""


def test_a_mechanism_made_by_the_update_is_not_the_model_s():
    """A zero-frequency mode the start model has and the data have not is a mechanism the model cannot
    fit; one the update created (a parameter driven to 0) is the update's failure."""
    model = _plate(4, 2)
    created = _result(model, [], [], [1.0, 2.0, 3.0], [0.0, 1.0, 2.0], [0.0, 0.0, 0.0])
    assert _cannot_fit(created) == "" and "created a mechanism" in _created_mechanism(created)
    start = _result(model, [], [], [0.0, 1.0, 2.0], [0.0, 1.0, 2.0], [0.0, 0.0, 0.0])
    assert "mechanism" in _cannot_fit(start) and _created_mechanism(start) == ""


def test_tied_parameters_are_one_sentence_per_tie_set():
    """A noisy fit of 93 parameters tied 70 of them to one set of candidates: the status reason
    carried 70 copies of "Ek cannot be told apart from E7, E8, E20, ..."."""
    ties = {f"E{k}": ["E7", "E8", "E20"] for k in range(1, 71)} | {"E31": ["E7", "E20"]}
    words = _tie_words("6 modes at 20 sensors", ties)
    assert len(words) == 2 and sum("cannot be told apart" in w for w in words) == 2
    assert "E1, E2, E3, E4, E5, E6 and 63 more cannot be told apart from E7, E8, E20" in words[0]
    many = {f"E{k}": [f"E{k + 100}"] for k in range(10)}
    words = _tie_words("1 mode at 1 sensor", many)
    assert len(words) == 4 and "7 more changed parameters" in words[-1]


@pytest.mark.parametrize("given", ["shape_std", "frequency_std"])
def test_one_kind_of_standard_deviation_is_not_dropped_silently(given):
    """Shape standard deviations without frequency ones (or the reverse): the default call ran as for
    unweighted data and said "noise-free or unweighted data ... no standard deviations given"."""
    model = _plate(4, 2)
    d = su.ModalData.from_model(model, modes=range(3), dofs=_sensors(model, 6, 1), noise=0.01,
                                frequency_noise=0.001, seed=0)
    data = su.ModalData(frequencies_hz=d.frequencies_hz, shapes=d.shapes, dofs=d.dofs,
                        **{given: getattr(d, given)})
    with pytest.warns(UserWarning, match=f"give {given} without"):
        res = su.update(model, data, parameters=["E"], method="greedy", max_iter=0)
    assert f"without {'frequency_std' if given == 'shape_std' else 'shape_std'}" in res.method_reason
