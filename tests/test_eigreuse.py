"""One Cholesky of K - shift M shared by the eigen-solver and the deflated Nelson adjoints: the
Jacobian with the eigen-solver's factorization (or handing its own to the eigen-solver) equals the
Jacobian that makes and frees its own, and the route choice on measured analyses."""
import dataclasses

import numpy as np
import pytest
import skfem

import skfem_update as su
from skfem_update.linalg import deflated, eigen
from skfem_update.linalg.factor import have_pardiso
from skfem_update.linalg.pattern import combine
from skfem_update.linalg.sensitivity import ModalLinearization
from skfem_update.model import parametric
from skfem_update.model.forms import solid_forms
from skfem_update.objective import ModalPropertyResidual
from skfem_update.updating import ParameterSpace
from skfem_update.weights import modal_residual_weights


def _tet_block(nx=20, ny=5, nz=5):
    """A clamped tet block of 2,160 free DOF (PARDISO's size in the "auto" solver)."""
    mesh = skfem.MeshTet.init_tensor(np.linspace(0, 4, nx + 1), np.linspace(0, 1, ny + 1), np.linspace(0, 0.6, nz + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTetP1()))
    k, m = solid_forms(nu=0.3)
    E = 1.0 + 0.2 * np.random.default_rng(3).random(mesh.nelements)
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": E, "rho": 1.0},
                                         fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())


def _shift(K, M):
    return -1e-6 * float(np.mean(K.diagonal())) / float(np.mean(M.diagonal()))


def test_deflated_adjoints_with_a_given_factorization_match_their_own():
    """The eigen-solver's factorization of K - shift M gives the adjoints the deflated route's own
    Cholesky gives (1e-10 relative), makes no factorization and is not freed; ``keep`` hands the
    route's own factorization to the caller."""
    model = _tet_block()
    K, M = model.K(), model.M()
    f, V = model.modes(10)
    lam = (2 * np.pi * f) ** 2
    rows = np.concatenate([np.random.default_rng(0).choice(model.ndofs, 9, replace=False), [-1]])
    ps = ParameterSpace(model, ["E", "rho"])
    s = _shift(K, M)
    F = parametric._pencil_factor(combine(K, M, 1.0, -s), s)
    own = ModalLinearization(K, M, lam, V, rows, modes=np.arange(6), adjoint_route="deflated", keep_factor=True)
    lent = ModalLinearization(K, M, lam, V, rows, modes=np.arange(6), adjoint_route="deflated", factor=(s, F))
    dl0, dp0 = own.parameter_derivatives(model, ps, mass=True)
    dl1, dp1 = lent.parameter_derivatives(model, ps, mass=True)
    assert own.n_factorizations == 1 and lent.n_factorizations == 0
    assert own.n_krylov_fallbacks == 0 and lent.n_krylov_fallbacks == 0
    np.testing.assert_array_equal(dl0, dl1)                       # Fox: no solve
    assert np.abs(dp1 - dp0).max() <= 1e-10 * np.abs(dp0).max()
    sigma, kept, seconds = own.kept_factor
    assert sigma == pytest.approx(s, rel=1e-12) and seconds >= 0
    x = np.random.default_rng(1).standard_normal(model.ndofs)
    A = (K - s * M).tocsr()
    for G in (F, kept):                                           # both still usable: nothing freed them
        assert np.linalg.norm(A @ G.solve(x) - x) <= 1e-8 * np.linalg.norm(x)
        G.free()


def test_a_factorization_not_below_the_spectrum_is_not_used():
    """A factorization whose shift is not below every eigenvalue is not the deflated route's A:
    the route makes its own."""
    model = _tet_block(10, 3, 3)
    K, M = model.K(), model.M()
    f, V = model.modes(8)
    lam = (2 * np.pi * f) ** 2
    s = 0.5 * (lam[0] + lam[1])
    F = parametric._pencil_factor(combine(K, M, 1.0, -s), s)
    lin = ModalLinearization(K, M, lam, V, np.arange(0, model.ndofs, 97), modes=np.arange(4),
                             adjoint_route="deflated", factor=(s, F))
    lin.adjoints()
    assert lin.n_factorizations == 1
    F.free()


def _objective(model):
    truth = dataclasses.replace(model).with_parameters(E=model.parameters["E"] * np.where(
        np.arange(model.nelements) % 7 == 0, 0.7, 1.0))
    top = np.flatnonzero(np.isclose(model.points[:, 2], 0.6) & (model.points[:, 0] > 0))[::6]
    data = su.ModalData.from_model(truth, modes=range(5), dofs=[(int(n), "uz") for n in top])
    ps = ParameterSpace(model, ["E"])
    return ModalPropertyResidual(ps, data, data.resolve(model), False, *modal_residual_weights(data))


def _path(monkeypatch, shared: bool, block: bool):
    """Iterate p0, its Jacobian, a trial p1 near it, the Jacobian at p1; (residuals, Jacobians,
    factorizations after each Jacobian, objective, state)."""
    monkeypatch.setattr(eigen, "REUSE_MIN_DOFS", 0 if shared else 2 ** 62)
    monkeypatch.setattr(eigen, "reuse_pays", lambda *a, shared=shared: shared)
    monkeypatch.setattr(eigen, "REUSE_BLOCK", block)
    model = _tet_block()
    step = 0.05 * np.random.default_rng(2).standard_normal(model.nelements)
    obj = _objective(model)
    p0 = obj.at(np.zeros(obj.size))
    J0 = obj.jacobian_at(p0)
    n0 = obj.n_factorizations
    p1 = obj.at(step, near=p0)
    J1 = obj.jacobian_at(p1)
    return (p0.r, J0, p1.r, J1), (n0, obj.n_factorizations), obj, obj.ps.model.eigen_state(create=False)


@pytest.fixture
def deflated_everywhere(monkeypatch):
    monkeypatch.setattr(deflated, "MIN_DOFS", 0)
    monkeypatch.setattr(deflated, "pays", lambda *a, **k: True)
    monkeypatch.setattr(eigen.EigenState, "budget", lambda self: 1e9)


@pytest.mark.skipif(not have_pardiso(), reason="the shared Cholesky is PARDISO's")
def test_jacobians_use_the_eigen_solvers_factorization(deflated_everywhere, monkeypatch):
    """The default sharing (ARPACK per solution, its factorization kept): both Jacobians, each at
    the point solved last, make no factorization; residuals and Jacobians equal those of the route
    that keeps nothing (1e-8 relative)."""
    ref, nref, _, none = _path(monkeypatch, shared=False, block=False)
    got, n, _, st = _path(monkeypatch, shared=True, block=False)
    assert none is None and nref == (1, 2)
    assert n == (0, 0) and st.counts["lent"] == 2 and st.counts["arpack"] == 2
    assert "adopted" not in st.counts and "block_reused" not in st.counts
    for a, b in zip(got, ref, strict=True):
        assert np.abs(a - b).max() <= 1e-8 * np.abs(b).max()
    st.release()


@pytest.mark.skipif(not have_pardiso(), reason="the shared Cholesky is PARDISO's")
def test_block_reuse_takes_the_jacobians_factorization(deflated_everywhere, monkeypatch):
    """With the block iteration on (``REUSE_BLOCK``): the first Jacobian uses the eigen-solver's
    factorization, the trial's eigen-solution is preconditioned by it (block Davidson), the second
    Jacobian's Cholesky is handed to the state; the answers equal the route that keeps nothing."""
    ref, nref, obj, _ = _path(monkeypatch, shared=False, block=False)
    got, n, _, st = _path(monkeypatch, shared=True, block=True)
    assert n == (0, 1)
    assert st.counts["lent"] == 1 and st.counts["adopted"] == 1 and st.counts["block_reused"] == 1
    r0, J0, r1, J1 = got
    q0, K0, q1, K1 = ref
    for a, b in ((r0, q0), (J0, K0)):                            # same eigenpairs (ARPACK at p0)
        assert np.abs(a - b).max() <= 1e-8 * np.abs(b).max()
    # at p1 the block solver's eigenpairs agree with ARPACK's to its tolerance (shift-inverted
    # residual 1e-10: frequencies to ~1e-10, shapes to ~1e-9 at the sensors)
    nf = obj.flex.size
    np.testing.assert_allclose(r1[:nf], q1[:nf], rtol=0, atol=1e-9 * np.abs(q1[:nf]).max())
    assert np.abs(r1 - q1).max() <= 1e-6 * np.abs(q1).max()
    assert np.abs(J1 - K1).max() <= 1e-6 * np.abs(K1).max()
    st.release()


@pytest.mark.parametrize("case, n, nnz, mflop, pays", [
    ("plate 1e5", 100_016, 8.21e6, 1_955, False),
    ("plate 3e5", 300_024, 2.81e7, 10_197, False),
    ("plate 1e6", 1_000_480, 1.09e8, 67_186, False),
    ("solid 2e4", 20_034, 6.55e6, 3_543, True),
    ("solid 5e4", 49_932, 2.40e7, 21_901, True),
    ("solid 2e5", 199_671, 1.74e8, 381_098, True),
])
def test_reuse_route_on_measured_analyses(case, n, nnz, mflop, pays):
    """Plates keep ARPACK on a new factorization per solution (the block iteration's dense work on n
    rows outweighs a 2D factorization); tet blocks reuse the kept one (PARDISO's analyses of the
    benchmark models, docs/notes/scale.md and docs/notes/eigreuse.md)."""
    assert eigen.reuse_pays(n, 12, int(nnz), mflop) is pays
    assert eigen.block_route(n, (int(nnz), mflop), 12) is pays
    assert not eigen.block_route(n, None, 12)


@pytest.mark.skipif(not have_pardiso(), reason="the shared Cholesky is PARDISO's")
def test_update_frees_the_kept_factorization(deflated_everywhere, monkeypatch):
    """The factorization kept for the Jacobians is the update's: after ``su.update`` the caller's
    model holds none (the state's modes stay, as the next solution's start)."""
    monkeypatch.setattr(eigen, "REUSE_MIN_DOFS", 0)
    monkeypatch.setattr(eigen, "reuse_pays", lambda *a: True)
    model = _tet_block()
    obj = _objective(model)
    res = su.update(model, obj.data, ["E"], max_iter=2)
    st = model.eigen_state(create=False)
    assert st is not None and st.counts.get("lent", 0) >= 1
    assert st.factor is None and st.modes is not None
    assert np.isfinite(res.summary()["max_frequency_error_after"])
