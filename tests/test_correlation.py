"""MAC, COMAC, frequency errors, mode pairing and weights."""
import json
import os
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import skfem_update as su
from skfem_update import ModalData
from skfem_update.correlation import (Pairing, auto_mac, comac, frequency_errors, mac, pair_modes,
                                      subspace_mac)
from skfem_update.weights import mode_weights

SMU = "/work/shared/data/smu"
BRIDGE = os.path.join(SMU, "SteelPedestrianBridgeExp.mat")
BRIDGE_MODES = os.path.join(SMU, "ExpModeInfo_FEM.mat")


def truss(fixed=(0, (4, "uy")), E=1e3):
    nodes = [[0, 0], [1, 0], [2, 0], [3, 0], [4, 0], [1, 1], [2, 1], [3, 1]]
    mem = [[0, 1], [1, 2], [2, 3], [3, 4], [5, 6], [6, 7], [0, 5], [1, 5], [1, 6], [2, 6], [3, 6], [3, 7],
           [4, 7], [2, 5], [2, 7]]
    return su.truss2d(nodes, mem, E=E, A=1.0, rho=1.0, fixed=list(fixed) if fixed else None)


SENSORS = [(1, "uy"), (2, "uy"), (3, "uy"), (5, "ux"), (6, "ux"), (6, "uy"), (7, "uy"), (4, "ux"), (2, "ux")]


# ---------------------------------------------------------------------------------------- MAC
def test_mac_invariances_and_values():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((10, 4))
    B = A * np.array([2.0, -1.0, 0.1, -30.0])
    np.testing.assert_allclose(np.diag(mac(A, B)), 1.0, atol=1e-14)
    np.testing.assert_allclose(mac(A, B), mac(A, A), atol=1e-14)
    C = A * np.exp(1j * np.array([0.3, 1.0, -2.0, 3.0]))                 # complex phase
    np.testing.assert_allclose(np.diag(mac(A, C)), 1.0, atol=1e-14)
    np.testing.assert_allclose(mac(np.eye(3), np.eye(3)), np.eye(3))
    a, b = rng.standard_normal(7), rng.standard_normal(7)
    assert mac(a, b)[0, 0] == pytest.approx((a @ b) ** 2 / ((a @ a) * (b @ b)))
    assert mac(A, B[:, :2]).shape == (4, 2)
    np.testing.assert_allclose(auto_mac(A), auto_mac(A).T)


@settings(max_examples=50, deadline=None)
@given(arrays(np.float64, (6, 3), elements=st.floats(-1e3, 1e3, allow_nan=False)),
       arrays(np.float64, (6, 2), elements=st.floats(-1e3, 1e3, allow_nan=False)))
def test_mac_bounded_and_symmetric(A, B):
    if np.any(np.all(A == 0, axis=0)) or np.any(np.all(B == 0, axis=0)):
        with pytest.raises(ValueError, match="zero columns"):
            mac(A, B)
        return
    M = mac(A, B)
    assert np.all((M >= 0) & (M <= 1))
    np.testing.assert_allclose(M, mac(B, A).T, atol=1e-12)


def test_mac_errors():
    with pytest.raises(ValueError, match="same number of rows"):
        mac(np.ones((3, 1)), np.ones((4, 1)))
    with pytest.raises(ValueError, match="zero columns \\[1\\]"):
        mac(np.ones((3, 1)), np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="NaN"):
        mac(np.array([1.0, np.nan]), np.ones(2))


def test_comac():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((8, 4))
    np.testing.assert_allclose(comac(A, -3.0 * A), 1.0, atol=1e-14)
    B = A.copy()
    B[5, [0, 2]] *= -1                       # DOF 5 wrong in two of four modes
    c = comac(A, B)
    assert int(np.argmin(c)) == 5 and c[5] < 0.7 and np.all(np.delete(c, 5) > 0.8)
    Z = A.copy()
    Z[2] = 0.0
    c = comac(Z, Z)
    assert np.isnan(c[2]) and np.all(np.isfinite(np.delete(c, 2)))
    with pytest.raises(ValueError, match="same shape"):
        comac(A, A[:, :3])


def test_subspace_mac_equals_mac_for_one_vector():
    rng = np.random.default_rng(2)
    V, v = rng.standard_normal((6, 1)), rng.standard_normal((6, 2))
    np.testing.assert_allclose(subspace_mac(V, v), mac(V, v)[0])
    W = rng.standard_normal((6, 2))
    np.testing.assert_allclose(subspace_mac(W, W @ rng.standard_normal((2, 3))), 1.0)


# ----------------------------------------------------------------------------- frequency errors
def test_frequency_errors_rigid_modes_no_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rel, ab = frequency_errors([0.0, 1e-7, 0.2, 11.0], [0.0, 0.0, 0.0, 10.0], absolute=True)
    np.testing.assert_allclose(rel[[0, 1, 3]], [0.0, 0.0, 0.1])
    assert np.isnan(rel[2])
    np.testing.assert_allclose(ab, [0.0, 1e-7, 0.2, 1.0])
    with pytest.raises(ValueError, match="paired"):
        frequency_errors([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match=">= 0"):
        frequency_errors([-1.0], [1.0])


# -------------------------------------------------------------------------------------- pairing
@pytest.fixture(scope="module")
def modes_truss():
    m = truss()
    f, V = m.modes(6)
    d = ModalData.from_model(m, modes=range(6), dofs=SENSORS)
    return m, f, V, d


def test_pair_identity_and_table(modes_truss):
    m, f, V, d = modes_truss
    rows = d.resolve(m)
    p = pair_modes(f, V[rows], d.frequencies_hz, d.shapes)
    assert isinstance(p, Pairing)
    assert p.pairs == [(k, k) for k in range(6)]
    np.testing.assert_allclose(p.mac, 1.0, atol=1e-12)
    np.testing.assert_allclose(p.freq_error, 0.0, atol=1e-12)
    assert p.swapped == [] and p.unpaired_measured == [] and p.unpaired_analytical == []
    t = p.table()
    json.dumps(t)
    assert [r["analytical"] for r in t] == list(range(6)) and all(r["status"] == "paired" for r in t)
    assert p.raise_unpaired() is p


def test_pair_swapped_modes(modes_truss):
    m, f, V, d = modes_truss
    rows = d.resolve(m)
    # a "test" in which modes 1 and 2 come in the opposite order (shapes and frequencies)
    perm = [0, 2, 1, 3, 4, 5]
    fm = f[perm] * np.array([1.0, 0.9, 1.1, 1.0, 1.0, 1.0])
    rng = np.random.default_rng(5)
    Vm = V[rows][:, perm] * np.array([1.0, -2.0, 0.3, 1.0, -1.0, 4.0])
    Vm = Vm + 0.02 * rng.standard_normal(Vm.shape) * np.abs(Vm).max(axis=0)
    p = pair_modes(f, V[rows], fm, Vm)
    assert p.pairs == [(0, 0), (1, 2), (2, 1), (3, 3), (4, 4), (5, 5)]
    assert p.swapped == [(1, 2), (2, 1)]
    assert np.all(p.mac > 0.95)
    np.testing.assert_allclose(p.freq_error, (f[[0, 2, 1, 3, 4, 5]] - fm) / fm)
    assert [r["swapped"] for r in p.table()] == [False, True, True, False, False, False]


def test_pair_missing_mode_reported_and_raised(modes_truss):
    m, f, V, d = modes_truss
    rows = d.resolve(m)
    keep = [0, 1, 3, 4, 5]                   # analytical set lacks mode 2
    p = pair_modes(f[keep], V[rows][:, keep], d.frequencies_hz, d.shapes)
    assert p.unpaired_measured == [2]
    assert 2 not in p.measured
    assert p.pairs == [(0, 0), (1, 1), (3, 2), (4, 3), (5, 4)]
    row = p.table()[2]
    assert row["status"] == "unpaired" and row["analytical"] is None and row["mac"] < 0.5
    f2 = f"{d.frequencies_hz[2]:.4g}"
    with pytest.raises(ValueError, match=f"measured mode 2 at {f2} Hz"):
        p.raise_unpaired()
    with pytest.raises(ValueError, match=f"{f2} Hz"):
        pair_modes(f[keep], V[rows][:, keep], d.frequencies_hz, d.shapes, require_all=True)
    # an extra analytical mode without a partner
    p = pair_modes(f, V[rows], d.frequencies_hz[:4], d.shapes[:, :4])
    assert p.unpaired_analytical == [4, 5] and p.unpaired_measured == []


def test_pair_rejects_below_mac_min_and_frequency_gate(modes_truss):
    m, f, V, d = modes_truss
    rows = d.resolve(m)
    Va = V[rows]
    # measured mode 3 degraded: half of it replaced by a vector orthogonal to all analytical shapes
    Q, _ = np.linalg.qr(np.column_stack([Va, np.random.default_rng(9).standard_normal(len(rows))]))
    Vm = d.shapes.copy()
    v = Va[:, 3] / np.linalg.norm(Va[:, 3])
    Vm[:, 3] = v + 1.1 * Q[:, -1]
    c = mac(Vm[:, 3], Va[:, 3])[0, 0]
    assert 0.4 < c < 0.6 and mac(Vm[:, 3], np.delete(Va, 3, axis=1)).max() < 0.1
    p = pair_modes(f, Va, d.frequencies_hz, Vm, mac_min=0.3)
    assert (3, 3) in p.pairs
    p = pair_modes(f, Va, d.frequencies_hz, Vm, mac_min=0.7)
    assert p.unpaired_measured == [3] and p.unpaired_analytical == [3]
    assert p.table()[3]["mac"] == pytest.approx(c)
    with pytest.raises(ValueError, match="MAC >= 0.7 for: measured mode 3"):
        p.raise_unpaired()
    # frequency gate
    fm = d.frequencies_hz.copy()
    fm[[1, 4]] *= 1.5
    p = pair_modes(f, Va, fm, d.shapes, max_freq_error=0.2)
    assert p.unpaired_measured == [1, 4] and len(p.pairs) == 4
    with pytest.raises(ValueError, match="measured DOF"):
        pair_modes(f, V, d.frequencies_hz, d.shapes)
    with pytest.raises(ValueError, match="mac_min"):
        pair_modes(f, Va, d.frequencies_hz, d.shapes, mac_min=1.5)


def cantilever3d():
    nodes = [[0, 0, 0], [0, 0, 1], [0, 0, 2], [0, 0, 3], [0, 0, 4]]
    mem = [[0, 1], [1, 2], [2, 3], [3, 4]]
    return su.frame3d(nodes, mem, E=1.0, A=0.1, Iy=1e-3, Iz=1e-3, nu=0.3, rho=1.0, fixed=[0])


def test_pair_repeated_frequencies_by_subspace():
    m = cantilever3d()                       # Iy = Iz: bending pairs have repeated frequencies
    f, V = m.modes(6)
    # bending pairs (0, 1) and (3, 4); mode 2 is torsion, mode 5 axial (invisible to ux/uy sensors)
    assert abs(f[1] - f[0]) < 1e-9 * f[0] and abs(f[4] - f[3]) < 1e-9 * f[3] and f[2] > 1.1 * f[1]
    sensors = [(n, c) for n in (2, 3, 4) for c in ("ux", "uy")]
    rows = [m.dof(*s) for s in sensors]
    Va = V[rows]
    # the "measured" pairs are the analytical pairs rotated by 40 degrees in their planes, with noise
    th = np.deg2rad(40.0)
    Rm = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    rng = np.random.default_rng(7)
    Vm = np.column_stack([Va[:, :2] @ Rm, Va[:, 3:5] @ Rm])
    Vm = Vm + 1e-3 * rng.standard_normal(Vm.shape) * np.abs(Vm).max()
    fm = np.array([f[0] * 0.99, f[0] * 1.01, f[3] * 0.98, f[3] * 1.02])
    plain = mac(Vm, Va[:, [0, 1, 3, 4]])
    assert plain[0, 0] < 0.9 and plain[0, 1] > 0.1          # single-vector MAC is ambiguous
    p = pair_modes(f, Va, fm, Vm)
    assert p.pairs == [(0, 0), (1, 1), (2, 3), (3, 4)]
    assert np.all(p.mac > 0.999)
    assert p.groups == [(0, 1), (0, 1), (3, 4), (3, 4)]
    assert all(r["subspace"] for r in p.table() if r["status"] == "paired")
    assert p.unpaired_analytical == [2, 5]
    # the closest analytical vectors in the subspace reproduce the measured shapes
    W = p.analytical_shapes(Va)
    assert np.all(np.diag(mac(W, Vm)) > 0.999)
    # full-DOF shapes from the same coefficients stay mass-normalized
    Wf = p.analytical_shapes(V)
    np.testing.assert_allclose(np.einsum("ij,ij->j", Wf, m.M() @ Wf), 1.0, rtol=1e-10)
    # with repeated_tol=0 the clusters are split and the plain MAC is used
    q = pair_modes(f, Va, fm, Vm, repeated_tol=0.0, mac_min=0.0)
    assert q.groups[0] == (q.pairs[0][1],)
    assert q.mac[0] == pytest.approx(mac(Vm[:, 0], Va[:, q.pairs[0][1]])[0, 0])


def test_pair_rigid_body_subspace():
    m = truss(fixed=None)                    # free-free: 3 rigid-body modes
    f, V = m.modes(6)
    assert np.all(f[:3] == 0) and np.all(f[3:] > 0)
    rows = [m.dof(*s) for s in SENSORS]
    Va = V[rows]
    # measured rigid modes: pure x translation and pure y translation (a different rigid basis)
    tx = np.array([1.0 if c == "ux" else 0.0 for _, c in SENSORS])
    ty = np.array([1.0 if c == "uy" else 0.0 for _, c in SENSORS])
    fm = np.array([0.0, 0.0, f[3] * 1.05, f[4] * 0.97])
    Vm = np.column_stack([tx, ty, Va[:, 3], Va[:, 4]])
    assert mac(Vm[:, :1], Va[:, :3]).max() < 0.99          # no single analytical rigid mode matches
    p = pair_modes(f, Va, fm, Vm)
    assert [j for j, _ in p.pairs] == [0, 1, 2, 3]
    assert {i for j, i in p.pairs if j < 2} <= {0, 1, 2}
    assert [i for j, i in p.pairs if j >= 2] == [3, 4]
    np.testing.assert_allclose(p.mac[:2], 1.0, atol=1e-12)
    np.testing.assert_allclose(p.freq_error[:2], 0.0)
    np.testing.assert_allclose(p.freq_error[2:], [1 / 1.05 - 1, 1 / 0.97 - 1])
    assert p.unpaired_analytical == [next(iter({0, 1, 2} - {i for _, i in p.pairs}))] + [5]
    # the subspace member closest to the measured translation is the translation itself
    W = p.analytical_shapes(Va)
    np.testing.assert_allclose(mac(W[:, :2], Vm[:, :2]).diagonal(), 1.0, atol=1e-12)
    # a measured rigid mode never pairs with an elastic analytical mode: grounded model
    g = truss()
    fg, Vg = g.modes(4)
    q = pair_modes(fg, Vg[[g.dof(*s) for s in SENSORS]], fm, Vm, mac_min=0.0)
    assert 0 in q.unpaired_measured and 1 in q.unpaired_measured


@pytest.mark.skipif(not os.path.exists(BRIDGE_MODES), reason="SMU data not found at ../shared/data/smu")
def test_pair_real_bridge_swapped_first_two_modes():
    import scipy.io as sio
    import scipy.sparse as sp
    from skfem_update.data.io import read_mat

    raw = sio.loadmat(BRIDGE)
    names = ["K_Frame", "K_Truss"] + [f"K_Conc{i}" for i in range(1, 12)] + ["K_y1", "K_z1", "K_y2", "K_z2"]
    parts = [sp.csr_matrix(np.asarray(raw[n], dtype=float)) for n in names]
    model = su.ParametricModel.from_matrices(parts, mass=sp.csr_matrix(np.asarray(raw["M0"], dtype=float)),
                                             names=names)
    f, V = model.modes(8)
    np.testing.assert_allclose(f[:2], [4.66, 4.87], atol=0.01)
    data = read_mat(BRIDGE_MODES, dofs_file=BRIDGE)
    p = pair_modes(f, V[data.resolve(model)], data.frequencies_hz, data.shapes)
    assert p.pairs[:2] == [(0, 1), (1, 0)]
    assert p.swapped == [(0, 1), (1, 0)]
    assert [i for _, i in p.pairs[2:]] == [2, 3, 4]
    assert np.all(p.mac > 0.9)
    np.testing.assert_allclose(p.freq_error[:2], [(f[1] - 4.0628) / 4.0628, (f[0] - 4.5501) / 4.5501], atol=1e-4)


# -------------------------------------------------------------------------------------- weights
def test_mode_weights_inverse_relative_variance():
    S = np.array([[1.0, 2.0, 0.5], [0.5, -1.0, 1.0], [0.2, 0.4, -0.2]])
    sd = np.array([[0.01, 0.02, 0.01], [0.01, 0.04, 0.02], [0.0, 0.02, 0.01]])
    d = ModalData(frequencies_hz=[0.0, 10.0, 20.0], shapes=S, dofs=[0, 1, 2], frequency_std=[0.0, 0.1, 0.4],
                  shape_std=sd)
    w = mode_weights(d)
    assert w.from_frequency_std and w.from_shape_std
    # elastic modes: relative std 1 % and 2 % -> weights 4 : 1, mean 1; the rigid mode gets 1
    np.testing.assert_allclose(w.frequency, [1.0, 1.6, 0.4])
    # shape entries: inverse relative variance (std / max |phi| of the mode), mean 1; the zero std is floored
    rel = sd / np.abs(S).max(axis=0)
    floor = 0.1 * np.median(rel[rel > 0])
    inv = 1.0 / np.maximum(rel, floor) ** 2
    np.testing.assert_allclose(w.shape, inv / inv.mean())
    assert np.isclose(w.shape.mean(), 1.0) and np.isclose(w.mode.mean(), 1.0)
    assert np.all(np.isfinite(w.shape))
    w0 = mode_weights(ModalData(frequencies_hz=[1.0, 2.0], shapes=np.eye(2) + 0.1, dofs=[0, 1]))
    assert not w0.from_frequency_std and np.all(w0.frequency == 1) and np.all(w0.shape == 1)


@pytest.mark.skipif(not os.path.exists(BRIDGE_MODES), reason="SMU data not found at ../shared/data/smu")
def test_mode_weights_bridge_data():
    from skfem_update.data.io import read_mat
    d = read_mat(BRIDGE_MODES, dofs_file=BRIDGE)
    w = mode_weights(d)
    assert np.all(np.isfinite(w.shape)) and np.all(w.shape > 0)
    # mode 5 (11.5 Hz) has the largest relative eigenvalue scatter: the smallest frequency weight
    assert int(np.argmin(w.frequency)) == 4
    assert np.isclose(w.frequency.mean(), 1.0)
