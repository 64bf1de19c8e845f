"""The lowest modes of a family keep PARDISO's analysis of K - shift M between solutions: a 2D
family renews the numeric factor per solution and frees it after it (nothing is lent to the
Jacobians), a tet family renews its kept Cholesky in place; the eigenpairs are those of a fresh
factorization per solution. ARPACK's tolerance keeps the eigenpairs of machine precision."""
import numpy as np
import pytest
import skfem

import skfem_update as su
from skfem_update.linalg import eigen
from skfem_update.linalg.factor import Factorization, have_pardiso
from skfem_update.linalg.pattern import combine
from skfem_update.model import parametric
from skfem_update.model.forms import plane_stress_forms
from test_eigreuse import _tet_block     # the clamped 2,160-DOF tet block

pytestmark = pytest.mark.skipif(not have_pardiso(), reason="the analysis is PARDISO's")


def _plate(nx=60, ny=48):
    """A clamped plane-stress plate of 2 nx (ny + 1) = 5,880 free DOF (above ``REUSE_MIN_DOFS``)."""
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 1.2, nx + 1), np.linspace(0, 0.84, ny + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = plane_stress_forms(nu=0.3)
    E = np.ones(mesh.nelements)
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": E, "rho": 1.0},
                                         fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())


def test_release_numeric_keeps_the_analysis_for_a_refactorization():
    """After ``release_numeric`` a solve is refused; ``refactor`` on the same pattern reuses the
    analysis and solves the new matrix to round-off."""
    model = _plate()
    K, M = model.K(), model.M()
    s = -1e-6 * float(np.mean(K.diagonal())) / float(np.mean(M.diagonal()))
    F = Factorization(combine(K, M, 1.0, -s), "pardiso", spd=True, refine=0)
    b = np.random.default_rng(0).standard_normal(K.shape[0])
    F.solve(b)
    F.release_numeric()
    with pytest.raises(RuntimeError):
        F.solve(b)
    E = model.parameters["E"] * (1.0 + 0.3 * np.random.default_rng(1).random(model.nelements))
    A2 = combine(model.with_parameters(E=E).K(), M, 1.0, -s)
    assert F.refactor(A2)
    x = F.solve(b)
    assert np.linalg.norm(A2 @ x - b) <= 1e-10 * np.linalg.norm(b)
    F.free()


def test_a_plate_family_refactors_and_matches_fresh_factorizations():
    """Three models of one plate family: one factorization, then refactorizations; the last one's
    factor is kept to be lent (``LEND_FACTOR``), no earlier one's; the frequencies equal those of
    the route that keeps nothing."""
    model = _plate()
    K, M = model.K(), model.M()
    s = -1e-6 * float(np.mean(K.diagonal())) / float(np.mean(M.diagonal()))
    assert not eigen.pencil_route(K, M, s, 12) and eigen.analysis_route(K.shape[0], s)
    rng = np.random.default_rng(2)
    family = [model.with_parameters(E=model.parameters["E"] * (1.0 + 0.2 * rng.standard_normal(model.nelements)))
              for _ in range(3)]
    got = [m.modes(12)[0] for m in family]
    st = model.eigen_state(create=False)
    assert st.counts.get("factorizations") == 1 and st.counts.get("refactorizations") == 2
    assert (st.factor_for(family[-1].K(), family[-1].M()) is not None) == eigen.LEND_FACTOR
    assert st.factor_for(family[0].K(), family[0].M()) is None and st.modes is None
    old = eigen.REUSE_MIN_DOFS
    try:
        eigen.REUSE_MIN_DOFS = 10 ** 12               # the route without any state
        for m, f in zip(family, got):
            fresh = m.with_parameters(E=m.parameters["E"])
            fresh._cache.pop("eigen", None)
            ref = fresh.modes(12)[0]
            assert np.max(np.abs(f - ref)) <= 1e-10 * ref[-1]
    finally:
        eigen.REUSE_MIN_DOFS = old
    st.release()


def test_a_factorization_refactors_after_one_thread_solves():
    """The analysis runs on one MKL thread, so numeric refactorizations on MKL's threads after solves
    on one thread (ARPACK's) work (with an analysis on two threads this sequence crashed MKL) and
    solve each new matrix to round-off."""
    from skfem_update.linalg.threads import single_thread_mkl

    model = _tet_block()
    K, M = model.K(), model.M()
    s = -1e-6 * float(np.mean(K.diagonal())) / float(np.mean(M.diagonal()))
    F = Factorization(combine(K, M, 1.0, -s), "pardiso", spd=True, refine=0)
    rng = np.random.default_rng(0)
    b = rng.standard_normal(K.shape[0])
    for _ in range(3):
        with single_thread_mkl():
            F.solve(b)
        A = combine(model.with_parameters(E=model.parameters["E"] * (1 + 0.3 * rng.random(model.nelements))).K(),
                    M, 1.0, -s)
        assert F.refactor(A)
        x = F.solve(b)
        assert np.linalg.norm(A @ x - b) <= 1e-10 * np.linalg.norm(b)
    F.free()


@pytest.fixture
def tet_family_keeps(monkeypatch):
    """The tet solids' route (a kept Cholesky, lent to the Jacobians) on a block small enough for a test."""
    monkeypatch.setattr(eigen, "REUSE_MIN_DOFS", 0)
    monkeypatch.setattr(eigen, "reuse_pays", lambda *a: True)


def _family(model, n, seed):
    rng = np.random.default_rng(seed)
    E = model.parameters["E"]
    return [model.with_parameters(E=E * (1.0 + 0.3 * rng.standard_normal(E.size)).clip(0.2)) for _ in range(n)]


def test_a_tet_family_refactors_its_kept_cholesky(tet_family_keeps, monkeypatch):
    """A tet family's kept Cholesky is renewed in place (one factorization, then numeric
    refactorizations on its analysis), stays the factorization of the model solved last (for its
    Jacobian), ARPACK is asked for the k wanted pairs only, and the eigenpairs equal those of a new
    factorization per solution with the guard pairs (frequencies 1e-12, mass-normalized shapes 1e-9)."""
    asked = []
    arpack = parametric._arpack
    monkeypatch.setattr(parametric, "_arpack", lambda K, M, k, *a, **kw: asked.append(k) or arpack(K, M, k, *a, **kw))
    model = _tet_block()
    family = _family(model, 3, 4)
    got = []
    for m in family:
        got.append(m.modes(10))
        st = m.eigen_state(create=False)
        assert st.factor_for(m.K(), m.M()) is not None
    assert st.counts.get("factorizations") == 1 and st.counts.get("refactorizations") == 2
    assert asked == [10, 10, 10]
    st.release()
    monkeypatch.setattr(eigen, "KEEP_ANALYSIS", False)
    monkeypatch.setattr(eigen, "ARPACK_GUARDS", True)
    ref_family = _family(_tet_block(), 3, 4)
    for m, (f, V) in zip(ref_family, got, strict=True):
        f0, V0 = m.modes(10)
        assert np.max(np.abs(f - f0) / f0) <= 1e-12
        assert np.abs(V - V0).max() <= 1e-9 * np.abs(V0).max()
    st = ref_family[-1].eigen_state(create=False)
    assert st.counts.get("factorizations") == 3 and "refactorizations" not in st.counts
    assert asked[3:] == [10 + eigen.guard(10)] * 3
    st.release()


def test_arpack_tolerance_keeps_the_eigenpairs(monkeypatch):
    """ARPACK to ``ARPACK_TOL`` (1e-12) gives the eigenpairs of ARPACK to machine precision: frequencies
    to 1e-13 relative, mass-normalized shapes to 1e-10 of their largest entry."""
    model = _plate()
    f1, V1 = model.with_parameters(E=model.parameters["E"]).modes(12)
    monkeypatch.setattr(eigen, "ARPACK_TOL", 0.0)
    f0, V0 = model.with_parameters(E=model.parameters["E"]).modes(12)
    assert np.max(np.abs(f1[f0 > 0] - f0[f0 > 0]) / f0[f0 > 0]) <= 1e-13
    assert np.abs(V1 - V0).max() <= 1e-10 * np.abs(V0).max()
