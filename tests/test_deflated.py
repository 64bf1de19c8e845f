"""Nelson adjoints from one factorization (deflated multi-shift CG) against the per-mode direct
factorizations: same derivatives to the Krylov tolerance, fallback when the deflation assumption
fails, and the route choice."""
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import skfem

import skfem_update as su
from skfem_update.correlation import DEGENERATE_RTOL, clusters
from skfem_update.linalg import deflated
from skfem_update.linalg.sensitivity import ModalLinearization
from skfem_update.model.forms import solid_forms
from skfem_update.updating import ParameterSpace


def _plate(nx=40, ny=12):
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 3, nx + 1), np.linspace(0, 1, ny + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms()
    E = 1.0 + 0.3 * np.random.default_rng(0).random(mesh.nelements)
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": E, "rho": 1.0},
                                         fixed_dofs=basis.get_dofs(lambda x: x[0] == 0).all())


def _tet_block(nx=8, ny=2, nz=2, ly=0.5, lz=0.5):
    mesh = skfem.MeshTet.init_tensor(np.linspace(0, 2, nx + 1), np.linspace(0, ly, ny + 1), np.linspace(0, lz, nz + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTetP1()))
    k, m = solid_forms(nu=0.3)
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                         fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())


def _both(model, k, r, rows, mass=True):
    f, V = model.modes(k)
    lam = (2 * np.pi * f) ** 2
    ps = ParameterSpace(model, ["E", "rho"])
    out = {}
    for route in ("direct", "deflated"):
        lin = ModalLinearization(model.K(), model.M(), lam, V, rows, modes=np.arange(r), adjoint_route=route)
        out[route] = (lin, *lin.parameter_derivatives(model, ps, mass=mass))
    return lam, out


def _rows(model, n, seed=0):
    free = np.random.default_rng(seed).choice(model.ndofs, n, replace=False)
    return np.concatenate([free, [-1]])                 # and one sensor on a fixed DOF


@pytest.mark.parametrize("build", [_plate, _tet_block], ids=["plate", "tet block"])
def test_deflated_adjoints_match_direct(build):
    model = build()
    rows = _rows(model, 12)
    _, out = _both(model, 10, 6, rows)
    lin_d, dl_d, dp_d = out["direct"]
    lin_k, dl_k, dp_k = out["deflated"]
    assert lin_k.route == "deflated" and lin_k.n_krylov_fallbacks == 0 and lin_k.n_factorizations == 1
    assert lin_d.n_factorizations == 6 and 0 < lin_k.n_krylov_iterations <= deflated.MAXITER
    assert lin_k.krylov_backward_error <= deflated.BACKWARD_TOL
    np.testing.assert_array_equal(dl_k, dl_d)                       # Fox: no solve on either route
    assert np.abs(dp_k - dp_d).max() <= 1e-8 * np.abs(dp_d).max()
    for a in range(6):
        W_d, W_k = lin_d.adjoint(a), lin_k.adjoint(a)
        assert np.abs(W_k - W_d).max() <= 1e-8 * np.abs(W_d).max()
        assert np.all(W_k[:, -1] == 0)                              # the fixed-DOF sensor


def _free_plate(nx=24, ny=8):
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 3, nx + 1), np.linspace(0, 1, ny + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP1()))
    k, m = su.plane_stress_forms()
    return su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0})


def _adjoints(K, M, lam, V, rows, r):
    out = {}
    for route in ("direct", "deflated"):
        lin = ModalLinearization(K, M, lam, V, rows, modes=np.arange(r), adjoint_route=route)
        lin.adjoints()
        out[route] = lin
    return out


def test_repeated_modes():
    """Repeated eigenvalues: the three rigid modes of a free plate (one cluster at 0) and two
    identical disconnected plates (every eigenvalue twice, to round-off): each mode's adjoint,
    projected off its cluster, as the direct route's."""
    model = _free_plate()
    f, V = model.modes(10)
    lam = (2 * np.pi * f) ** 2
    assert any(len(c) == 3 for c in clusters(lam, DEGENERATE_RTOL))
    rows = _rows(model, 10)[:-1]
    out = _adjoints(model.K(), model.M(), lam, V, rows, 6)
    assert out["deflated"].n_krylov_fallbacks == 0
    for a in range(6):
        W_d, W_k = out["direct"].adjoint(a), out["deflated"].adjoint(a)
        assert np.abs(W_k - W_d).max() <= 1e-8 * np.abs(W_d).max()

    clamped = _plate(24, 8)
    K1, M1 = clamped.K(), clamped.M()
    K, M = sp.block_diag([K1, K1], format="csc"), sp.block_diag([M1, M1], format="csc")
    lam, V = spla.eigsh(K, k=10, M=M, sigma=-1e-3, which="LM")
    assert sum(len(c) == 2 for c in clusters(lam, DEGENERATE_RTOL)) >= 4
    n1 = K1.shape[0]
    rows = np.concatenate([_rows(clamped, 6)[:-1], n1 + _rows(clamped, 6, seed=1)[:-1]])
    out = _adjoints(K, M, lam, V, rows, 8)
    assert out["deflated"].n_krylov_fallbacks == 0
    for a in range(8):
        W_d, W_k = out["direct"].adjoint(a), out["deflated"].adjoint(a)
        assert np.abs(W_k - W_d).max() <= 1e-8 * np.abs(W_d).max()


def test_missing_lower_mode_falls_back_or_agrees():
    """Without the lowest mode in Phi the deflated operator is indefinite: the modes the iteration
    does not solve to the backward-error tolerance go to the direct factorization; every adjoint
    equals the direct one."""
    model = _plate(30, 8)
    f, V = model.modes(9)
    lam = (2 * np.pi * f) ** 2
    rows = _rows(model, 10)
    kw = dict(modes=np.arange(4))
    lin_d = ModalLinearization(model.K(), model.M(), lam[1:], V[:, 1:], rows, adjoint_route="direct", **kw)
    lin_k = ModalLinearization(model.K(), model.M(), lam[1:], V[:, 1:], rows, adjoint_route="deflated", **kw)
    lin_d.adjoints()
    lin_k.adjoints()
    assert lin_k.n_factorizations == 1 + lin_k.n_krylov_fallbacks
    for a in range(4):
        W_d, W_k = lin_d.adjoint(a), lin_k.adjoint(a)
        assert np.abs(W_k - W_d).max() <= 1e-8 * np.abs(W_d).max()


def test_route_choice():
    model = _plate(20, 6)                                           # below MIN_DOFS: direct
    f, V = model.modes(8)
    lin = ModalLinearization(model.K(), model.M(), (2 * np.pi * f) ** 2, V, _rows(model, 8), modes=np.arange(4))
    lin.adjoints()
    assert lin.route == "direct" and lin.n_factorizations == 4 and lin.n_krylov_iterations == 0
    with pytest.raises(ValueError, match="adjoint_route"):
        ModalLinearization(model.K(), model.M(), (2 * np.pi * f) ** 2, V, adjoint_route="krylov")
    lam = np.array([1.0, 2.0, 4.0, 5.0])
    assert deflated.estimated_iterations(lam, [0, 3], -0.1) == np.inf      # the top mode: gap unknown
    assert 0 < deflated.estimated_iterations(lam, [0, 1], -0.1) < deflated.estimated_iterations(lam, [0, 2], -0.1)
    # the cost model on PARDISO's analysis of a 1e5-DOF plate and a 5e4-DOF tet block (38 rows,
    # 6 modes, 14 iterations): the plate's factorization is about one block solve, the block's ten
    assert not deflated.pays(100_016, 38, 6, 8_212_443, 1955.0, 14)
    assert deflated.pays(49_932, 38, 6, 23_952_972, 21901.0, 14)
