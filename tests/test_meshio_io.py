"""meshio I/O of skeletal models and the paper's structures in meshes/."""
import importlib.util
from pathlib import Path

import meshio
import numpy as np
import pytest

import skfem_update as su
from skfem_update.gallery import paper as meshio_io

REPO = Path(__file__).resolve().parent.parent


def assert_same_model(a, b, rtol=0.0):
    """Same kind, geometry, parameters, supports and K, M (to rtol relative to the largest entry)."""
    assert a.meta["kind"] == b.meta["kind"]
    assert a.meta["mass"] == b.meta["mass"]
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.cells, b.cells)
    np.testing.assert_array_equal(a.fixed, b.fixed)
    assert a.dof_names == b.dof_names
    assert a.parameters.keys() == b.parameters.keys()
    for k in a.parameters:
        np.testing.assert_array_equal(a.parameters[k], b.parameters[k])
        np.testing.assert_array_equal(a.mass_parameters[k], b.mass_parameters[k])
    for X, Y in ((a.K(), b.K()), (a.M(), b.M())):
        assert X.shape == Y.shape
        assert abs(X - Y).max() <= rtol * abs(X).max()


def _space_frame():
    nodes = np.array([[0, 0, 0], [2, 0, 0], [2, 3, 0], [0, 3, 0], [0, 0, 4], [2, 0, 4], [2, 3, 4], [0, 3, 4.]])
    members = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5],
                        [2, 6], [3, 7], [0, 6]])
    return nodes, members


def _random_models(mass):
    rng = np.random.default_rng(7)
    nodes3, mem3 = _space_frame()
    ne3 = len(mem3)
    nodes2, mem2 = meshio_io.paper_truss_geometry()
    ne2 = len(mem2)
    u = lambda n: rng.uniform(0.5, 2.0, n)  # noqa: E731
    yield su.truss2d(nodes2, mem2, E=u(ne2), A=u(ne2), rho=u(ne2), mass=mass, fixed=[0, (10, "uy")])
    yield su.frame2d(nodes2, mem2, E=u(ne2), A=u(ne2), I=u(ne2), rho=u(ne2), mass=mass, fixed=[(3, "rz"), 5])
    ori = rng.normal(size=(ne3, 3))
    yield su.frame3d(nodes3, mem3, E=u(ne3), A=u(ne3), Iy=u(ne3), Iz=u(ne3), nu=rng.uniform(0.1, 0.4, ne3),
                     rho=u(ne3), mass=mass, fixed=[0, (1, "uz"), (2, "rx")], orientation=ori)
    yield su.frame3d(nodes3, mem3, E=1.0, A=1.0, Iy=0.1, Iz=0.3, nu=0.3, rho=1.0, mass=mass)


@pytest.mark.parametrize("mass", ["lumped", "consistent"])
def test_round_trip_vtu(tmp_path, mass):
    for i, m in enumerate(_random_models(mass)):
        p = su.write_skeletal(tmp_path / f"m{i}.vtu", m)
        m2 = su.read_skeletal(p)
        # frame3d re-orthogonalizes the stored member axes: round-off only
        assert_same_model(m, m2, rtol=0.0 if m.meta["kind"] != "frame3d" else 1e-14)
        f1, _ = m.modes(6)
        f2, _ = m2.modes(6)
        np.testing.assert_allclose(f2, f1, rtol=1e-12, atol=1e-9)


def test_round_trip_keeps_stiffness_only_update(tmp_path):
    m = next(_random_models("lumped"))
    upd = m.with_parameters(stiffness_only=True, A=0.5 * m.parameters["A"])
    m2 = su.read_skeletal(su.write_skeletal(tmp_path / "u.vtu", upd))
    assert_same_model(upd, m2)
    assert not np.array_equal(m2.parameters["A"], m2.mass_parameters["A"])


def test_file_contents_are_documented_fields(tmp_path):
    m = su.frame2d([[0, 0], [1, 0], [1, 1]], [[0, 1], [1, 2]], E=[1.0, 2.0], A=1.0, I=0.1, rho=1.0,
                   mass="consistent", fixed=[0, (2, "ux")])
    mesh = meshio.read(su.write_skeletal(tmp_path / "f.vtu", m))
    assert mesh.points.shape == (3, 3) and np.all(mesh.points[:, 2] == 0)
    assert [c.type for c in mesh.cells] == ["line"]
    assert {"E", "A", "I", "rho", "skeletal_kind", "consistent_mass"} <= set(mesh.cell_data)
    np.testing.assert_array_equal(mesh.cell_data["E"][0], [1.0, 2.0])
    np.testing.assert_array_equal(mesh.point_data["fixed_ux"], [1, 0, 1])
    np.testing.assert_array_equal(mesh.point_data["fixed_rz"], [1, 0, 0])
    assert set(mesh.cell_data["consistent_mass"][0]) == {1}


def test_plain_meshio_file_with_kind_from_caller(tmp_path):
    nodes, members = meshio_io.paper_truss_geometry()
    E = np.linspace(1e7, 5e7, len(members))
    p = tmp_path / "plain.vtu"
    meshio.write(p, meshio.Mesh(nodes, [("line", members)], cell_data={"E": [E], "A": [np.ones(len(members))]}))
    m = su.read_skeletal(p, kind="truss2d", rho=2.588e-4, fixed=[(0, "ux"), (0, "uy"), (10, "uy")])
    ref = su.truss2d(nodes, members, E=E, A=1.0, rho=2.588e-4, fixed=[0, (10, "uy")])
    assert_same_model(ref, m)
    # overrides replace file values; mass type from the caller
    m3 = su.read_skeletal(p, kind="truss2d", rho=1.0, E=2.0, mass="consistent")
    assert np.all(m3.parameters["E"] == 2.0) and m3.meta["mass"] == "consistent"
    # the same data as legacy VTK (another meshio format) with kind from the caller
    q = tmp_path / "plain.vtk"
    meshio.write(q, meshio.Mesh(np.c_[nodes, np.zeros(len(nodes))], [("line", members)],
                                cell_data={"E": [E], "A": [np.ones(len(members))], "rho": [np.full(len(members), 2.588e-4)]}))
    assert_same_model(su.truss2d(nodes, members, E=E, A=1.0, rho=2.588e-4), su.read_skeletal(q, kind="truss2d"))


def test_read_bad_input(tmp_path):
    nodes, members = meshio_io.paper_truss_geometry()
    p = tmp_path / "plain.vtu"
    meshio.write(p, meshio.Mesh(nodes, [("line", members)], cell_data={"E": [np.ones(len(members))]}))
    with pytest.raises(ValueError, match="kind"):
        su.read_skeletal(p)
    with pytest.raises(ValueError, match="'A'"):
        su.read_skeletal(p, kind="truss2d", rho=1.0)
    with pytest.raises(ValueError, match="unknown kind"):
        su.read_skeletal(p, kind="beam")
    with pytest.raises(ValueError, match="unknown arguments"):
        su.read_skeletal(p, kind="truss2d", A=1.0, rho=1.0, Young=3.0)
    with pytest.raises(ValueError, match="orientation"):
        su.read_skeletal(p, kind="truss2d", A=1.0, rho=1.0, orientation=[0, 0, 1])
    with pytest.raises(ValueError, match="z = 0"):
        q = tmp_path / "bent.vtu"
        pts = np.c_[nodes, np.arange(len(nodes), dtype=float)]
        meshio.write(q, meshio.Mesh(pts, [("line", members)]))
        su.read_skeletal(q, kind="frame2d", E=1.0, A=1.0, I=1.0, rho=1.0)
    with pytest.raises(ValueError, match="line"):
        q = tmp_path / "tri.vtu"
        meshio.write(q, meshio.Mesh(np.array([[0, 0], [1, 0], [0, 1.]]), [("triangle", np.array([[0, 1, 2]]))]))
        su.read_skeletal(q, kind="truss2d", E=1.0, A=1.0, rho=1.0)
    with pytest.raises(ValueError, match="'A' needs a scalar or 51 values"):
        su.read_skeletal(p, kind="truss2d", A=np.ones(3), rho=1.0)
    # kind recorded in the file must agree with the caller's
    w = su.write_skeletal(tmp_path / "t.vtu", meshio_io.paper_truss())
    with pytest.raises(ValueError, match="truss2d"):
        su.read_skeletal(w, kind="frame2d")


def test_write_rejects_non_skeletal_models(tmp_path):
    m = su.ParametricModel.from_matrices([np.eye(2)], mass=np.eye(2))
    with pytest.raises(ValueError, match="kind"):
        su.write_skeletal(tmp_path / "x.vtu", m)
    t = meshio_io.paper_truss()
    with_spring = t.with_group(su.spring_group("s", [0], 1.0))
    with pytest.raises(ValueError, match="groups"):
        su.write_skeletal(tmp_path / "x.vtu", with_spring)


# ---------------------------------------------------------------- the paper's meshes
def _make_meshes_module():
    path = REPO / "meshes" / "make_meshes.py"
    if not path.is_file():
        pytest.skip("meshes/make_meshes.py not present (installed package without the repository)")
    spec = importlib.util.spec_from_file_location("make_meshes", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_committed_meshes_equal_script_and_fallback():
    built = _make_meshes_module().build()
    fallback = {"truss_10bay.vtu": meshio_io.build_paper_truss(),
                "cantilever2d_20.vtu": meshio_io.build_paper_cantilever2d(),
                "cantilever3d_20.vtu": meshio_io.build_paper_cantilever3d()}
    assert set(built) == set(fallback)
    for name, model in built.items():
        path = Path(__file__).resolve().parents[1] / "meshes" / name
        assert path.is_file(), f"{name} missing: run python meshes/make_meshes.py"
        from_file = su.read_skeletal(path)
        rtol = 1e-14 if model.meta["kind"] == "frame3d" else 0.0
        assert_same_model(model, from_file, rtol=rtol)
        assert_same_model(fallback[name], from_file, rtol=rtol)


def test_script_writes_what_it_builds(tmp_path):
    mod = _make_meshes_module()
    mod.main(tmp_path)
    for name, model in mod.build().items():
        assert_same_model(model, su.read_skeletal(tmp_path / name), rtol=1e-14)


def test_paper_truss_numbering():
    m = meshio_io.paper_truss()
    assert (m.ndofs, m.nelements, m.nnodes) == (44, 51, 22)
    X, e = m.points, m.cells

    def member(k):          # paper member k (1-based) -> its two end points
        return {tuple(X[e[k - 1, 0]]), tuple(X[e[k - 1, 1]])}

    for k in range(1, 11):
        x0, x1 = 10.0 * (k - 1), 10.0 * k
        assert member(5 * k - 4) == {(x0, 0.0), (x1, 0.0)}          # bottom chord
        assert member(5 * k - 3) == {(x0, 10.0), (x1, 10.0)}        # top chord
        assert member(5 * k - 2) == {(x0, 0.0), (x0, 10.0)}         # left vertical
        assert member(5 * k - 1) == {(x0, 0.0), (x1, 10.0)}         # rising diagonal
        assert member(5 * k) == {(x0, 10.0), (x1, 0.0)}             # falling diagonal
    assert member(51) == {(100.0, 0.0), (100.0, 10.0)}
    # 24 is the rising diagonal of bay 5 and 25 crosses it (they meet at the bay's centre)
    assert e[23].tolist() == [4, 16] and e[24].tolist() == [15, 5]
    assert e[45].tolist() == [9, 10]                                  # 46: bay 10 bottom chord
    assert set(e[43]) | set(e[44]) == {8, 9, 19, 20}                  # 44, 45: bay 9 diagonals
    np.testing.assert_array_equal(m.parameters["E"], 4.0e7)
    np.testing.assert_array_equal(m.parameters["A"], 1.0)
    np.testing.assert_array_equal(m.parameters["rho"], 2.588e-4)
    assert m.meta["mass"] == "lumped" and not m.fixed.any()
    # total mass: rho * A * total length, in each direction
    total_length = 10 * 10 * 3 + 10 + 10 * np.sqrt(200.0) * 2
    assert m.total_mass("ux") == pytest.approx(2.588e-4 * total_length, rel=1e-13)


def test_paper_cantilevers():
    c2 = meshio_io.paper_cantilever2d()
    assert (c2.ndofs, c2.nelements, c2.meta["kind"]) == (60, 20, "frame2d")
    np.testing.assert_array_equal(c2.parameters["I"], 2.5 ** 2 / 12)
    assert c2.fixed[c2.dof_table[0]].all() and c2.fixed.sum() == 3
    c3 = meshio_io.paper_cantilever3d()
    assert (c3.ndofs, c3.nelements, c3.meta["kind"]) == (120, 20, "frame3d")
    np.testing.assert_array_equal(c3.parameters["nu"], 0.3)
    np.testing.assert_array_equal(c3.parameters["Iy"], c3.parameters["Iz"])
    for c in (c2, c3):
        np.testing.assert_allclose(c.points[-1, 0], 100.0)
        np.testing.assert_array_equal(c.parameters["A"], 2.5)
        np.testing.assert_array_equal(c.parameters["E"], 1.0e5)
    # overrides and mass type pass through; the result is a new model
    c = meshio_io.paper_cantilever2d(mass="consistent", E=99000.0)
    assert c.meta["mass"] == "consistent" and np.all(c.parameters["E"] == 99000.0)
    with pytest.raises(ValueError, match="unknown arguments"):
        meshio_io.paper_cantilever2d(Iy=1.0)


def test_paper_fallback_without_meshes_folder(monkeypatch, tmp_path):
    monkeypatch.setattr(meshio_io, "mesh_path", lambda fname: None)
    files = {"truss_10bay.vtu": meshio_io.paper_truss, "cantilever2d_20.vtu": meshio_io.paper_cantilever2d,
             "cantilever3d_20.vtu": meshio_io.paper_cantilever3d}
    monkeypatch.undo()
    for name, fn in files.items():
        from_file = fn()
        monkeypatch.setattr(meshio_io, "mesh_path", lambda fname: None)
        built = fn()
        monkeypatch.undo()
        assert_same_model(from_file, built, rtol=1e-14 if from_file.meta["kind"] == "frame3d" else 0.0)
    monkeypatch.setattr(meshio_io, "mesh_path", lambda fname: None)
    assert meshio_io.paper_truss(A=2.0).parameters["A"].tolist() == [2.0] * 51
