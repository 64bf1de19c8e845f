"""The lowest modes of a 2D family keep PARDISO's analysis of K - shift M between solutions: the
numeric factor is renewed per solution and freed after it, the eigenpairs are those of a fresh
factorization, and nothing is lent to the Jacobians."""
import numpy as np
import pytest
import skfem

import skfem_update as su
from skfem_update.linalg import eigen
from skfem_update.linalg.factor import Factorization, have_pardiso
from skfem_update.linalg.pattern import combine
from skfem_update.model.forms import plane_stress_forms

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
    """Three models of one plate family: one factorization, then refactorizations; no factor is
    kept (nothing to lend); the frequencies equal those of the route that keeps nothing."""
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
    assert st.factor_for(family[-1].K(), family[-1].M()) is None and st.modes is None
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
