"""The Jacobian's adjoints on one factorization: the CG tolerance of a Gauss-Newton Jacobian against
the direct route, the multi-shift CG in its coefficient form, the priced route choice, and a plate
family lending its eigen-solver's factorization to the Jacobian at the point solved last."""
import numpy as np
import scipy.sparse as sp
import skfem

import skfem_update as su
from skfem_update.linalg import deflated, eigen
from skfem_update.linalg.sensitivity import ModalLinearization
from skfem_update.updating import ParameterSpace


def _plate(nx=60, ny=20, seed=0):
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 3, nx + 1), np.linspace(0, 1, ny + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms()
    E = 1.0 + 0.3 * np.random.default_rng(seed).random(mesh.nelements)
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": E, "rho": 1.0},
                                         fixed_dofs=basis.get_dofs(lambda x: x[0] == 0).all())


def _rows(model, n, seed=0):
    return np.random.default_rng(seed).choice(model.ndofs, n, replace=False)


def _derivatives(model, lam, V, rows, **kw):
    ps = ParameterSpace(model, ["E"])
    lin = ModalLinearization(model.K(), model.M(), lam, V, rows, modes=np.arange(6), **kw)
    return lin, lin.parameter_derivatives(model, ps, mass=False)[1]


def test_jacobian_tolerance_matches_direct_with_fewer_solves():
    model = _plate()
    f, V = model.modes(12)
    lam = (2 * np.pi * f) ** 2
    rows = _rows(model, 20)
    _, dp_d = _derivatives(model, lam, V, rows, adjoint_route="direct")
    exact, dp_e = _derivatives(model, lam, V, rows, adjoint_route="deflated")
    loose, dp_l = _derivatives(model, lam, V, rows, adjoint_route="deflated", adjoint_rtol=deflated.JACOBIAN_RTOL)
    assert exact.n_krylov_fallbacks == 0 and loose.n_krylov_fallbacks == 0
    assert loose.n_krylov_iterations < exact.n_krylov_iterations
    fro = np.linalg.norm(dp_l - dp_d) / np.linalg.norm(dp_d)
    assert fro < 1e-6                                            # Jacobian error, relative Frobenius
    assert np.linalg.norm(dp_e - dp_d) / np.linalg.norm(dp_d) < 1e-8


def _vector_form(A, F, M, MPhi, Phi, c, mus, rtol, maxiter):
    """The multi-shift CG with every shifted system kept as vectors (the textbook form)."""
    s0 = 1.0 / mus.max()
    shifts = 1.0 / mus - s0
    ns, m = shifts.size, c.shape[1]
    r, p = c.copy(), c.copy()
    rr = np.einsum("ij,ij->j", r, A @ r)
    x, ps = np.zeros((ns,) + c.shape), np.repeat(c[None], ns, axis=0)
    z_old, z, a_old, b_old = np.ones((ns, m)), np.ones((ns, m)), np.ones(m), np.zeros(m)
    for _ in range(maxiter):
        Mp = M @ p
        q = s0 * p - F(Mp - MPhi @ (Phi.T @ Mp))
        a = rr / np.einsum("ij,ij->j", A @ p, q)
        denom = a * b_old * (z_old - z) + z_old * a_old * (1.0 + shifts[:, None] * a)
        z_new = z * z_old * a_old / denom
        ratio = z_new / z
        x += (a * ratio)[:, None, :] * ps
        r = r - a * q
        rr_new = np.einsum("ij,ij->j", r, A @ r)
        b = rr_new / rr
        ps = (b * ratio ** 2)[:, None, :] * ps + z_new[:, None, :] * r[None]
        p = r + b * p
        z_old, z, a_old, b_old, rr = z, z_new, a, b, rr_new
    return [x[s] / mus[s] for s in range(ns)]


def test_coefficient_form_equals_the_vector_form():
    rng = np.random.default_rng(3)
    n, k = 60, 4
    K = sp.diags(np.linspace(1.0, 40.0, n)) + sp.random(n, n, density=0.05, random_state=1) * 0.1
    K = sp.csc_matrix(K + K.T)
    M = sp.identity(n, format="csc")
    lam, Phi = np.linalg.eigh(K.toarray())
    lam, Phi = lam[:k], Phi[:, :k]
    sigma = lam[0] - 1.0
    A = sp.csc_matrix(K - sigma * M)
    Ad = A.toarray()

    class _F:
        def solve(self, b):
            return np.linalg.solve(Ad, b)

    MPhi = M @ Phi
    c = rng.standard_normal((n, 3))
    c -= MPhi @ (Phi.T @ c)
    c = np.linalg.solve(Ad, c)
    mus = lam[:3] - sigma
    ys, it, _, broke = deflated._multishift_cg(A, _F(), M, MPhi, Phi, c, mus, 1e-300, 6)
    assert not broke and it == 6
    assert all(y is None for y in ys)                 # not converged at 1e-300: nothing returned
    ys, it, _, _ = deflated._multishift_cg(A, _F(), M, MPhi, Phi, c, mus, 1e-8, 40)
    ref = _vector_form(A, _F().solve, M, MPhi, Phi, c, mus, 0.0, it)
    for y, yr in zip(ys, ref, strict=True):
        assert np.linalg.norm(y - yr) <= 1e-10 * np.linalg.norm(yr)


def test_route_choice_prices_the_analysis():
    # PARDISO's analyses (factor nonzeros, Mflop) of a 1e5-DOF plate and of a 5e4 / 2e5-DOF tet
    # block, 38 / 42 rows, 6 modes, the iterations of the Jacobian tolerance: the plate's
    # factorization costs about one block solve (direct, even with the eigen-solver's Cholesky lent),
    # the tet blocks' many (deflated)
    its = 9.0
    assert not deflated.pays(100_016, 38, 6, 8_212_443, 1955.0, its)
    assert not deflated.pays(100_016, 38, 6, 8_212_443, 1955.0, its, factored=True)
    assert deflated.pays(49_932, 42, 6, 23_952_972, 21901.0, its)
    assert deflated.pays(199_671, 42, 6, 174_000_000, 381098.0, its)
    lent, own = (deflated.route_costs(49_932, 42, 6, 23_952_972, 21901.0, its, factored=f)[0] for f in (True, False))
    assert lent < own                                   # the lent Cholesky saves its factorization
    assert deflated.route_costs(1000, 10, 6, 10_000, 1.0, float("inf"))[0] == float("inf")


def test_a_plate_family_lends_its_factorization(monkeypatch):
    monkeypatch.setattr(eigen, "LEND_FACTOR", True)
    model = _plate(nx=90, ny=30)                          # above REUSE_MIN_DOFS: the analysis route
    assert model.ndofs >= eigen.REUSE_MIN_DOFS
    f, V = model.modes(12)
    state = model.eigen_state(create=False)
    K, M = model.K(), model.M()
    kept = state.factor_for(K, M)
    assert kept is not None and kept[0] < (2 * np.pi * f[0]) ** 2
    lam = (2 * np.pi * f) ** 2
    rows = _rows(model, 20, seed=1)
    lent, dp_lent = _derivatives(model, lam, V, rows, adjoint_route="deflated", factor=kept,
                                 adjoint_rtol=deflated.JACOBIAN_RTOL)
    assert lent.n_factorizations == 0 and lent.route == "deflated"
    _, dp_d = _derivatives(model, lam, V, rows, adjoint_route="direct")
    assert np.linalg.norm(dp_lent - dp_d) / np.linalg.norm(dp_d) < 1e-6
    # the next solution renews the lent factor in place (numeric phase) and still lends it
    other = model.with_parameters(E=1.1 * np.ones(model.nelements))
    other.modes(12)
    assert state.factor_for(other.K(), other.M()) is not None
    assert state.factor_for(K, M) is None
    state.release()


def test_release_numeric_keeps_the_plate_familys_analysis(monkeypatch):
    """A Jacobian priced direct frees the lent numeric factor only: the next eigen-solution still
    refactors on the kept analysis, and its frequencies equal a fresh solution's."""
    monkeypatch.setattr(eigen, "LEND_FACTOR", True)
    model = _plate(nx=90, ny=30, seed=4)
    model.modes(12)
    state = model.eigen_state(create=False)
    n_fact = state.counts.get("factorizations", 0)
    state.release_numeric()
    assert state.factor is not None and state.factor_for(model.K(), model.M()) is None
    other = model.with_parameters(E=0.9 * model.parameters["E"])
    f = other.modes(12)[0]
    assert state.counts.get("factorizations", 0) == n_fact and state.counts.get("refactorizations", 0) >= 1
    fresh = other.with_parameters(E=other.parameters["E"])
    fresh._cache.pop("eigen", None)
    monkeypatch.setattr(eigen, "REUSE_MIN_DOFS", 10 ** 12)          # the route without any state
    ref = fresh.modes(12)[0]
    assert np.max(np.abs(f - ref)) <= 1e-10 * ref[-1]
    state.release()
