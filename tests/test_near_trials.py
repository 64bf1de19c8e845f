"""``linalg.eigen.near_trials``: inside it, a trial near the last solution of a kept-factorization family
is solved by the block iteration preconditioned by the kept factorization (no refactorization), with
the eigenpairs ARPACK gives on a factorization of its own; outside it the default route renews the
factorization. The plates' analysis-only route is not touched."""
import dataclasses

import numpy as np
import pytest
import skfem

import skfem_update as su
from skfem_update.linalg import eigen
from skfem_update.linalg.factor import have_pardiso
from skfem_update.model.forms import solid_forms


def _tet_block(nx=20, ny=5, nz=5):
    mesh = skfem.MeshTet.init_tensor(np.linspace(0, 4, nx + 1), np.linspace(0, 1, ny + 1), np.linspace(0, 0.6, nz + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTetP1()))
    k, m = solid_forms(nu=0.3)
    E = 1.0 + 0.2 * np.random.default_rng(3).random(mesh.nelements)
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": E, "rho": 1.0},
                                         fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())


@pytest.mark.skipif(not have_pardiso(), reason="the kept factorization is PARDISO's")
def test_a_near_trial_is_solved_from_the_kept_factorization(monkeypatch):
    monkeypatch.setattr(eigen, "REUSE_MIN_DOFS", 0)
    monkeypatch.setattr(eigen, "reuse_pays", lambda *a: True)
    # at 2e3 DOF a renewal costs milliseconds and the seconds rule would renew: the rule is not tested here
    monkeypatch.setattr(eigen.EigenState, "budget", lambda self: 1e9)
    model = _tet_block()
    E0 = model.parameters["E"]
    step = np.exp(0.2 * np.random.default_rng(2).uniform(-1, 1, model.nelements) * (np.arange(model.nelements) < 150))
    base = model.with_parameters(E=E0 * 0.9)
    base.modes(10)
    st = base.eigen_state(create=False)
    assert st is not None and st.counts.get("arpack") == 1
    before = dict(st.counts)
    trial = base.with_parameters(E=E0 * 0.9 * step)
    with eigen.near_trials():
        assert eigen.block_first()
        f, V = trial.modes(10)
    assert not eigen.block_first()
    got = {k: st.counts.get(k, 0) - before.get(k, 0) for k in st.counts}
    assert got.get("block_reused") == 1 and got.get("refactorizations", 0) == 0 and got.get("arpack", 0) == 0
    # the same model solved on its own (a separate family, ARPACK on a factorization of its own)
    f_ref, V_ref = dataclasses.replace(trial).modes(10)
    np.testing.assert_allclose(f, f_ref, rtol=1e-9)
    M = trial.M()
    mac = np.abs(np.sum(V * (M @ V_ref), axis=0))
    assert np.all(mac > 1 - 1e-8)
    # outside the context the default route renews the factorization
    other = base.with_parameters(E=E0 * 0.9 / step)
    before = dict(st.counts)
    other.modes(10)
    assert st.counts.get("refactorizations", 0) + st.counts.get("factorizations", 0) > \
        before.get("refactorizations", 0) + before.get("factorizations", 0)
    st.release()
