"""linalg.eigen: the block solver along an updating path gives the eigenpairs a direct solver gives."""
import pickle

import numpy as np
import pytest
import scipy.linalg as sla
import skfem

import skfem_update as su
from skfem_update.linalg import eigen


def _plate(nx=24, ny=10, seed=0):
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, nx + 1), np.linspace(0, 1, ny + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms(nu=0.3)
    rng = np.random.default_rng(seed)
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m,
                                         fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all(),
                                         parameters={"E": 1.0 + 0.3 * rng.random(mesh.t.shape[1]), "rho": 1.0})


def _dense(model, k):
    lam, V = sla.eigh(model.K().toarray(), model.M().toarray(), subset_by_index=(0, k - 1))
    return np.sqrt(lam) / (2 * np.pi), V


def _agree(model, f, V, k):
    fd, Vd = _dense(model, k)
    np.testing.assert_allclose(f, fd, rtol=1e-9)
    mac = np.abs(np.einsum("ij,ij->j", Vd, model.M() @ V))
    np.testing.assert_allclose(mac, 1.0, atol=1e-8)


@pytest.fixture
def block_everywhere(monkeypatch):
    monkeypatch.setattr(eigen, "BLOCK_MIN_DOFS", 0)


def test_path_of_models_matches_dense_solver(block_everywhere, monkeypatch):
    """A family of models (cold ARPACK, then warm block solutions, an element's E halved, a region
    softened to 30 %: modes change order) gives the dense solver's lowest eigenpairs every time
    (the time budgets off: at this size they would hand most solutions to ARPACK)."""
    monkeypatch.setattr(eigen, "_hopeless", lambda *a: False)
    m = _plate()
    k = 8
    f, V = m.modes(k, dense_limit=0)
    _agree(m, f, V, k)
    E = m.parameters["E"].copy()
    cx = m.points[m.cells[:, :3]].mean(axis=1)[:, 0]
    changes = [lambda E: E * 1.02, lambda E: np.where(np.arange(E.size) == 7, 0.5 * E, E),
               lambda E: np.where(cx > 1.0, 0.3 * E, E)]
    for change in changes:
        E = change(E)
        m2 = m.with_parameters(E=E)
        f, V = m2.modes(k, dense_limit=0)
        _agree(m2, f, V, k)
    st = m.eigen_state()
    block = st.counts.get("block_exact", 0) + st.counts.get("block_reused", 0)
    assert block >= 2 and block + st.counts["arpack"] == 4         # the large change may fall back to ARPACK


def test_kept_factorization_preconditions_a_nearby_model(block_everywhere, monkeypatch):
    """With a generous budget, a nearby model is solved with the other point's factorization only."""
    m = _plate()
    m.modes(6, dense_limit=0)
    st = m.eigen_state()
    monkeypatch.setattr(eigen.EigenState, "budget", lambda self: 1e9)
    nf = st.counts["factorizations"] + st.counts.get("refactorizations", 0)
    m2 = m.with_parameters(E=m.parameters["E"] * (1 + 0.01 * np.random.default_rng(1).standard_normal(m.nelements)))
    f, V = m2.modes(6, dense_limit=0)
    _agree(m2, f, V, 6)
    assert st.counts.get("block_reused") == 1
    assert st.counts["factorizations"] + st.counts.get("refactorizations", 0) == nf


def test_falls_back_to_arpack_when_the_block_iteration_does_not_converge(block_everywhere, monkeypatch):
    m = _plate()
    m.modes(6, dense_limit=0)
    monkeypatch.setattr(eigen, "EXACT_ITERATIONS", 0)
    monkeypatch.setattr(eigen, "REUSE_ITERATIONS", 0)
    m2 = m.with_parameters(E=m.parameters["E"] * np.linspace(0.5, 1.5, m.nelements))
    f, V = m2.modes(6, dense_limit=0)
    _agree(m2, f, V, 6)
    assert m.eigen_state().counts["arpack"] == 2


def test_block_davidson_reports_partial_result():
    m = _plate(12, 6)
    K, M = m.K(), m.M()
    start = np.random.default_rng(0).standard_normal((K.shape[0], 7))
    with pytest.raises(eigen.EigenNotConverged) as e:
        eigen.block_davidson(K, M, 5, start, lambda R: R, -1e-3, max_iter=1)
    lam, Y = e.value.partial
    assert lam.shape == (5,) and Y.shape == (K.shape[0], 5)


def test_state_pickles_without_its_factorization(block_everywhere):
    m = _plate(12, 6)
    m.modes(4, dense_limit=0)
    st = m.eigen_state()
    assert st.factor is not None
    st2 = pickle.loads(pickle.dumps(st))
    assert st2.factor is None and st2.modes is None and st2.n == st.n
    st.release()
    assert st.factor is None


def test_small_models_keep_arpack_per_solution():
    """Below BLOCK_MIN_DOFS no state is used (ARPACK on a factorization freed after each solution)."""
    m = _plate(12, 6)
    m.modes(4, dense_limit=0)
    assert "eigen" not in m._cache
