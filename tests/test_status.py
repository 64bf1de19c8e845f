"""The status table (README "Status"): every status and what triggers it, one test each; bad settings,
data and models fail up front with errors that name the problem."""
import numpy as np
import pytest
import scipy.sparse as sp

import skfem_update as su
from skfem_update.status import STATUSES


@pytest.fixture(scope="module")
def cantilever():
    truth = su.paper_cantilever2d()
    E = truth.parameters["E"].copy()
    E[3] *= 0.7
    model = truth.with_parameters(E=truth.parameters["E"])
    data = su.ModalData.from_model(truth.with_parameters(E=E), modes=range(4),
                                   dofs=[(i, "uy") for i in (4, 8, 12, 16, 20)])
    return model, data


def test_status_names():
    assert set(STATUSES) == {"converged", "not_identifiable", "model_cannot_fit", "worse_than_start", "stalled",
                             "max_iter", "time_limit"}


def test_converged_noise_free_reaches_the_floor(cantilever):
    model, data = cantilever
    res = su.update(model, data, parameters=["E"])
    s = res.summary()
    assert res.status == "converged" and res.converged
    assert s["cost"]["fit"] == "floor" and s["cost"]["fit_after"] <= 1e-6 * s["cost"]["fit_before"]
    assert "noise-free floor" in res.status_reason and s["identifiability"]["identifiable"]


def test_converged_with_std_is_chi2_at_its_critical_value():
    truth = su.paper_truss()
    E = truth.parameters["E"].copy()
    E[[23, 45]] = 6e7, 2e7
    model = truth.with_parameters(E=E)
    dofs = [(3, "ux"), (8, "ux"), (15, "ux"), (1, "uy"), (6, "uy"), (12, "uy"), (20, "uy")]
    d = su.ModalData.from_model(truth, modes=range(8), dofs=dofs, noise=0.01, seed=1)
    data = su.ModalData(frequencies_hz=d.frequencies_hz, shapes=d.shapes, dofs=d.dofs,
                        shape_std=0.01 * np.abs(d.shapes).max(axis=0) * np.ones_like(d.shapes),
                        frequency_std=np.where(d.frequencies_hz > 0, 1e-3 * d.frequencies_hz, 1e-3))
    res = su.update(model, data, parameters=["A", "E"])
    c = res.cost
    assert res.method == "modal (greedy)" and c["fit"] == "chi2"
    assert res.status == "converged" and c["fit_after"] <= c["fit_threshold"] < c["fit_before"]
    # E and A of one member enter the data only as EA: said, and not a reason to refuse the answer
    assert res.identifiability["products"] and res.identifiability["identifiable"]


def test_max_iter(cantilever):
    model, data = cantilever
    for method in ("sbebe", "modal", "greedy"):
        res = su.update(model, data, parameters=["E"], method=method, max_iter=0)
        assert res.status == "max_iter" and not res.converged, method
    res = su.update(model, data, parameters=["E"], method="sbebe", max_iter=3)
    assert res.status == "max_iter" and "iteration limit" in res.status_reason


def test_time_limit_returns_the_best_so_far(cantilever):
    model, data = cantilever
    for method in ("sbebe", "greedy", "modal"):
        res = su.update(model, data, parameters=["E"], method=method, max_seconds=1e-9)
        assert res.status == "time_limit" and not res.converged, method
        assert res.summary()["max_frequency_error_after"] <= res.summary()["max_frequency_error_before"]
    with pytest.raises(ValueError, match="max_seconds"):
        su.update(model, data, parameters=["E"], max_seconds=0.0)


def test_stalled_states_the_remaining_error(cantilever):
    """The error is in element 4; only element 16 may change: the fit stops far above the floor."""
    model, data = cantilever
    res = su.update(model, data, parameters=["E"], elements={"E": [15]})
    assert res.status == "stalled" and not res.converged
    assert "max paired frequency error" in res.status_reason and "of the start" in res.status_reason


def test_not_identifiable_one_mode_one_sensor(cantilever):
    """One mode at one sensor fixes one number: no element can be told from the others."""
    model, _ = cantilever
    truth = model.with_parameters(E=np.where(np.arange(20) == 2, 0.7, 1.0) * model.parameters["E"])
    data = su.ModalData.from_model(truth, modes=[0], dofs=[(20, "uy")])
    res = su.update(model, data, parameters=["E"])
    assert res.status == "not_identifiable" and not res.converged
    assert "cannot be told apart" in res.status_reason and "1 mode at 1 sensor" in res.status_reason
    assert len(next(iter(res.identifiability["ties"].values()))) == 19


def test_not_identifiable_comes_before_how_far_a_short_fit_got(cantilever):
    """A fit that stops short over changes the data cannot fix is ``not_identifiable`` first (no
    further iteration would fix them), with how it stopped and the remaining error after: the 12
    elements of the free half of the cantilever from 2 modes at 4 sensors (8 numbers) stall on
    their bounds (the error is at the root); a plate's element field of 50 triangles from 3 modes
    at 5 sensors (15 numbers) runs out of iterations. A short stop over identifiable changes stays
    ``stalled`` (:func:`test_stalled_states_the_remaining_error`)."""
    model, _ = cantilever
    truth = model.with_parameters(E=np.where(np.arange(20) == 3, 0.7, 1.0) * model.parameters["E"])
    data = su.ModalData.from_model(truth, modes=range(2), dofs=[(i, "uy") for i in (8, 12, 16, 20)])
    res = su.update(model, data, parameters=["E"], elements={"E": list(range(8, 20))}, method="modal")
    ident = res.identifiability
    assert res.status == "not_identifiable" and not res.converged
    assert res.cost["fit_after"] > 1e3 * res.cost["fit_threshold"]            # far short of the floor
    assert ident["n_changed"] == 12 and ident["rank"] < 12 and ident["n_data"] == 8
    why = res.status_reason
    assert why.startswith("8 measured numbers fix ") and "unseen:" in why
    assert "stopped short" in why and "stopping test passed (" in why and "max paired frequency error" in why

    import skfem

    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, 11), np.linspace(0, 1, 6))
    k, m = su.plane_stress_forms(nu=0.3)
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    plate = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())
    c = plate.points[plate.cells].mean(axis=1)
    near_root = np.argsort(np.linalg.norm(c - [0.2, 0.5], axis=1))[:6]
    E = plate.parameters["E"].copy()
    E[near_root] *= 0.6
    dofs = [(8, "ux"), (33, "ux"), (35, "uy"), (50, "uy"), (62, "uy")]
    data = su.ModalData.from_model(plate.with_parameters(E=E), modes=range(3), dofs=dofs)
    res = su.update(plate, data, parameters=["E"], elements={"E": np.flatnonzero(c[:, 0] > 1.0)}, method="modal",
                    max_iter=3)
    ident = res.identifiability
    assert res.status == "not_identifiable" and ident["n_changed"] == 50 and ident["rank"] <= 15
    assert res.cost["fit_after"] > 1e3 * res.cost["fit_threshold"]
    assert res.status_reason.startswith("15 measured numbers fix ")
    assert "stopped short of what the data determine: the iteration limit was reached" in res.status_reason


def test_a_region_answer_the_data_fix_is_not_made_unidentifiable_by_its_element_field():
    """For ``method="regions"`` the rank is taken over the regions: 2 regions that 2 modes at 10
    sensors (20 numbers) fix, finished element by element over 37 elements (more than the data's
    numbers), are not ``not_identifiable``: ``stalled`` (1.5e-6 of the start, just short of the
    floor; ``converged`` would say the same of the rule)."""
    import skfem

    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, 11), np.linspace(0, 1, 11))
    k, m = su.plane_stress_forms(nu=0.3)
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    plate = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())
    rng = np.random.default_rng(0)
    c = plate.points[plate.cells].mean(axis=1)
    patch = np.argsort(np.linalg.norm(c - [rng.uniform(0.3, 1.2), rng.uniform(0.3, 0.7)], axis=1))[:8]
    E = plate.parameters["E"].copy()
    E[patch] *= 0.6
    labels = [lab for lab in plate.dof_labels() if lab[1] in plate.dof_names]
    dofs = [labels[i] for i in sorted(rng.choice(len(labels), 10, replace=False))]
    data = su.ModalData.from_model(plate.with_parameters(E=E), modes=range(2), dofs=dofs)
    res = su.update(plate, data, parameters=["E"])
    ident = res.identifiability
    assert res.method == "regions" and res.status in ("stalled", "converged")
    assert ident["n_changed"] > ident["n_data"] == 20
    assert ident["identifiable"] and ident["rank"] == len(res.regions)
    assert f"determine the {len(res.regions)} changed regions" in ident["words"]


def test_model_cannot_fit_a_mechanism():
    """The model lacks the truth's roller at node 10: a mechanism no modulus can remove."""
    nodes, members = su.gallery.paper_truss_geometry()
    kw = dict(E=4e7, A=1.0, rho=2.588e-4)
    truth = su.truss2d(nodes, members, fixed=[0, (10, "uy")], **kw)
    model = su.truss2d(nodes, members, fixed=[0], **kw)
    data = su.ModalData.from_model(truth, modes=range(5), dofs=[(3, "ux"), (8, "ux"), (15, "ux"), (1, "uy"),
                                                               (6, "uy"), (12, "uy"), (20, "uy")])
    with pytest.warns(UserWarning, match="mechanism"):
        res = su.update(model, data, parameters=["E"])
    assert res.status == "model_cannot_fit" and "mechanism" in res.status_reason


def test_worse_than_start_noise_free(cantilever):
    """Density cannot explain a stiffness error. The SB-EBE selection makes the largest frequency
    error grow: said so. The default call then also fits the modal properties (the data are not
    fitted to the floor) and returns that fit only with the remaining error stated, never converged."""
    model, data = cantilever
    res = su.update(model, data, parameters=["rho"], mass=True, method="greedy")
    assert res.status == "worse_than_start" and not res.converged
    assert "rose from" in res.status_reason
    auto = su.update(model, data, parameters=["rho"], mass=True)
    assert auto.status in ("worse_than_start", "stalled") and not auto.converged
    assert "max paired frequency error" in auto.status_reason
    assert ("short of" if auto.status == "stalled" else "rose from") in auto.status_reason
    if auto.method != res.method:
        assert "cannot fit" in auto.method_reason


def test_strict_raises_with_the_result(cantilever):
    model, data = cantilever
    with pytest.raises(su.UpdateNotConverged) as e:
        su.update(model, data, parameters=["E"], elements={"E": [15]}, strict=True)
    assert e.value.result.status == "stalled"


def test_every_mode_of_a_small_model():
    """A 4-DOF shear frame updated from all 4 of its modes."""
    parts = []
    for j in range(4):
        P = np.zeros((4, 4))
        if j == 0:
            P[0, 0] = 1.0
        else:
            P[j - 1:j + 1, j - 1:j + 1] = [[1.0, -1.0], [-1.0, 1.0]]
        parts.append(sp.csr_matrix(1e3 * P))
    model = su.ParametricModel.from_matrices(parts, mass=sp.identity(4))
    truth = su.ParametricModel.from_matrices([p * c for p, c in zip(parts, (1.1, 0.9, 1.0, 1.05))],
                                             mass=sp.identity(4))
    f, V = truth.modes(4)
    res = su.update(model, su.ModalData(frequencies_hz=f, shapes=V, dofs=[0, 1, 2, 3]), ["a0", "a1", "a2", "a3"])
    assert res.status == "converged"
    np.testing.assert_allclose([res.changes[f"a{j}"][0] for j in range(4)], [0.1, -0.1, 0.0, 0.05], atol=1e-8)


def test_adversarial_inputs_are_refused(cantilever):
    model, data = cantilever
    twice = su.ModalData(frequencies_hz=np.r_[data.frequencies_hz, data.frequencies_hz[1]],
                         shapes=np.c_[data.shapes, data.shapes[:, 1]], dofs=data.dofs)
    with pytest.raises(ValueError, match="'mode 2' and 'mode 5' are the same mode"):
        su.update(model, twice, ["E"])
    with pytest.raises(ValueError, match="frequency_std is 0"):
        su.ModalData(frequencies_hz=data.frequencies_hz, shapes=data.shapes, dofs=data.dofs,
                     frequency_std=np.zeros(4))
    with pytest.raises(ValueError, match="node label must be an integer"):
        su.ModalData(frequencies_hz=[1.0], shapes=np.ones((1, 1)), dofs=[(4.7, "uy")])
    K = sp.csr_matrix(-np.array([[2.0, -1, 0], [-1, 2, -1], [0, -1, 1]]))
    neg = su.ParametricModel.from_matrices([K], mass=sp.identity(3))
    with pytest.raises(ValueError, match="not positive semi-definite"):
        su.update(neg, su.ModalData(frequencies_hz=[1.0, 2.0], shapes=np.eye(3, 2) + 0.1, dofs=[0, 1, 2]), ["a0"])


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
        assert res.status in STATUSES


def test_chi2_rising_above_its_critical_value_is_worse_than_the_start():
    """With standard deviations the status judges by chi2: a fit that ends unexplained with a larger
    chi2 than the start is worse than the start even when the method's own weighted objective fell
    (the SMU bridge through the default weighting: chi2 4.7e3 -> 7.1e3); within the noise, or falling,
    it is not."""
    from skfem_update.status import _chi2_rose

    rose = _chi2_rose(dict(kind="chi2", before=4713.0, after=7072.0, threshold=354.3, reached=False))
    assert "chi2 rose from 4713 to 7072" in rose
    assert _chi2_rose(dict(kind="chi2", before=4713.0, after=400.0, threshold=354.3, reached=False)) == ""
    assert _chi2_rose(dict(kind="chi2", before=300.0, after=320.0, threshold=354.3, reached=True)) == ""
    assert _chi2_rose(dict(kind="floor", before=1.0, after=2.0, threshold=1e-6, reached=False)) == ""
