"""PARDISO's factor lives outside Python: a factorization dropped without ``free()`` must still release it.

Before the finalizer, every :class:`~skfem_update.linalg.factor.Factorization` collected without an
explicit ``free()`` kept its PARDISO memory until the process ended; discovery's base points and
the Jacobians' factorizations are dropped that way, and a process running several discoveries of a
55,890-DOF block grew from 4.8 to 9.3 GB.
"""
import gc

import numpy as np
import pytest
import scipy.sparse as sp

from skfem_update.linalg import factor

pytest.importorskip("pypardiso")


def _laplacian(m: int = 30) -> sp.csr_matrix:
    T = sp.diags([np.full(m - 1, -1.0), np.full(m, 2.0), np.full(m - 1, -1.0)], [-1, 0, 1])
    return (sp.kron(T, sp.eye(m)) + sp.kron(sp.eye(m), T) + 1e-3 * sp.eye(m * m)).tocsr()


def test_a_dropped_factorization_releases_its_pardiso_memory(monkeypatch):
    freed = []
    real = factor._free_pardiso
    monkeypatch.setattr(factor, "_free_pardiso", lambda s: (freed.append(id(s)), real(s)))
    A = _laplacian()
    F = factor.Factorization(A, "pardiso", spd=True)
    x = F.solve(np.ones(A.shape[0]))
    assert np.allclose(A @ x, 1.0)
    handle = id(F._solver)
    del F
    gc.collect()
    assert freed == [handle]


def test_free_releases_once_and_the_collection_does_not_free_again(monkeypatch):
    freed = []
    real = factor._free_pardiso
    monkeypatch.setattr(factor, "_free_pardiso", lambda s: (freed.append(id(s)), real(s)))
    F = factor.Factorization(_laplacian(), "pardiso", spd=True)
    F.free()
    F.free()
    del F
    gc.collect()
    assert len(freed) == 1


def test_a_refactorization_from_scratch_frees_the_previous_handle(monkeypatch):
    freed = []
    real = factor._free_pardiso
    monkeypatch.setattr(factor, "_free_pardiso", lambda s: (freed.append(id(s)), real(s)))
    A = _laplacian(20)
    F = factor.Factorization(A, "pardiso", spd=True)
    first = id(F._solver)
    B = (A + sp.random(A.shape[0], A.shape[0], 1e-3, random_state=1) * 1e-3)
    B = ((B + B.T) / 2 + sp.eye(A.shape[0])).tocsr()        # another pattern: factored from scratch
    assert F.refactor(B) is False
    assert freed == [first]
    x = F.solve(np.ones(A.shape[0]))
    assert np.allclose(B @ x, 1.0)
    F.free()
    assert len(freed) == 2
