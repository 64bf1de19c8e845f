"""Fixes found by the round-7 held-out probes (``benchmarks/heldout_round7.py``, docs/notes/probe11.md).

Every truth model is built here, apart from the analytical model the update receives.
"""
import warnings

import numpy as np
import pytest
import scipy.sparse as sp

import skfem_update as su
from skfem_update.methods import modal
from skfem_update.objective import ModalPropertyResidual
from skfem_update.parameters import ParameterSpace
from skfem_update.weights import modal_residual_weights

E0, A0, I0, RHO = 2.1e11, 0.01, 8e-5, 7850.0


def _shear(n, f):
    """An n-storey shear building from matrices (one stiffness part per storey x f)."""
    k = 2e8 * np.linspace(1, 0.5, n) * f
    parts = []
    for j in range(n):
        A = sp.lil_matrix((n, n))
        A[j, j] = k[j]
        if j > 0:
            A[j - 1, j - 1] = k[j]
            A[j - 1, j] = A[j, j - 1] = -k[j]
        parts.append(A.tocsr())
    names = [f"story{j + 1}" for j in range(n)]
    return su.ParametricModel.from_matrices(parts, mass=sp.diags(np.full(n, 2e5)), names=names), names


def test_frequencies_only_are_refused_with_what_to_give_and_that_way_works():
    n = 6
    f = np.ones(n)
    f[2] = 0.7
    model, names = _shear(n, np.ones(n))
    truth, _ = _shear(n, f)
    fr = su.ModalData.from_model(truth, modes=range(n), dofs=[(n - 1, "u")]).frequencies_hz
    with pytest.raises(ValueError, match="no measured shapes") as err:
        su.ModalData(frequencies_hz=fr, shapes=np.zeros((0, n)), dofs=())
    assert "identically zero" not in str(err.value) and "one DOF" in str(err.value)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = su.update(model, su.ModalData(frequencies_hz=fr, shapes=np.ones((1, n)), dofs=[(n - 1, "u")]), names)
    assert res.status == "converged"
    np.testing.assert_allclose([res.changes[nm][0] for nm in names], f - 1, atol=1e-4)


def _frame3d(E):
    idx, nodes = {}, []
    for k in range(4):
        for j in range(2):
            for i in range(3):
                idx[i, j, k] = len(nodes)
                nodes.append([i * 4.0, j * 4.0, k * 3.0])
    m = []
    for k in range(1, 4):
        for j in range(2):
            for i in range(3):
                m.append([idx[i, j, k - 1], idx[i, j, k]])
                if i < 2:
                    m.append([idx[i, j, k], idx[i + 1, j, k]])
                if j < 1:
                    m.append([idx[i, j, k], idx[i, j + 1, k]])
    m = np.array(m)
    fixed = [idx[i, j, 0] for i in range(3) for j in range(2)]
    E = np.full(len(m), E0) if np.isscalar(E) else E
    return su.frame3d(np.array(nodes, float), m, E=E, A=A0, Iy=I0, Iz=6e-5, nu=0.3, rho=RHO, fixed=fixed), fixed


def test_an_objective_started_from_the_frequency_pairing_counts_as_differing():
    """The frequency-first retries of modal-greedy try both pairings when the start pairs differently
    by MAC and by frequency; an objective started from the frequency pairing exists because they do."""
    model, fixed = _frame3d(E0)
    data = su.ModalData.from_model(model, modes=range(4), dofs=[(n, "ux") for n in range(6, 12)])
    ps = ParameterSpace(model, ["E"])
    obj = ModalPropertyResidual(ps, data, data.resolve(model), False, *modal_residual_weights(data))
    start = obj.at(np.zeros(ps.size))
    assert modal._pairings_differ(obj, start) is False          # one model, its own modes: the pairings agree
    obj.start_pairing = "frequency"
    assert modal._pairings_differ(obj, start) is True


@pytest.mark.slow
def test_modal_greedy_cuts_compensating_members_to_the_largest_change():
    """A 3D frame (2 x 1 bays, 3 storeys) seen by 12 ux sensors, one member x 0.58, 1 % shape / 0.1 %
    frequency noise: the selection of five members (one at -0.41, four compensating at 0.1-0.19) was
    `converged` at chi2 72; that member alone fits the data better (the truth's chi2 65)."""
    rng = np.random.default_rng(0)
    model, fixed = _frame3d(E0)
    ne = model.nelements
    E = np.full(ne, E0)
    j = int(rng.integers(ne))
    E[j] *= rng.uniform(0.5, 0.8)
    truth, _ = _frame3d(E)
    free = [i for i in range(24) if i not in fixed]
    dofs = [(int(n), "ux") for n in rng.choice(free, 12, replace=False)]
    seen = []
    for k in range(24):                                   # the six lowest modes the ux sensors see
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            try:
                su.ModalData.from_model(truth, [k], dofs)
                seen.append(k)
            except Warning:
                pass
        if len(seen) == 6:
            break
    data = su.ModalData.from_model(truth, modes=seen, dofs=dofs, noise=0.01, frequency_noise=0.001, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = su.update(model, data, ["E"])
    ch = res.changes["E"]
    assert res.status == "converged"
    assert np.flatnonzero(np.abs(ch) > 0.05).tolist() == [j]
    assert abs(ch[j] - (E[j] / E0 - 1)) < 0.12 * abs(E[j] / E0 - 1)


def test_the_summary_max_error_is_over_the_paired_modes_when_one_is_unpaired_at_the_start():
    """A two-material P2 plate, rho x 1.5 in a patch: measured mode 5 pairs with no start mode (the
    start's mode 5 pairs with measured mode 6). The summary's largest frequency error before was NaN;
    it is the largest over the paired modes, as the status words say, the unpaired one listed."""
    import skfem
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, 13), np.linspace(0, 1, 7))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP2()))
    c = mesh.p[:, mesh.t].mean(axis=1)
    f = np.where(c[0] > 1.0, 0.35, 1.0)
    k, m = su.plane_stress_forms(nu=0.3)
    model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 2e11 * f, "rho": 7.7e3 * f},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())
    rng = np.random.default_rng(0)
    at = np.array([rng.uniform(0.3, 0.9), rng.uniform(0.2, 0.8)])
    patch = np.sort(np.argsort(np.linalg.norm(model.points[model.cells].mean(axis=1) - at, axis=1))[:8])
    rng.uniform(0.5, 0.7)
    labels = model.dof_labels()
    dofs = [labels[i] for i in sorted(rng.choice(len(labels), 24, replace=False))]
    rho = model.parameters["rho"].copy()
    rho[patch] *= 1.5
    data = su.ModalData.from_model(model.with_parameters(rho=rho), modes=range(6), dofs=dofs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = su.update(model, data, parameters=["rho"], mass=True)
    s = res.summary()
    assert s["unpaired_measured_before"] == [4]
    err = np.abs(np.asarray(s["frequency_error_before"]))
    assert np.isfinite(s["max_frequency_error_before"])
    assert s["max_frequency_error_before"] == pytest.approx(np.nanmax(err))
    assert f"{100 * s['max_frequency_error_before']:.3g} %" in res.status_reason


def _zone_plate(f):
    """A P1 plate 2 x 1 clamped at x = 0 given as 8 zone stiffness matrices (free DOF) and its mass
    matrix, zone j x f[j]: a model from another code's matrices."""
    import skfem
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, 17), np.linspace(0, 1, 9))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms(nu=0.3)
    plate = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())
    c = plate.points[plate.cells].mean(axis=1)
    zone = np.minimum((c[:, 0] * 2).astype(int), 3) * 2 + np.minimum((c[:, 1] * 2).astype(int), 1)
    parts = [plate.with_parameters(E=np.where(zone == z, 1.0, 0.0)).K() * f[z] for z in range(8)]
    names = [f"zone{z}" for z in range(8)]
    return su.ParametricModel.from_matrices(parts, mass=plate.M(), names=names), names


@pytest.mark.slow
def test_the_fit_of_all_global_parameters_that_stops_short_is_followed_by_the_selection():
    """8 zone factors, one zone x 0.69, 6 exact modes at 20 DOF: the fit of all of them ("modal",
    frequencies first) stalled with every zone moved; the selection finds the zone exactly."""
    f = np.ones(8)
    f[4] = 0.6910885
    model, names = _zone_plate(np.ones(8))
    truth, _ = _zone_plate(f)
    dofs = [int(i) for i in sorted(np.random.default_rng(0).choice(truth.ndofs, 20, replace=False))]
    data = su.ModalData.from_model(truth, modes=range(6), dofs=dofs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = su.update(model, data, names)
    assert res.status == "converged"
    assert "the sparse selection ('greedy') ran too" in res.method_reason
    np.testing.assert_allclose([res.changes[nm][0] for nm in names], f - 1, atol=1e-6)
