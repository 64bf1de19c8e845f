"""Exact eigen-sensitivities (Fox eigenvalues, Nelson-adjoint sensor shapes) against central
finite differences of the eigen-solution: the oracle, never used by the engine."""
import numpy as np
import pytest
import scipy.sparse as sp
import skfem

import skfem_update as su
from skfem_update.linalg.sensitivity import ModalLinearization, clusters
from skfem_update.updating import ParameterSpace


def _fd(model, ps, mass, k, q, ref_V, rows, h=1e-4):
    out = []
    for s in (h, -h):
        x = np.zeros(ps.size)
        x[q] = s
        f, V = ps.model_at(x, mass).modes(k)
        V = V * np.sign(np.einsum("ij,ij->j", V, model.M() @ ref_V))
        out.append(((2 * np.pi * f) ** 2, V[rows]))
    return (out[0][0] - out[1][0]) / (2 * h), (out[0][1] - out[1][1]) / (2 * h)


def _plate():
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 4, 17), np.linspace(0, 1, 5))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms()
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1e3, "rho": 1.0},
                                         fixed_dofs=basis.get_dofs(lambda x: x[0] == 0).all())


CASES = {
    "floating truss (3 rigid modes)": (su.paper_truss, ["E", "A"], [(3, "ux"), (8, "ux"), (15, "uy"), (20, "uy")], 10),
    "cantilever frame": (su.paper_cantilever2d, ["E", "I", "rho"], [(4, "uy"), (8, "uy"), (12, "uy"), (20, "uy")], 6),
    "plane-stress plate (from_forms)": (_plate, ["E", "rho"], [(20, "uy"), (40, "ux"), (60, "uy"), (84, "uy")], 6),
}


@pytest.mark.parametrize("case", list(CASES))
def test_parameter_derivatives_match_finite_differences(case):
    build, names, labels, k = CASES[case]
    model = build()
    rows = np.array([model.dof(*d) for d in labels])
    f, V = model.modes(k)
    lam = (2 * np.pi * f) ** 2
    ps = ParameterSpace(model, names)
    lin = ModalLinearization(model.K(), model.M(), lam, V, rows)
    dlam, dphi = lin.parameter_derivatives(model, ps, mass=True)
    assert lin.n_factorizations == k          # one per mode, reused for every parameter
    flex = lam > 1e-6 * lam.max()
    for q in np.random.default_rng(1).choice(ps.size, 5, replace=False):
        fdl, fdp = _fd(model, ps, True, k, q, V, rows)
        np.testing.assert_allclose(dlam[flex, q], fdl[flex], rtol=1e-5, atol=1e-6 * lam.max())
        # relative to the largest derivative over the modes (a mode whose derivative is ~0 by
        # symmetry has central differences of round-off and O(h^2) size only)
        scale = np.abs(fdp[:, flex]).max()
        err = np.abs(dphi[:, flex, q] - fdp[:, flex]).max(axis=0)
        assert np.all(err <= 1e-4 * scale), \
            f"{ps.label(q)}: shape derivatives differ from finite differences"


def test_direction_matrices_spring_and_mass():
    """A grounded spring and a point mass as direction matrices (what discovery screens), against
    central differences of the model with a spring / mass group added."""
    model = su.paper_cantilever2d()
    rows = np.array([model.dof(i, "uy") for i in (5, 10, 20)])
    f, V = model.modes(5)
    lam = (2 * np.pi * f) ** 2
    lin = ModalLinearization(model.K(), model.M(), lam, V, rows)
    n = model.ndofs
    d = model.dof(14, "uy")
    E = sp.csc_matrix(([1.0], ([d], [d])), shape=(n, n))
    k0, m0 = 50.0, 1e-4
    dlam = lin.eigenvalue_derivatives([k0 * E, None], [None, m0 * E])
    dphi = lin.shape_derivatives([k0 * E, None], [None, m0 * E])
    h = 1e-4
    K, M = model.K(), model.M()
    for j, (dK, dM) in enumerate(((k0 * E, 0 * E), (0 * E, m0 * E))):
        res = []
        for s in (h, -h):
            f2, V2 = su.ParametricModel.from_matrices([K + s * dK], mass=M + s * dM).modes(5)
            V2 = V2 * np.sign(np.einsum("ij,ij->j", V2, model.M() @ V))
            res.append(((2 * np.pi * f2) ** 2, V2[rows]))
        fd = (res[0][0] - res[1][0]) / (2 * h)
        assert np.all(np.abs(dlam[:, j] - fd) <= 1e-5 * np.abs(fd) + 1e-7 * lam), (dlam[:, j], fd)
        np.testing.assert_allclose(dphi[:, :, j], (res[0][1] - res[1][1]) / (2 * h), rtol=1e-4,
                                   atol=1e-5 * np.abs(dphi[:, :, j]).max())


def test_repeated_pair_trace():
    """Symmetric 3D beam (Iy = Iz): the pair's eigenvalue derivatives sum to the trace rule."""
    model = su.paper_cantilever3d()
    f, V = model.modes(4)
    lam = (2 * np.pi * f) ** 2
    assert [c.tolist() for c in clusters(lam)] == [[0, 1], [2, 3]]
    ps = ParameterSpace(model, ["Iy"])
    rows = np.array([model.dof(i, "uy") for i in (5, 10, 20)])
    lin = ModalLinearization(model.K(), model.M(), lam, V, rows)
    dlam, dphi = lin.parameter_derivatives(model, ps, mass=False)
    assert np.all(np.isfinite(dphi))
    q = 3
    x = np.zeros(ps.size)
    h = 1e-3
    sums = []
    for s in (h, -h):
        x[q] = s
        f2, _ = ps.model_at(x, False).modes(4)
        sums.append(((2 * np.pi * f2) ** 2)[:2].sum())
    np.testing.assert_allclose(dlam[:2, q].sum(), (sums[0] - sums[1]) / (2 * h), rtol=1e-5)


def test_bad_input():
    model = su.paper_cantilever2d()
    f, V = model.modes(3)
    with pytest.raises(ValueError, match="Phi must be"):
        ModalLinearization(model.K(), model.M(), f, V[:-1])
    with pytest.raises(ValueError, match="sensor rows"):
        ModalLinearization(model.K(), model.M(), f, V, rows=[model.ndofs])


def test_modal_fit_jacobian_matches_forward_differences():
    """The modal-property residual's exact Jacobian (used by method="modal") against the
    forward-difference oracle it replaced."""
    from skfem_update.weights import modal_residual_weights
    from skfem_update.objective import ModalPropertyResidual

    truth = su.paper_cantilever2d()
    model = truth.with_parameters(E=truth.parameters["E"] * 0.97)
    data = su.ModalData.from_model(truth, modes=range(4), dofs=[(i, "uy") for i in (4, 8, 12, 16, 20)])
    ps = ParameterSpace(model, ["E", "rho"])
    rows = data.resolve(model)
    prob = ModalPropertyResidual(ps, data, rows, True, *modal_residual_weights(data, 1.0, False))
    x = np.random.default_rng(3).normal(0, 0.02, ps.size)
    p = prob.at(x)
    cols = np.array([0, 5, 19, 20, 33])
    J = prob.jacobian_at(p, cols)
    h = 1e-5                  # central differences (forward ones with h = 1e-7 are round-off at 1e-4)
    Jfd = np.empty_like(J)
    for a, q in enumerate(cols):
        e = np.zeros(ps.size)
        e[q] = h
        Jfd[:, a] = (prob.at(x + e, near=p).r - prob.at(x - e, near=p).r) / (2 * h)
    np.testing.assert_allclose(J, Jfd, rtol=1e-4, atol=1e-5 * np.abs(Jfd).max())


def test_pardiso_kept_analysis_matches_splu(monkeypatch):
    """Above the PARDISO size the adjoints share one analysis (dropped DOF as identity rows,
    Factorization.refactor); the shape derivatives equal the SuperLU route's to round-off."""
    pytest.importorskip("pypardiso")
    import skfem_update.linalg.factor as ex
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, 41), np.linspace(0, 1, 29))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms()
    model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs(lambda x: x[0] == 0).all())
    assert model.ndofs >= ex.AUTO_PARDISO_MIN_DOFS
    f, V = model.modes(8)
    lam = (2 * np.pi * f) ** 2
    rows = np.random.default_rng(0).choice(model.ndofs, 12, replace=False)
    ps = ParameterSpace(model, ["E"])
    reused = []
    real = ex.Factorization.refactor
    monkeypatch.setattr(ex.Factorization, "refactor", lambda self, A, upper=False: reused.append(real(self, A, upper))
                        or reused[-1])
    lin = ModalLinearization(model.K(), model.M(), lam, V, rows, modes=np.arange(5), solver="pardiso")
    dl_p, dphi_p = lin.parameter_derivatives(model, ps, mass=False)
    assert reused == [True] * 4                                        # 5 modes, one analysis
    lin_s = ModalLinearization(model.K(), model.M(), lam, V, rows, modes=np.arange(5), solver="splu")
    dl_s, dphi_s = lin_s.parameter_derivatives(model, ps, mass=False)
    np.testing.assert_allclose(dl_p, dl_s, rtol=1e-12, atol=1e-12 * np.abs(dl_s).max())
    assert np.abs(dphi_p - dphi_s).max() <= 1e-9 * np.abs(dphi_s).max()
