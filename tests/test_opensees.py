"""OpenSees as an independent oracle for truss2d, frame2d and frame3d (K, M and eigenvalues).

OpenSeesPy needs its bundled BLAS/LAPACK (``openseespylinux/lib``) loaded before it imports, and
loading those globally could clash with numpy/scipy in the test process. So OpenSees runs in a
child process (this file run as a script) with ``LD_LIBRARY_PATH`` pointing at that folder and a
ctypes preload as well; the child builds the structure from its physical description (nodes,
members, E, A, I, G, J, densities, supports) and returns its assembled K and M (GimmeMCK
integrator), its equation numbers and its eigenvalues.

Mappings: torsion J = A^2 / (2 pi), G = E / (2 (1 + nu)) gives GJ = E A^2 / (4 pi (1 + nu))
(Appendix A). Lumped mass with rotational inertia (Eq. A4) is put on the nodes with OpenSees'
``mass`` command, summing m_v = rho A L / 2 and m_theta = rho A L^3 / 24 of the members at each
node. OpenSees' consistent 3D beam mass has torsional inertia rho J L / 3, ours rho (Iy + Iz) L / 3:
the consistent 3D cases choose Iy + Iz = J.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

LIBS = ["libquadmath.so.0", "libgfortran.so.4", "libgomp.so.1", "libblas.so.3", "liblapack.so.3"]
SKIP_CODE = 77


def _libdir():
    import importlib.util
    spec = importlib.util.find_spec("openseespylinux")
    if spec is None or spec.origin is None:
        return None
    return os.path.join(os.path.dirname(spec.origin), "lib")


# ---------------------------------------------------------------------------- child side
def _child(spec_path, out_path):
    import ctypes
    try:
        libdir = _libdir()
        for n in LIBS:
            p = os.path.join(libdir, n)
            if os.path.exists(p):
                ctypes.CDLL(p, mode=ctypes.RTLD_GLOBAL)
        import openseespy.opensees as ops
    except Exception as e:  # noqa: BLE001 - any failure to load means "skip"
        sys.stderr.write(f"openseespy cannot be loaded: {type(e).__name__}: {e}\n")
        sys.exit(SKIP_CODE)
    spec = json.loads(Path(spec_path).read_text())
    kind, mass = spec["kind"], spec["mass"]
    X = np.array(spec["nodes"], dtype=float)
    members = np.array(spec["members"], dtype=int)
    P = {k: np.array(v, dtype=float) for k, v in spec["props"].items()}
    ndm = 2 if kind in ("truss2d", "frame2d") else 3
    ndf = {"truss2d": 2, "frame2d": 3, "frame3d": 6}[kind]
    ops.wipe()
    ops.model("basic", "-ndm", ndm, "-ndf", ndf)
    for i, x in enumerate(X):
        ops.node(i + 1, *map(float, x))
    flags = np.zeros((len(X), ndf), dtype=int)
    for node, k in spec["fixed"]:
        flags[node, k] = 1
    for i in np.flatnonzero(flags.any(axis=1)):
        ops.fix(int(i) + 1, *map(int, flags[i]))
    L = np.linalg.norm(X[members[:, 1]] - X[members[:, 0]], axis=1)
    node_mass = np.zeros((len(X), ndf))
    if kind == "frame2d":
        ops.geomTransf("Linear", 1)
    for e, (i, j) in enumerate(members):
        E, A, rho = P["E"][e], P["A"][e], P["rho"][e]
        ni, nj = int(i) + 1, int(j) + 1
        if kind == "truss2d":
            ops.uniaxialMaterial("Elastic", e + 1, E)
            extra = ["-rho", rho * A] + (["-cMass", 1] if mass == "consistent" else [])
            ops.element("Truss", e + 1, ni, nj, A, e + 1, *extra)
            continue
        emass = ["-mass", rho * A, "-cMass"] if mass == "consistent" else []
        if mass == "lumped":
            mv, mt = rho * A * L[e] / 2, rho * A * L[e] ** 3 / 24
            row = [mv, mv, mt] if kind == "frame2d" else [mv] * 3 + [mt] * 3
            node_mass[i] += row
            node_mass[j] += row
        if kind == "frame2d":
            ops.element("elasticBeamColumn", e + 1, ni, nj, A, E, P["I"][e], 1, *emass)
        else:
            ops.geomTransf("Linear", e + 1, *map(float, spec["orientation"][e]))
            G = E / (2 * (1 + P["nu"][e]))
            J = A ** 2 / (2 * np.pi)
            ops.element("elasticBeamColumn", e + 1, ni, nj, A, E, G, J, P["Iy"][e], P["Iz"][e], e + 1, *emass)
    if mass == "lumped" and kind != "truss2d":
        for i in range(len(X)):
            ops.mass(i + 1, *map(float, node_mass[i]))

    def system_matrix(m, c, k):
        ops.wipeAnalysis()
        ops.system("FullGeneral")
        ops.numberer("Plain")
        ops.constraints("Plain")
        ops.algorithm("Linear")
        ops.integrator("GimmeMCK", m, c, k)
        ops.analysis("Transient")
        ops.analyze(1, 0.0)            # forms the matrix; the solve may fail for free-free K
        a = np.array(ops.printA("-ret"))
        n = int(round(np.sqrt(a.size)))
        return a.reshape(n, n)

    K = system_matrix(0.0, 0.0, 1.0)
    M = system_matrix(1.0, 0.0, 0.0)
    eq = np.array([ops.nodeDOFs(i + 1) for i in range(len(X))], dtype=int)
    ops.wipeAnalysis()
    lam = np.array(ops.eigen("-fullGenLapack", int(spec["n_eigen"]))) if spec["n_eigen"] else np.zeros(0)
    np.savez(out_path, K=K, M=M, eq=eq, lam=lam)


# ---------------------------------------------------------------------------- parent side
import skfem_update as su  # noqa: E402


def _run_child(spec, tmp_path):
    libdir = _libdir()
    if libdir is None:
        pytest.skip("openseespy (openseespylinux) is not installed")
    sp_, out = tmp_path / "spec.json", tmp_path / "out.npz"
    sp_.write_text(json.dumps(spec))
    env = dict(os.environ)
    env["LD_LIBRARY_PATH"] = libdir + os.pathsep + env.get("LD_LIBRARY_PATH", "")
    # the child imports the package under test from the same checkout (installed or not)
    pkg_root = os.path.dirname(os.path.dirname(os.path.abspath(su.__file__)))
    env["PYTHONPATH"] = pkg_root + os.pathsep + env.get("PYTHONPATH", "")
    r = subprocess.run([sys.executable, __file__, str(sp_), str(out)], env=env, capture_output=True, text=True,
                       timeout=300)
    if r.returncode == SKIP_CODE:
        pytest.skip(r.stderr.strip().splitlines()[-1])
    assert r.returncode == 0 and out.is_file(), f"OpenSees child failed:\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    return dict(np.load(out))


def _spec(model, n_eigen):
    kind = model.meta["kind"]
    g = model.groups[0]
    fixed = [[int(n), int(k)] for n, k in np.argwhere(model.fixed[model.dof_table])]
    spec = {"kind": kind, "mass": model.meta["mass"], "nodes": model.points.tolist(),
            "members": model.cells.tolist(), "props": {k: v.tolist() for k, v in g.params.items()},
            "fixed": fixed, "n_eigen": n_eigen}
    if kind == "frame3d":
        spec["orientation"] = np.asarray(model.meta["orientation"]).tolist()
    return spec


def compare_with_opensees(model, tmp_path, n_eigen=0):
    res = _run_child(_spec(model, n_eigen), tmp_path)
    # OpenSees equation number of each of our free DOF
    eq_full = res["eq"].reshape(-1)                    # node-major, same as our full DOF numbering
    assert np.all((eq_full[model.free] >= 0)) and np.all(eq_full[model.fixed] < 0)
    perm = eq_full[model.free]
    for ours, theirs in ((model.K().toarray(), res["K"]), (model.M().toarray(), res["M"])):
        theirs = theirs[np.ix_(perm, perm)]
        assert ours.shape == theirs.shape
        err = np.abs(ours - theirs).max() / np.abs(ours).max()
        assert err < 1e-10, err
    if n_eigen:
        f, _ = model.modes(n_eigen)
        lam = (2 * np.pi * f) ** 2
        np.testing.assert_allclose(lam, np.sort(res["lam"]), rtol=1e-10)
    return res


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(11)


def _truss_geometry():
    from skfem_update.gallery import paper_truss_geometry as _paper_truss_geometry
    return _paper_truss_geometry()


def _space_frame():
    nodes = np.array([[0, 0, 0], [2, 0, 0], [2, 3, 0], [0, 3, 0], [0, 0, 4], [2, 0, 4], [2, 3, 4], [0, 3, 4.],
                      [1, 1.5, 6.0]])
    members = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5],
                        [2, 6], [3, 7], [0, 6], [1, 7], [4, 8], [6, 8], [8, 5]])
    return nodes, members


@pytest.mark.parametrize("mass", ["lumped", "consistent"])
def test_truss2d_matches_opensees(tmp_path, rng, mass):
    nodes, members = _truss_geometry()
    ne = len(members)
    m = su.truss2d(nodes + rng.normal(scale=0.5, size=nodes.shape), members, E=rng.uniform(3e7, 5e7, ne),
                   A=rng.uniform(0.5, 1.5, ne), rho=2.588e-4, mass=mass, fixed=[0, (10, "uy")])
    compare_with_opensees(m, tmp_path, n_eigen=10)


@pytest.mark.parametrize("mass", ["lumped", "consistent"])
def test_frame2d_matches_opensees(tmp_path, rng, mass):
    nodes, members = _truss_geometry()
    ne = len(members)
    m = su.frame2d(nodes + rng.normal(scale=0.5, size=nodes.shape), members, E=rng.uniform(3e7, 5e7, ne),
                   A=rng.uniform(0.5, 1.5, ne), I=rng.uniform(0.05, 0.2, ne), rho=2.588e-4, mass=mass,
                   fixed=[0, (10, "uy")])
    compare_with_opensees(m, tmp_path, n_eigen=10)


def test_paper_cantilever2d_matches_opensees(tmp_path):
    from skfem_update.gallery import paper_cantilever2d
    compare_with_opensees(paper_cantilever2d(mass="lumped"), tmp_path, n_eigen=8)


@pytest.mark.parametrize("mass", ["lumped", "consistent"])
def test_frame3d_matches_opensees(tmp_path, rng, mass):
    nodes, members = _space_frame()
    ne = len(members)
    A = rng.uniform(0.5, 1.5, ne)
    J = A ** 2 / (2 * np.pi)
    share = rng.uniform(0.2, 0.8, ne)              # Iy + Iz = J (see module docstring), Iy != Iz
    m = su.frame3d(nodes + rng.normal(scale=0.2, size=nodes.shape), members, E=rng.uniform(1e5, 3e5, ne),
                   A=A, Iy=share * J, Iz=(1 - share) * J, nu=rng.uniform(0.2, 0.4, ne), rho=1e-3, mass=mass,
                   fixed=[0, 1, (2, "uz"), (3, "uz")], orientation=rng.normal(size=(ne, 3)))
    compare_with_opensees(m, tmp_path, n_eigen=12)


def test_paper_cantilever3d_matches_opensees(tmp_path):
    """V.C's beam (Iy = Iz = A^2 / 12, lumped) including the torsion term gamma of Appendix A."""
    from skfem_update.gallery import paper_cantilever3d
    m = paper_cantilever3d()
    compare_with_opensees(m, tmp_path, n_eigen=12)
    # the free-free space frame: compare the matrices only (OpenSees cannot solve the singular K)
    nodes, members = _space_frame()
    free = su.frame3d(nodes, members, E=2e5, A=1.0, Iy=0.1, Iz=0.06, nu=0.3, rho=1e-3, mass="lumped")
    compare_with_opensees(free, tmp_path, n_eigen=0)


if __name__ == "__main__":
    _child(sys.argv[1], sys.argv[2])
