"""expand_mode (paper Eq. 15): exactness, rigid-body modes, the projector basis, splu vs PARDISO."""
import sys

import numpy as np
import pytest
import scipy.sparse as sp
import skfem

import skfem_update as su
from skfem_update.model.forms import plane_stress_forms
import skfem_update.linalg.expansion as exp_mod
import skfem_update.linalg.factor as ex
from skfem_update.linalg.expansion import ExpansionError, expand_mode

HAVE_PARDISO = ex.have_pardiso()
needs_pardiso = pytest.mark.skipif(not HAVE_PARDISO, reason="pypardiso not importable")
SOLVERS = ["splu", pytest.param("pardiso", marks=needs_pardiso)]
NU = 0.3
_k, _m = plane_stress_forms(NU)


@pytest.fixture(scope="module")
def plate():
    """Plane-stress cantilever, 16 x 16 nodes (480 free DOF), its 6 lowest modes, 12 sensors."""
    x = np.linspace(0.0, 1.0, 16)
    mesh = skfem.MeshTri.init_tensor(x, x).with_boundaries({"left": lambda p: np.isclose(p[0], 0.0)})
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    model = su.ParametricModel.from_forms(basis, stiffness=_k, mass=_m, parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs("left").all())
    f, V = model.modes(6)
    lam = (2 * np.pi * f) ** 2
    rows = np.sort(np.random.default_rng(3).choice(model.ndofs, 12, replace=False))
    return model, lam, V, rows


def _truss():
    nodes = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [0, 1], [1, 1], [2, 1], [3, 1]], float)
    members = [(0, 1), (1, 2), (2, 3), (4, 5), (5, 6), (6, 7), (0, 4), (1, 5), (2, 6), (3, 7),
               (0, 5), (1, 6), (2, 7)]
    return su.truss2d(nodes, members, E=1e3, A=1.0, rho=1.0)       # free-free: 3 rigid modes


@pytest.mark.parametrize("solver", SOLVERS)
def test_exact_on_error_free_model(plate, solver):
    model, lam, V, rows = plate
    K, M = model.K(), model.M()
    for i in (0, 2, 5):
        e = expand_mode(K - lam[i] * M, rows, V[rows, i], solver=solver)
        assert np.linalg.norm(e.v - V[:, i]) <= 1e-8 * np.linalg.norm(V[:, i])
        assert np.linalg.norm(e.residual) <= 1e-8 * np.linalg.norm(K @ V[:, i])
        assert np.array_equal(e.v[rows], V[rows, i])                # measured part kept exactly


@pytest.mark.parametrize("solver", SOLVERS)
def test_rigid_body_mode_free_free_truss(solver):
    m = _truss()
    K = m.K()
    f, V = m.modes(4)
    assert np.allclose(f[:3], 0.0) and f[3] > 0
    rows = np.array([m.dof(0, "ux"), m.dof(0, "uy"), m.dof(3, "uy")])   # these fix the rigid motion
    for i in range(3):
        e = expand_mode(K, rows, V[rows, i], solver=solver)            # w = 0: Z = K, singular
        assert np.linalg.norm(e.v - V[:, i]) <= 1e-10 * np.linalg.norm(V[:, i])
        assert np.linalg.norm(e.residual) <= 1e-10 * abs(K).max() * np.linalg.norm(V[:, i])


@pytest.mark.parametrize("solver", SOLVERS)
def test_Q_orthonormal_and_orthogonal_to_ZN(plate, solver):
    model, lam, V, rows = plate
    Z = sp.csc_matrix(model.K() - 0.9 * lam[2] * model.M())          # indefinite, between modes
    vM = V[rows, 2] * (1 + 0.05 * np.random.default_rng(0).standard_normal(rows.size))   # not exact
    e = expand_mode(Z, rows, vM, solver=solver)
    Q = e.Q
    assert Q.shape == (model.ndofs, rows.size)
    assert np.abs(Q.T @ Q - np.eye(rows.size)).max() < 1e-10
    un = np.setdiff1d(np.arange(model.ndofs), rows)
    ZN = Z[:, un]
    assert np.abs(ZN.T @ Q).max() <= 1e-10 * abs(Z).max()
    # the residual of the least-squares expansion lies in range(Q): Z_N^T (Z v) = 0
    assert np.linalg.norm(ZN.T @ e.residual) <= 1e-10 * abs(Z).max() * np.linalg.norm(e.residual)
    assert np.linalg.norm(e.residual - Q @ (Q.T @ e.residual)) <= 1e-10 * np.linalg.norm(e.residual)
    assert expand_mode(Z, rows, vM, want_Q=False, solver=solver).Q is None


@needs_pardiso
def test_pardiso_agrees_with_splu(plate):
    model, lam, V, rows = plate
    K, M = model.K(), model.M()
    un = np.setdiff1d(np.arange(model.ndofs), rows)
    # a clamped-sensor eigenvalue makes Z_NN singular; the augmented system must not care
    mu = np.linalg.eigvalsh(np.linalg.solve(M[un][:, un].toarray(), K[un][:, un].toarray()))
    w2_clamped = float(mu[np.argmin(np.abs(mu - 0.9 * lam[2]))])
    vM = V[rows, 2] * (1 + 0.05 * np.random.default_rng(1).standard_normal(rows.size))
    for w2 in (0.9 * lam[2], w2_clamped, lam[4]):
        Z = K - w2 * M
        a = expand_mode(Z, rows, vM, solver="splu")
        b = expand_mode(Z, rows, vM, solver="pardiso")
        assert np.linalg.norm(b.v - a.v) <= 1e-10 * np.linalg.norm(a.v)
        assert np.linalg.norm(b.residual - a.residual) <= 1e-10 * max(np.linalg.norm(a.residual), 1e-300) + \
            1e-12 * abs(Z).max() * np.linalg.norm(a.v)
        # same projector (the basis itself is defined up to rotation)
        assert np.abs(b.Q @ b.Q.T - a.Q @ a.Q.T).max() < 1e-10


@needs_pardiso
def test_pardiso_refactors_each_matrix(plate):
    """Same sparsity pattern, different values, one after the other: no stale factorization."""
    model, lam, V, rows = plate
    K, M = model.K(), model.M()
    for i in (1, 3, 1):
        Z = K - lam[i] * M
        e = expand_mode(Z, rows, V[rows, i], solver="pardiso")
        assert np.linalg.norm(e.v - V[:, i]) <= 1e-8 * np.linalg.norm(V[:, i])


@pytest.mark.parametrize("solver", SOLVERS)
def test_regularization_fallback(solver, monkeypatch):
    """An unmeasured DOF that nothing determines (zero row and column of Z)."""
    Z = sp.csc_matrix(np.array([[2., -1, 0, 0], [-1, 2, 0, -1], [0, 0, 0, 0], [0, -1, 0, 1]]))
    calls = []
    real = exp_mod.expand_mode

    def spy(*a, **k):
        calls.append(k.get("regularization", 0.0))
        return real(*a, **k)

    monkeypatch.setattr(exp_mod, "expand_mode", spy)
    e = exp_mod.expand_mode(Z, np.array([0]), np.array([1.0]), solver=solver)
    assert np.allclose(e.v, [1.0, 5 / 3, 0.0, 2.0])
    assert np.allclose(e.residual, [1 / 3, 1 / 3, 0.0, 1 / 3])
    if solver == "splu":                  # splu meets the exact singularity and retries regularized
        assert calls == [0.0, 1e-12]


@pytest.mark.parametrize("solver", SOLVERS)
def test_fallback_retries_with_the_same_solver(solver, monkeypatch):
    seen = []
    real = ex._solve_pardiso if solver == "pardiso" else ex._solve_splu

    def flaky(A, rhs, *a):
        seen.append(A.shape)
        if len(seen) == 1:
            raise ex.SingularMatrix("forced")
        return real(A, rhs, *a)

    monkeypatch.setattr(ex, "_solve_pardiso" if solver == "pardiso" else "_solve_splu", flaky)
    K = sp.csc_matrix(np.array([[2., -1, 0], [-1, 2, -1], [0, -1, 1]]))
    lam, V = np.linalg.eigh(K.toarray())
    e = expand_mode(K - lam[0] * sp.identity(3), np.array([0]), V[[0], 0], solver=solver)
    assert len(seen) == 2 and np.allclose(e.v, V[:, 0], atol=1e-8)


def test_unresolvable_raises_expansion_error(monkeypatch):
    monkeypatch.setattr(ex, "_solve_splu", lambda A, rhs: (_ for _ in ()).throw(ex.SingularMatrix("x")))
    with pytest.raises(ExpansionError, match="do not determine"):
        expand_mode(sp.identity(3, format="csc"), np.array([0]), np.array([1.0]), solver="splu")


def test_solver_choice(monkeypatch):
    with pytest.raises(ValueError, match="solver must be"):
        expand_mode(sp.identity(3, format="csc"), np.array([0]), np.array([1.0]), solver="umfpack")
    assert ex.resolve_solver("auto", ex.AUTO_PARDISO_MIN_DOFS - 1) == "splu"
    assert ex.resolve_solver("auto", ex.AUTO_PARDISO_MIN_DOFS) == ("pardiso" if HAVE_PARDISO else "splu")
    monkeypatch.setitem(sys.modules, "pypardiso", None)             # "not installed"
    assert not ex.have_pardiso()
    assert ex.resolve_solver("auto", 10 ** 6) == "splu"
    with pytest.raises(ImportError, match=r"pip install skfem-update\[fast\]"):
        expand_mode(sp.identity(3, format="csc"), np.array([0]), np.array([1.0]), solver="pardiso")
