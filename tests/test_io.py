"""Readers/writers of modal test data: UFF (pyuff), MATLAB .mat, CSV."""
import json
import os
import re
import warnings

import numpy as np
import pytest
import scipy.io as sio

import skfem_update as su
from skfem_update import ModalData
from skfem_update.correlation import mac
from skfem_update.data.io import (
    DataFileError,
    complex_to_real,
    mode_complexity,
    read_csv,
    read_mat,
    read_uff,
    write_csv,
    write_uff,
    write_uff_shapes,
)

pyuff = pytest.importorskip("pyuff")

SMU = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data", "smu")
if not os.path.isdir(SMU):
    SMU = "/work/shared/data/smu"
BRIDGE_MODES = os.path.join(SMU, "ExpModeInfo_FEM.mat")
BRIDGE_MODEL = os.path.join(SMU, "SteelPedestrianBridgeExp.mat")
EDEF = os.path.join(SMU, "ExpModalInfo_18DOF.mat")

# E13.5 (dataset 55) keeps 6 significant digits: relative rounding <= 5e-6
UFF_RTOL = 1e-5


def truss():
    nodes = [[0, 0], [1, 0], [2, 0], [3, 0], [4, 0], [1, 1], [2, 1], [3, 1]]
    mem = [[0, 1], [1, 2], [2, 3], [3, 4], [5, 6], [6, 7], [0, 5], [1, 5], [1, 6], [2, 6], [3, 6], [3, 7],
           [4, 7], [2, 5], [2, 7]]
    return su.truss2d(nodes, mem, E=1e3, A=1.0, rho=1.0, fixed=[0, (4, "uy")])


def frame():
    nodes = [[0, 0, 0], [1, 0, 0], [1, 0.8, 0], [0, 0.8, 0], [0, 0, 1.2], [1, 0, 1.2], [1, 0.8, 1.2], [0, 0.8, 1.2]]
    mem = [[0, 4], [1, 5], [2, 6], [3, 7], [4, 5], [5, 6], [6, 7], [7, 4], [4, 6]]
    return su.frame3d(nodes, mem, E=1.0, A=0.1, Iy=1e-3, Iz=2e-3, nu=0.3, rho=1.0, fixed=[0, 1, 2, 3])


def normalized(S):
    S = np.asarray(S, dtype=float)
    big = np.argmax(np.abs(S), axis=0)
    return S / S[big, np.arange(S.shape[1])]


def write_raw_uff(path, coords, modes, node_dataset=15):
    """Write with pyuff directly. coords: {label: xyz}; modes: list of (freq, {label: components})."""
    sets = []
    if coords:
        lab = np.array(sorted(coords), dtype=int)
        xyz = np.array([coords[k] for k in lab], dtype=float)
        sets.append({"type": node_dataset, "node_nums": lab, "def_cs": np.ones(lab.size, int),
                     "disp_cs": np.ones(lab.size, int), "color": np.ones(lab.size, int),
                     "x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]})
    for k, (f, vals) in enumerate(modes):
        lab = np.array(sorted(vals), dtype=int)
        R = np.array([vals[n] for n in lab])
        cplx = np.iscomplexobj(R)
        ds = {"type": 55, "id1": f"mode {k + 1}", "model_type": 1, "data_ch": 2 if R.shape[1] == 3 else 3,
              "spec_data_type": 8, "load_case": 1, "mode_n": k + 1, "node_nums": lab}
        if cplx:
            w = 2 * np.pi * f
            ds.update(analysis_type=3, eig=complex(-0.01 * w, w * np.sqrt(1 - 1e-4)), modal_a=0j, modal_b=0j)
        else:
            ds.update(analysis_type=2, freq=f, modal_m=0.0, modal_damp_vis=0.0, modal_damp_his=0.0)
        for c in range(R.shape[1]):
            ds[f"r{c + 1}"] = R[:, c]
        sets.append(ds)
    pyuff.UFF(os.fspath(path)).write_sets(sets, mode="overwrite")


def uff_from_data(path, model, data, phases=None, imag=None, offset=1, scale=1.0, perturb=None, ncomp=3):
    """Write ModalData on a model as UFF (pyuff directly), node label = node + offset."""
    coords = {}
    P = np.zeros((model.nnodes, 3))
    P[:, :model.points.shape[1]] = model.points
    for n in range(model.nnodes):
        xyz = P[n] * scale
        if perturb is not None and n in perturb:
            xyz = xyz + perturb[n]
        coords[n + offset] = tuple(xyz)
    modes = []
    for k in range(data.n_modes):
        col = data.shapes[:, k].astype(complex if phases is not None else float)
        if phases is not None:
            col = col * np.exp(1j * phases[k])
            if imag is not None:
                col = col + 1j * imag[:, k]
        vals = {}
        for (node, name), v in zip(data.dofs, col):
            comp = vals.setdefault(node + offset, np.zeros(ncomp, dtype=col.dtype))
            comp[("ux", "uy", "uz", "rx", "ry", "rz").index(name)] = v
        modes.append((float(data.frequencies_hz[k]), vals))
    write_raw_uff(path, coords, modes)


@pytest.fixture(scope="module")
def truss_data():
    m = truss()
    dofs = [(1, "uy"), (2, "uy"), (3, "uy"), (5, "ux"), (6, "ux"), (6, "uy"), (7, "uy"), (4, "ux")]
    return m, ModalData.from_model(m, modes=[0, 1, 2, 3], dofs=dofs)


# ----------------------------------------------------------------------------- UFF reading
def test_uff_round_trip_truss_by_coordinates(tmp_path, truss_data):
    m, d = truss_data
    p = tmp_path / "truss.unv"
    uff_from_data(p, m, d)
    r, info = read_uff(p, model=m, return_info=True)
    np.testing.assert_allclose(r.frequencies_hz, d.frequencies_hz, rtol=UFF_RTOL)
    # rows come in UFF node order (then direction); compare by label. Unmeasured in-plane components
    # of measured nodes are zero padding in the file: left out by default, measured zeros with "keep"
    assert set(r.dofs) == set(d.dofs)
    rk = read_uff(p, model=m, zero_components="keep")
    extra = [k for k, x in enumerate(rk.dofs) if x not in d.dofs]
    assert extra and np.all(rk.shapes[extra] == 0) and set(d.dofs) < set(rk.dofs)
    rows = [r.dofs.index(x) for x in d.dofs]
    S = r.shapes[rows]
    assert np.all(np.diag(mac(S, d.shapes)) > 0.9999)
    np.testing.assert_allclose(normalized(S), normalized(d.shapes), atol=1e-5)
    # uz of a 2-D model (all zero in the 3-component records) and the padding are skipped, and reported
    nodes = {n for n, _ in d.dofs}
    assert sorted(info.skipped) == sorted({(n + 1, c) for n in nodes for c in (1, 2, 3)}
                                          - {(n + 1, ("ux", "uy").index(x) + 1) for n, x in d.dofs})
    assert sorted(info.rows) == sorted((n + 1, ("ux", "uy").index(x) + 1) for n, x in d.dofs)
    assert info.node_map == {n + 1: n for n, _ in d.dofs}
    assert info.complexity is None


def test_uff_round_trip_frame3d_with_rotations(tmp_path):
    m = frame()
    dofs = [(4, "ux"), (5, "uy"), (6, "uz"), (7, "ux"), (6, "rz"), (4, "ry")]
    d = ModalData.from_model(m, modes=[0, 1, 2], dofs=dofs)
    p = tmp_path / "frame.unv"
    uff_from_data(p, m, d, ncomp=6, offset=101)
    r = read_uff(p, model=m)
    np.testing.assert_allclose(r.frequencies_hz, d.frequencies_hz, rtol=UFF_RTOL)
    sub = r.select_dofs([r.dofs.index(x) for x in d.dofs])
    assert np.all(np.diag(mac(sub.shapes, d.shapes)) > 0.9999)
    np.testing.assert_allclose(normalized(sub.shapes), normalized(d.shapes), atol=1e-5)
    # unmeasured components of measured nodes were written as zeros: padding, left out unless "keep"
    assert set(r.dofs) == set(d.dofs)
    r2 = read_uff(p, model=m, zero_components="keep")
    zero_rows = [k for k, x in enumerate(r2.dofs) if x not in d.dofs]
    assert zero_rows and np.all(r2.shapes[zero_rows] == 0)


def test_uff_writer_round_trip(tmp_path, truss_data):
    m, d = truss_data
    p = tmp_path / "w.unv"
    write_uff(p, d, model=m)
    types = pyuff.UFF(os.fspath(p)).get_set_types().tolist()
    assert types == [15] + [55] * d.n_modes
    r = read_uff(p, model=m)
    sub = r.select_dofs([r.dofs.index(x) for x in d.dofs])
    np.testing.assert_allclose(r.frequencies_hz, d.frequencies_hz, rtol=UFF_RTOL)
    np.testing.assert_allclose(normalized(sub.shapes), normalized(d.shapes), atol=1e-5)
    assert r.names == d.names
    # double-precision nodes
    write_uff(p, d, model=m, node_dataset=2411)
    assert pyuff.UFF(os.fspath(p)).get_set_types().tolist()[0] == 2411
    assert read_uff(p, model=m, tol=1e-12).n_modes == d.n_modes


def test_uff_writer_free_dof_indices_need_model(tmp_path, truss_data):
    m, d = truss_data
    di = ModalData(frequencies_hz=d.frequencies_hz, shapes=d.shapes, dofs=d.resolve(m).tolist())
    with pytest.raises(ValueError, match="pass model="):
        write_uff(tmp_path / "x.unv", di)
    du = ModalData(frequencies_hz=[1.0], shapes=[[1.0]], dofs=[(0, "u")])
    with pytest.raises(ValueError, match="UFF stores only"):
        write_uff(tmp_path / "x.unv", du)
    write_uff(tmp_path / "x.unv", di, model=m)
    r = read_uff(tmp_path / "x.unv", model=m)
    assert set(r.dofs) >= set(d.dofs)


def test_write_uff_shapes_all_nodes(tmp_path, truss_data):
    m, _ = truss_data
    f, V = m.modes(3)
    p = tmp_path / "exp.unv"
    write_uff_shapes(p, m, f, V)
    r = read_uff(p, model=m)
    assert sorted(r.dofs) == sorted(m.dof_labels())   # the free DOF; fixed ones are zero padding
    assert np.all(np.diag(mac(r.shapes[[r.dofs.index(x) for x in m.dof_labels()]], V)) > 0.9999)
    rk = read_uff(p, model=m, zero_components="keep")
    assert rk.n_measured == 2 * m.nnodes            # every node, ux and uy; fixed DOF written as 0
    rows = [rk.dofs.index(x) for x in m.dof_labels()]
    fixed = [k for k in range(rk.n_measured) if k not in rows]
    assert len(fixed) == 2 * m.nnodes - m.ndofs and np.all(rk.shapes[fixed] == 0)
    with pytest.raises(ValueError, match="rows"):
        write_uff_shapes(p, m, f, V[:-1])


def test_uff_complex_shapes(tmp_path, truss_data):
    m, d = truss_data
    rng = np.random.default_rng(0)
    phases = np.array([0.3, 1.2, -2.0, 2.9])
    imag = 0.02 * rng.standard_normal(d.shapes.shape) * np.max(np.abs(d.shapes), axis=0)
    p = tmp_path / "cplx.unv"
    uff_from_data(p, m, d, phases=phases, imag=imag)
    r, info = read_uff(p, model=m, return_info=True)
    np.testing.assert_allclose(r.frequencies_hz, d.frequencies_hz, rtol=UFF_RTOL)
    sub = r.select_dofs([r.dofs.index(x) for x in d.dofs])
    assert np.all(np.diag(mac(sub.shapes, d.shapes)) > 0.999)
    c = info.complexity
    assert c is not None and np.all(c["mpc"] < 1.0) and np.all(c["mpc"] > 0.99)
    assert np.all(c["discarded"] > 0) and np.all(c["discarded"] < 0.01)
    np.testing.assert_allclose(info.damping, 0.01, rtol=1e-3)


def test_uff_strongly_complex_warns(tmp_path, truss_data):
    m, d = truss_data
    imag = np.roll(d.shapes, 1, axis=0)            # an unrelated imaginary part: far from a normal mode
    p = tmp_path / "cplx2.unv"
    uff_from_data(p, m, d, phases=np.zeros(d.n_modes), imag=imag)
    with pytest.warns(UserWarning, match="MPC"):
        read_uff(p, model=m)


def test_complex_to_real_and_complexity():
    rng = np.random.default_rng(1)
    V = rng.standard_normal((12, 3))
    P = V * np.exp(1j * np.array([0.4, 2.5, -1.1]))
    R, info = complex_to_real(P, return_info=True)
    np.testing.assert_allclose(np.diag(mac(R, V)), 1.0, atol=1e-12)
    np.testing.assert_allclose(info["mpc"], 1.0, atol=1e-12)
    assert np.all(np.abs(R).max(axis=0) == R.max(axis=0))         # largest entry positive
    # a quarter of the energy in quadrature: discarded fraction measured
    Q = V[:, 0] + 1j * 0.5 * rng.standard_normal(12)
    c = mode_complexity(Q)
    X = np.column_stack([Q.real, Q.imag])
    e = np.linalg.eigvalsh(X.T @ X)
    assert c["discarded"][0] == pytest.approx(e[0] / e.sum())
    assert c["mpc"][0] == pytest.approx(((e[1] - e[0]) / e.sum()) ** 2)
    np.testing.assert_array_equal(complex_to_real(V), V * np.sign(V[np.argmax(np.abs(V), 0), range(3)]))


def test_uff_coordinate_tolerance_and_length_scale(tmp_path, truss_data):
    m, d = truss_data
    p = tmp_path / "tol.unv"
    uff_from_data(p, m, d, perturb={6: np.array([3e-4, 0.0, 0.0])})
    with pytest.raises(ValueError, match="UFF node 7: .*nearest is model node 6"):
        read_uff(p, model=m)
    assert read_uff(p, model=m, tol=1e-3).n_modes == d.n_modes
    uff_from_data(p, m, d, scale=1000.0)           # file in mm, model in m
    with pytest.raises(ValueError, match="matches no model node"):
        read_uff(p, model=m)
    r = read_uff(p, model=m, length_scale=1e-3)
    assert set(r.dofs) == set(d.dofs)


def test_uff_unknown_node_and_missing_coordinates(tmp_path, truss_data):
    m, _ = truss_data
    p = tmp_path / "unk.unv"
    write_raw_uff(p, {1: (0.0, 0.0, 0.0), 99: (7.0, 7.0, 0.0)},
                  [(1.0, {1: np.array([0.0, 1.0, 0.0]), 99: np.array([1.0, 0.0, 0.0])})])
    with pytest.raises(ValueError, match="UFF node 99"):
        read_uff(p, model=m)
    write_raw_uff(p, {1: (0.0, 0.0, 0.0)}, [(1.0, {1: np.array([0.0, 1.0, 0.0]), 5: np.array([1.0, 0, 0])})])
    with pytest.raises(ValueError, match="UFF node 5: has mode shape data but no coordinates"):
        read_uff(p, model=m)


def test_uff_nonzero_component_missing_in_model(tmp_path, truss_data):
    m, _ = truss_data
    p = tmp_path / "uz.unv"
    write_raw_uff(p, {2: (1.0, 0.0, 0.0)}, [(1.0, {2: np.array([0.1, 1.0, 0.3])})])
    with pytest.raises(ValueError, match="nonzero uz"):
        read_uff(p, model=m)


def test_uff_dof_map(tmp_path):
    p = tmp_path / "map.unv"
    write_raw_uff(p, {}, [(2.0, {10: np.array([0.0, 1.0, 0.0]), 11: np.array([0.5, -0.5, 0.0])}),
                          (5.0, {10: np.array([0.0, -1.0, 0.0]), 11: np.array([0.7, 0.2, 0.0])})])
    dm = {(10, 2): (3, "uy"), (11, 1): (4, "ux"), (11, 2): (4, "uy")}
    r, info = read_uff(p, dof_map=dm, return_info=True)
    assert r.dofs == ((3, "uy"), (4, "ux"), (4, "uy"))
    np.testing.assert_allclose(r.shapes, [[1.0, -1.0], [0.5, 0.7], [-0.5, 0.2]])
    assert (10, 1) in info.skipped and (11, 3) in info.skipped
    with pytest.raises(ValueError, match="UFF node 11 direction 2"):
        read_uff(p, dof_map={(10, 2): (3, "uy"), (11, 1): (4, "ux")})
    raw = read_uff(p)                               # no map: the file's labels, padding left out
    assert raw.dofs == ((10, "uy"), (11, "ux"), (11, "uy"))
    assert read_uff(p, zero_components="keep").dofs[:3] == ((10, "ux"), (10, "uy"), (10, "uz"))


def test_uff_errors(tmp_path):
    p = tmp_path / "static.unv"
    ds = {"type": 55, "model_type": 1, "analysis_type": 5, "data_ch": 2, "spec_data_type": 8, "load_case": 1,
          "freq_step_n": 1, "freq": 3.0, "node_nums": np.array([1]), "r1": np.array([1.0]), "r2": np.array([0.0]),
          "r3": np.array([0.0])}
    pyuff.UFF(os.fspath(p)).write_sets([ds], mode="overwrite")
    with pytest.raises(ValueError, match="analysis type 5"):
        read_uff(p)
    q = tmp_path / "nodes_only.unv"
    write_raw_uff(q, {1: (0.0, 0.0, 0.0)}, [])
    with pytest.raises(ValueError, match=r"no mode shapes: mode shapes are read from ASCII datasets 55 .* The file "
                                         r"holds dataset 15 \(nodes\) at lines 1-4$"):
        read_uff(q)
    with pytest.raises(FileNotFoundError):
        read_uff(tmp_path / "nope.unv")


def test_from_uff_classmethod(tmp_path, truss_data):
    m, d = truss_data
    p = tmp_path / "c.unv"
    write_uff(p, d, model=m)
    r = ModalData.from_uff(p, model=m, modes=[1, 3])
    np.testing.assert_allclose(r.frequencies_hz, d.frequencies_hz[[1, 3]], rtol=UFF_RTOL)


# ------------------------------------------------------------------------------------- MAT
needs_smu = pytest.mark.skipif(not os.path.exists(BRIDGE_MODES), reason="SMU data not found at ../shared/data/smu")


@needs_smu
def test_read_mat_bridge():
    with pytest.raises(ValueError, match="dofs_file"):
        read_mat(BRIDGE_MODES)
    d = read_mat(BRIDGE_MODES, dofs_file=BRIDGE_MODEL)
    assert d.shapes.shape == (58, 5)
    np.testing.assert_allclose(d.frequencies_hz, [4.063, 4.550, 6.823, 8.653, 11.498], atol=6e-4)
    raw = sio.loadmat(BRIDGE_MODES)
    meas = sio.loadmat(BRIDGE_MODEL, variable_names=["measDOFs"])["measDOFs"].ravel().astype(int)
    assert list(d.dofs) == (meas - 1).tolist()
    np.testing.assert_array_equal(d.shapes, raw["psiExp_m"])
    np.testing.assert_array_equal(d.shape_std, raw["std_psiExp"])
    # first-order propagation of the eigenvalue std, against a central difference of f(lambda)
    lam, sl = raw["lambdaExp"].ravel(), raw["std_lambdaExp"].ravel()
    h = 1e-3 * sl
    fd = (np.sqrt(lam + h) - np.sqrt(lam - h)) / (2 * np.pi) / (2 * h) * sl
    np.testing.assert_allclose(d.frequency_std, fd, rtol=1e-6)
    # dofs as an array and through a dof_map
    d2 = read_mat(BRIDGE_MODES, dofs=meas, dof_map=lambda i: (i, "u"), eigenvalue_std=None, shape_std=None)
    assert d2.dofs[0] == (int(meas[0]) - 1, "u") and d2.frequency_std is None and d2.shape_std is None
    d3 = ModalData.from_mat(BRIDGE_MODES, dofs_file=BRIDGE_MODEL, modes=[0, 1])
    assert d3.n_modes == 2


@pytest.mark.skipif(not os.path.exists(EDEF), reason="SMU data not found at ../shared/data/smu")
def test_read_mat_18dof():
    d = read_mat(EDEF)
    raw = sio.loadmat(EDEF)
    assert d.shapes.shape == (6, 3)
    np.testing.assert_array_equal(d.frequencies_hz, raw["freqExp"].ravel())
    assert d.dofs == (2, 5, 8, 11, 14, 17)
    d2 = read_mat(EDEF, eigenvalues="lambdaExp")
    np.testing.assert_allclose(d2.frequencies_hz, d.frequencies_hz, rtol=1e-6)


def test_read_mat_synthetic(tmp_path):
    p = tmp_path / "c.mat"
    rng = np.random.default_rng(3)
    V = rng.standard_normal((4, 2))
    sio.savemat(p, {"f": [[1.0, 2.0]], "psi": V * np.exp(0.8j), "idx": [[0, 1, 2, 3]], "fsd": [[0.1, 0.2]]})
    d = read_mat(p, frequencies="f", shapes="psi", dofs="idx", one_based=False, frequency_std="fsd",
                 dof_map={0: (0, "uy"), 1: (1, "uy"), 2: (2, "uy"), 3: (3, "uy")})
    np.testing.assert_allclose(np.diag(mac(d.shapes, V)), 1.0, atol=1e-12)
    np.testing.assert_array_equal(d.frequency_std, [0.1, 0.2])
    with pytest.raises(ValueError, match="not in dof_map"):
        read_mat(p, frequencies="f", shapes="psi", dofs="idx", one_based=False, dof_map={0: (0, "uy")})
    with pytest.raises(ValueError, match="one_based"):
        read_mat(p, frequencies="f", shapes="psi", dofs="idx")
    with pytest.raises(ValueError, match="no variable 'nope'"):
        read_mat(p, frequencies="nope", shapes="psi", dofs="idx")
    with pytest.raises(ValueError, match="not both"):
        read_mat(p, frequencies="f", eigenvalues="f", shapes="psi", dofs="idx")
    sio.savemat(p, {"f": [[1.0, 2.0]], "psi": V.T, "idx": [[1, 2, 3, 4]]})
    with pytest.raises(ValueError, match="transposed"):
        read_mat(p, frequencies="f", shapes="psi", dofs="idx")


# ------------------------------------------------------------------------------------- CSV
def test_csv_round_trip(tmp_path):
    rng = np.random.default_rng(4)
    S = rng.standard_normal((5, 3))
    d = ModalData(frequencies_hz=[0.0, 1.25, 3.5], shapes=S, dofs=[(0, "ux"), (0, "uy"), (3, "rz"), 17, 2],
                  shape_std=np.abs(S) * 0.01 + 1e-3, frequency_std=[0.0, 0.01, 0.02], names=("rigid", "b1", "t1"))
    p = write_csv(tmp_path / "d.csv", d)
    r = read_csv(p)
    assert r.dofs == d.dofs and r.names == d.names
    np.testing.assert_array_equal(r.shapes, d.shapes)
    np.testing.assert_array_equal(r.frequencies_hz, d.frequencies_hz)
    np.testing.assert_array_equal(r.shape_std, d.shape_std)
    np.testing.assert_array_equal(r.frequency_std, d.frequency_std)
    assert ModalData.from_csv(p, modes=[2]).names == ("t1",)
    # without std
    d0 = ModalData(frequencies_hz=[2.0], shapes=[[1.0], [0.5]], dofs=[(1, "uy"), (2, "uy")])
    r0 = read_csv(write_csv(tmp_path / "d0.csv", d0))
    assert r0.shape_std is None and r0.frequency_std is None
    np.testing.assert_array_equal(r0.shapes, d0.shapes)


@pytest.mark.parametrize("text, msg", [
    ("node,dof,m1\n1,uy,0.5\n", "no frequency_hz row"),
    ("nodes,dof,m1\nfrequency_hz,,1\n1,uy,0.5\n", "must start with 'node,dof'"),
    ("node,dof,m1\nfrequency_hz,,1\n1,uy,abc\n", "line 3: shape value 'abc'"),
    ("node,dof,m1,m2\nfrequency_hz,,1,2\n1,uy,0.5\n", "line 3: 3 cells"),
    ("node,dof,m1\nfrequency_hz,,1\nx,uy,0.5\n", "node 'x' is not an integer"),
    ("node,dof,m1,std:m2\nfrequency_hz,,1,\n1,uy,0.5,0.1\n", "std:<mode>"),
])
def test_csv_errors(tmp_path, text, msg):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ValueError, match=msg):
        read_csv(p)


def test_csv_comments(tmp_path):
    p = tmp_path / "c.csv"
    p.write_text("# lab export\nnode,dof,m1\nfrequency_hz,,4.5\n# sensor 1\n2,uy,1.0\n")
    d = read_csv(p)
    assert d.dofs == ((2, "uy"),) and json.dumps(d.frequencies_hz.tolist()) == "[4.5]"


# ------------------------------------------------------------- readers never invent or drop data


def six_digit_data():
    """ModalData whose values E13.5 stores exactly: 5 sensors on 3 nodes, one measured all-zero row."""
    S = np.array([[1.0, 0.25, -0.5], [0.5, -1.0, 0.125], [0.0, 0.0, 0.0], [-0.75, 0.375, 1.0], [0.3125, 0.5, -0.25]])
    return ModalData(frequencies_hz=[1.5, 3.25, 7.125], shapes=S,
                     dofs=[(0, "uy"), (2, "ux"), (2, "uy"), (5, "uz"), (5, "rx")], names=("bend 1", "torsion", "b2"))


def assert_same(r, d):
    assert r.dofs == d.dofs and r.names == d.names
    np.testing.assert_array_equal(r.frequencies_hz, d.frequencies_hz)
    np.testing.assert_array_equal(r.shapes, d.shapes)


def test_write_uff_reads_back_exactly(tmp_path):
    d = six_digit_data()
    p = write_uff(tmp_path / "own.unv", d)
    r = read_uff(p)          # was 18 sensors (3 nodes x 6 components, the padding "measured")
    assert r.n_measured == 5
    assert_same(r, d)
    assert_same(ModalData.from_uff(p), d)
    # the measured zero row is written as -0.0 and kept; the padding (+0) is what "keep" adds back
    assert read_uff(p, zero_components="keep").n_measured == 18
    # node labels: the offset write_uff used is recorded; an explicit node_offset overrides it
    assert read_uff(p, node_offset=0).dofs[0] == (1, "uy")
    write_uff(p, d, node_offset=10)
    assert_same(read_uff(p), d)


def test_write_uff_on_a_model_reads_back(tmp_path, truss_data):
    m, d = truss_data
    p = write_uff(tmp_path / "m.unv", d, model=m)
    r = read_uff(p, model=m)
    assert r.n_measured == d.n_measured and set(r.dofs) == set(d.dofs)
    sub = r.select_dofs([r.dofs.index(x) for x in d.dofs])
    np.testing.assert_allclose(sub.shapes, d.shapes, rtol=UFF_RTOL, atol=UFF_RTOL * np.abs(d.shapes).max())


def test_write_uff_says_what_it_cannot_store(tmp_path):
    d = six_digit_data()
    ds = ModalData(frequencies_hz=d.frequencies_hz, shapes=d.shapes, dofs=d.dofs, shape_std=np.abs(d.shapes))
    with pytest.warns(UserWarning, match="shape_std / frequency_std are not written"):
        write_uff(tmp_path / "s.unv", ds)
    for bad in ("x" * 81, " lead", "m\u00e4de"):
        dn = ModalData(frequencies_hz=[1.0], shapes=[[1.0]], dofs=[(0, "uy")], names=(bad,))
        with pytest.raises(ValueError, match="cannot be stored in a UFF ID line"):
            write_uff(tmp_path / "n.unv", dn)


def _lines(p):
    return open(p).read().split("\n")


def _write_lines(p, lines):
    open(p, "w").write("\n".join(lines))


def test_uff_missing_final_delimiter(tmp_path):
    p = write_uff(tmp_path / "t.unv", six_digit_data())
    L = _lines(p)
    last = max(i for i, s in enumerate(L) if s.strip() == "-1")
    _write_lines(p, L[:last])                    # was: 2 modes, the last one silently dropped
    with pytest.raises(DataFileError, match=r"dataset 55 starting at line \d+: has no closing '    -1' line") as e:
        read_uff(p)
    assert e.value.path == os.fspath(p) and "dataset 55" in e.value.where


def test_uff_truncated_mid_record(tmp_path):
    p = write_uff(tmp_path / "t.unv", six_digit_data())
    text = open(p).read()
    cut = text.rindex("    -1") - 30            # inside the last value line of the last record
    open(p, "w").write(text[:cut])
    with pytest.raises(DataFileError, match="has no closing"):
        read_uff(p)
    # a value line deleted inside a record that keeps both delimiters
    L = _lines(write_uff(p, six_digit_data()))
    body = [i for i, s in enumerate(L) if s.startswith("  ") and "e" in s and i > 10]
    _write_lines(p, L[:body[2]] + L[body[2] + 1:])
    with pytest.raises(DataFileError, match="not a multiple of 2"):
        read_uff(p)


def test_uff_duplicated_record_names_both(tmp_path):
    p = write_uff(tmp_path / "t.unv", six_digit_data())
    L = _lines(p)
    starts = [i for i in range(len(L) - 1) if L[i].strip() == "-1" and L[i + 1].strip() == "55"]
    a, b = starts[1], starts[2]                   # the second record, lines a .. b-1
    _write_lines(p, L[:b] + L[a:b] + L[b:])       # was: 4 modes, the second one twice
    with pytest.raises(DataFileError, match=r"mode records 1 and 2 \(dataset 55 \(lines \d+-\d+\) and dataset 55 "
                                            r"\(lines \d+-\d+\)\): both hold mode 2 of load case 1"):
        read_uff(p)


def test_uff_records_with_different_nodes(tmp_path):
    p = tmp_path / "nodes.unv"
    write_raw_uff(p, {}, [(1.0, {1: np.array([0.0, 1.0, 0.0]), 2: np.array([0.5, 0.0, 0.0])}),
                          (2.0, {1: np.array([0.0, 1.0, 0.0]), 3: np.array([0.5, 0.0, 0.0])})])
    with pytest.raises(DataFileError, match=r"mode record 1 .*has nodes \[1, 3\] but mode record 0 .*missing \[2\], "
                                            r"extra \[3\]"):
        read_uff(p)                               # was: node 2 zero in mode 2, node 3 zero in mode 1


def test_uff_parse_errors_name_the_line(tmp_path):
    p = write_uff(tmp_path / "t.unv", six_digit_data())
    L = _lines(p)
    k = next(i for i, s in enumerate(L) if "2.50000e-01" in s)
    L[k] = L[k].replace("2.50000e-01", "2.5000xe-01")
    _write_lines(p, L)                            # pyuff: Exception("Error when reading data-set(s).")
    with pytest.raises(DataFileError, match=rf"line {k + 1}: values of node \d+: .* not a number") as e:
        read_uff(p)
    assert e.value.where == f"line {k + 1}"
    L[k] = L[k].replace("2.5000xe-01", "        nan")
    _write_lines(p, L)
    with pytest.raises(DataFileError, match=rf"line {k + 1}: .*'nan' is not finite"):
        read_uff(p)
    open(p, "w").write("just text\n")
    with pytest.raises(DataFileError, match="line 1: text outside a dataset"):
        read_uff(p)


# ------------------------------------------------------------------------------ .mat errors
def _good_mat(p):
    sio.savemat(p, {"freqExp": [[1.0, 2.0]], "psiExp_m": np.array([[1.0, 0.5], [0.2, -1.0], [0.3, 0.1]]),
                    "measDOFs": [[1, 2, 3]]})
    return p


def test_mat_damaged_files(tmp_path):
    p = os.fspath(_good_mat(tmp_path / "g.mat"))
    raw = open(p, "rb").read()
    for cut in (100, 200, len(raw) - 5):          # IndexError / OSError before
        open(p, "wb").write(raw[:cut])
        with pytest.raises(DataFileError, match="damaged|not a readable MATLAB") as e:
            read_mat(p)
        assert e.value.path == p
    q = os.fspath(tmp_path / "z.mat")
    sio.savemat(q, {"freqExp": [[1.0, 2.0]], "psiExp_m": np.arange(200.0).reshape(100, 2) + 1,
                    "measDOFs": [list(range(1, 101))]}, do_compression=True)
    zb = bytearray(open(q, "rb").read())
    zb[len(zb) // 2: len(zb) // 2 + 8] = b"\x00" * 8  # zlib.error before
    open(q, "wb").write(bytes(zb))
    with pytest.raises(DataFileError, match="psiExp_m|damaged|not a readable"):
        read_mat(q)


def test_mat_v73_is_refused_with_advice(tmp_path):
    p = tmp_path / "v73.mat"
    head = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Wed Dec 16 2026 HDF5 schema 1.00 .".ljust(116)
    open(p, "wb").write(head + b"\x00" * 8 + b"\x00\x02IM" + b"\x00" * 384 + b"\x89HDF\r\n\x1a\n" + b"\x00" * 64)
    with pytest.raises(DataFileError, match=r"MATLAB v7.3 \(HDF5\) files are not supported; save with -v7"):
        read_mat(p)                               # NotImplementedError before


@pytest.mark.parametrize("var, value, msg", [
    ("lambdaExp", np.zeros((1, 0)), r"variable 'lambdaExp': eigenvalues is empty"),      # numpy zero-size before
    ("psiExp_m", {"a": 1.0}, r"variable 'psiExp_m': mode shapes must be a numeric array, got a struct"),
    ("psiExp_m", np.array([["a", "b"]]), r"variable 'psiExp_m': mode shapes must be a numeric array, got a char array"),
    ("psiExp_m", np.array([[1.0, np.nan], [1.0, 2.0], [0.0, 1.0]]),
     r"variable 'psiExp_m': .*NaN or inf at \[\[0, 1\]\]"),
    ("measDOFs", np.zeros((1, 0)), r"variable 'measDOFs': measured DOF is empty"),
    ("measDOFs", [[1.5, 2, 3]], r"variable 'measDOFs': measured DOF indices must be integers"),
])
def test_mat_bad_variables(tmp_path, var, value, msg):
    p = tmp_path / "b.mat"
    vals = {"lambdaExp": [[1.0, 4.0]], "psiExp_m": np.array([[1.0, 0.5], [0.2, -1.0], [0.3, 0.1]]),
            "measDOFs": [[1, 2, 3]]}
    vals[var] = value
    sio.savemat(p, vals)
    with pytest.raises(DataFileError, match=msg) as e:
        read_mat(p)
    assert var in e.value.where


# -------------------------------------------------------------------------------- CSV bytes
def test_csv_bom_and_undecodable_comments(tmp_path):
    d = ModalData(frequencies_hz=[1.5, 3.0], shapes=[[1.0, 0.2], [0.5, -1.0]], dofs=[(0, "uy"), 7])
    p = write_csv(tmp_path / "d.csv", d)
    text = open(p, "rb").read()
    open(p, "wb").write(b"\xef\xbb\xbf" + text)    # Excel's UTF-8 BOM: was "must start with 'node,dof'"
    assert_same(read_csv(p), d)
    open(p, "wb").write(b"# 20\xb0C, lab 3\n" + text + b"# end \xff\xfe\n")   # was UnicodeDecodeError
    assert_same(read_csv(p), d)


def test_csv_undecodable_data_cell_names_the_line(tmp_path):
    p = tmp_path / "b.csv"
    p.write_bytes(b"node,dof,m1\nfrequency_hz,,1\n# ok \xb0\n2,u\xb0y,0.5\n")
    with pytest.raises(DataFileError, match=r"line 4: bytes b'\\xb0' at column 4 are not UTF-8 text") as e:
        read_csv(p)
    assert e.value.where == "line 4"


@pytest.mark.parametrize("text, msg", [
    ("node,dof,m1\nfrequency_hz,,1\n1,uy,nan\n", r"line 3: shape value 'nan' is not finite"),
    ("node,dof,m1\nfrequency_hz,,-1\n1,uy,1\n", r"line 2: frequency_hz '-1' is negative"),
    ("node,dof,m1\nfrequency_hz,,1\n1,uy,1\n1,uy,2\n", r"line 4: DOF \(1, 'uy'\) is listed twice \(also on line 3\)"),
    ("node,dof,m1\nfrequency_hz,,1\n1,uy,0\n", r"identically zero"),
    ("node,dof,m1\nfrequency_hz,,1\n1,uy,\"1\n", r"line 3: not a CSV record"),
    ("node,dof,m1\nfrequency_hz,,1\n1,uy,1\x00\n", r"line 3: not a CSV record|line 3: shape value"),
])
def test_csv_bad_cells(tmp_path, text, msg):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(DataFileError, match=msg):
        read_csv(p)


# ------------------------------------------------------------------ integer DOF -> labels
def test_labelled_survives_released_supports():
    m = truss()                                   # fixed: node 0 (ux, uy) and (4, "uy")
    labels = [(1, "uy"), (2, "ux"), (3, "uy"), (5, "ux"), (7, "uy")]
    f, V = m.modes(3)
    rows = [m.dof(*x) for x in labels]
    d_int = ModalData(frequencies_hz=f, shapes=V[rows], dofs=rows)
    d_lab = ModalData(frequencies_hz=f, shapes=V[rows], dofs=labels)
    assert d_int.labelled(m).dofs == tuple(labels)
    assert d_lab.labelled(m) is d_lab
    rel = m.with_released([(4, "uy"), (0, "ux")])
    np.testing.assert_array_equal(d_int.labelled(m).resolve(rel), d_lab.resolve(rel))
    np.testing.assert_array_equal(d_int.labelled(m).resolve(m), d_lab.resolve(m))
    # the trap labelled() removes: the raw ints point at other DOF of the released model
    assert not np.array_equal(d_int.resolve(rel), d_lab.resolve(rel))
    with pytest.raises(ValueError, match="outside the model's"):
        ModalData(frequencies_hz=[1.0], shapes=[[1.0]], dofs=[m.ndofs]).labelled(m)
    with pytest.raises(ValueError, match="duplicate measured DOF"):
        ModalData(frequencies_hz=[1.0], shapes=[[1.0], [2.0]], dofs=[rows[0], labels[0]]).labelled(m)


def test_labelled_from_matrices_model():
    import scipy.sparse as sp
    K = sp.diags([2.0, 3.0, 4.0, 5.0]).tocsr()
    m = su.ParametricModel.from_matrices(stiffness_parts=[K], mass=sp.identity(4).tocsr(), fixed_dofs=[0])
    d = ModalData(frequencies_hz=[1.0], shapes=[[1.0], [0.5]], dofs=[0, 2])
    lab = d.labelled(m)
    assert lab.dofs == ((1, "u"), (3, "u"))      # full-DOF index labels: stable when DOF are released
    rel = m.with_released([0])
    np.testing.assert_array_equal(lab.resolve(rel), [1, 3])
    assert d.resolve(rel).tolist() == [0, 2]     # raw ints now name other DOF


# -------------------------------------------------------------------- package structure
def test_data_imports_no_reader():
    """modal.py imports nothing of the readers, at module level, in a function or by name
    (``importlib``): the io package imports modal.py and registers its readers, and the package
    ``skfem_update.data`` imports io, so the readers are there whenever ModalData is."""
    import ast
    import subprocess
    import sys

    import skfem_update.data.modal as data_mod
    tree = ast.parse(open(data_mod.__file__).read())
    imports = [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))]
    names = [getattr(n, "module", None) or "" for n in imports] + [a.name for n in imports for a in n.names]
    assert not any("io" == x.split(".")[-1] or x.startswith(("skfem_update.data.io", ".io")) for x in names), names
    assert "import_module" not in open(data_mod.__file__).read()
    code = ("import sys, skfem_update.data.modal as d; "
            "assert set(d._READERS) == {'uff', 'mat', 'csv'}, d._READERS")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=os.path.dirname(os.path.dirname(__file__)))
    # from_csv works in a fresh interpreter that never imported skfem_update.data.io itself
    code = ("import os, tempfile, skfem_update as su; p = os.path.join(tempfile.mkdtemp(), 'd.csv');"
            "open(p, 'w').write('node,dof,m\\nfrequency_hz,,1\\n1,uy,1\\n');"
            "assert su.ModalData.from_csv(p).dofs == ((1, 'uy'),)")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=os.path.dirname(os.path.dirname(__file__)))


def test_reader_functions_are_short():
    import ast
    import glob

    import skfem_update.data.io as pkg
    long = []
    for f in glob.glob(os.path.join(os.path.dirname(pkg.__file__), "*.py")):
        for node in ast.walk(ast.parse(open(f).read())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                body = node.body[1:] if ast.get_docstring(node) else node.body
                n = body[-1].end_lineno - body[0].lineno + 1
                if n > 60:
                    long.append((os.path.basename(f), node.name, n))
    assert not long, long


def test_mat_damaged_tag_is_an_error_not_a_crash(tmp_path):
    """A data-type code flipped in a tag made scipy.io.loadmat die with a segmentation fault."""
    import subprocess
    import sys
    p = os.fspath(_good_mat(tmp_path / "g.mat"))
    raw = bytearray(open(p, "rb").read())
    k = raw.index(b"measDOFs") + 8                  # the real-part tag after the name: miINT64 (12)
    assert raw[k] == 12
    raw[k] = 44
    open(p, "wb").write(bytes(raw))
    code = ("import sys; from skfem_update.data.io import read_mat, DataFileError\n"
            "try:\n    read_mat(sys.argv[1])\nexcept DataFileError as e:\n    print(e)\n")
    out = subprocess.run([sys.executable, "-c", code, p], capture_output=True, text=True,
                         cwd=os.path.dirname(os.path.dirname(__file__)))
    assert out.returncode == 0, out.stderr[-500:]
    assert "damaged MAT-file: 'measDOFs' real part: data type 44 is not valid here" in out.stdout


def test_uff_mode_record_with_a_damaged_number_warns(tmp_path):
    p = write_uff(tmp_path / "t.unv", six_digit_data())
    L = _lines(p)
    k = [i for i in range(1, len(L)) if L[i].strip() == "55" and L[i - 1].strip() == "-1"][1]
    L[k] = L[k].replace("55", "56", 1)
    _write_lines(p, L)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        r = read_uff(p)
    said = [str(x.message) for x in w]
    assert any(re.search(r"dataset 56 \(lines \d+-\d+\) has the layout of a dataset 55", m) for m in said), said
    assert any(re.search(r"skipped dataset 56 \(not a dataset read here\) at lines \d+-\d+", m) for m in said), said
    assert r.n_modes == 2


def test_labelled_keeps_ints_for_a_model_without_labels():
    class Bare:                                   # a duck-typed model: free DOF, no labels
        ndofs = 4
    d = ModalData(frequencies_hz=[1.0], shapes=[[1.0], [0.5]], dofs=[0, 2])
    assert d.labelled(Bare()) is d and d.labelled(Bare()).dofs == (0, 2)
