"""A Kirchhoff plate (Morley) and a P2 tetrahedral block through ``update``, ``discover`` and ``report``.

Cases (the truth model is the analytical one with E -40 % in a patch; the updater and discovery see
the analytical model and the data only):

* **morley**: scikit-fem's plate-bending element (``ElementTriMorley``: deflections at the vertices,
  normal slopes at the edge midpoints), plate 2 x 1, thickness 0.1, nu = 0.3, E = rho = 1 per element,
  clamped along x = 0 (deflections and edge slopes), ``units="SI"``. Patch: the elements whose
  centroid is within 0.25 of (0.5, 0.5). Data: the 6 lowest modes, deflection ``uz`` at 20 vertices
  drawn at random (seed 0) off the clamp.
* **p2-tet**: ``ElementVector(ElementTetP2())`` (vertex and edge-midpoint DOF) on the block
  4 x 1 x 0.6 of ``examples/localize_bracket.py``, isotropic elasticity (nu = 0.3), clamped at x = 0.
  Patch: the 3 (``--p2-grid 4 1 1``) or 12 tets nearest (1, 0.5, 0.3). Data: the 6 lowest modes,
  ux, uy, uz at top-face vertices (every vertex, or every second one for the larger grid).

Per case: DOF and elements, ``su.update(model, data, ["E"])`` (default call: method, status, seconds,
max frequency error before / after, share of sum |dE| inside the patch, mean change in the patch),
``su.discover(model, data)`` (effect, its description, seconds) and ``su.report`` of both (seconds, the
files written).

Run: ``PYTHONPATH=. python benchmarks/bench_bases.py [--out DIR] [--morley-grid 12 6] [--p2-grid 4 1 1]``.
"""
import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import skfem
from skfem.helpers import dd, ddot, dot, eye, sym_grad, trace

import skfem_update as su


def morley_case(nx: int, ny: int):
    mesh = skfem.MeshTri.init_tensor(np.linspace(0, 2, nx + 1), np.linspace(0, 1, ny + 1))
    basis = skfem.Basis(mesh, skfem.ElementTriMorley())
    d, nu = 0.1, 0.3

    @skfem.BilinearForm
    def k(u, v, w):
        def C(T):
            return w.E / (1 + nu) * (T + nu / (1 - nu) * eye(trace(T), 2))
        return d ** 3 / 12.0 * ddot(C(dd(u)), dd(v))

    @skfem.BilinearForm
    def m(u, v, w):
        return w.rho * d * u * v

    model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all(),
                                          units="SI")
    c = model.points[model.cells].mean(axis=1)
    patch = np.flatnonzero(np.linalg.norm(c - [0.5, 0.5], axis=1) < 0.25)
    verts = np.flatnonzero(mesh.p[0] > 0)
    sensors = [(int(v), "uz") for v in np.random.default_rng(0).choice(verts, 20, replace=False)]
    return model, patch, sensors


def p2_case(nx: int, ny: int, nz: int):
    mesh = skfem.MeshTet.init_tensor(np.linspace(0, 4, nx + 1), np.linspace(0, 1, ny + 1),
                                     np.linspace(0, 0.6, nz + 1))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTetP2()))
    nu = 0.3

    @skfem.BilinearForm
    def k(u, v, w):
        eps = sym_grad(u)
        sig = w.E / (1 + nu) * eps + w.E * nu / ((1 + nu) * (1 - 2 * nu)) * eye(trace(eps), 3)
        return ddot(sig, sym_grad(v))

    @skfem.BilinearForm
    def m(u, v, w):
        return w.rho * dot(u, v)

    model = su.ParametricModel.from_forms(basis, stiffness=k, mass=m, parameters={"E": 1.0, "rho": 1.0},
                                          fixed_dofs=basis.get_dofs(lambda x: np.isclose(x[0], 0.0)).all())
    c = model.points[model.cells].mean(axis=1)
    patch = np.argsort(np.linalg.norm(c - [1.0, 0.5, 0.3], axis=1))[:3 if mesh.nelements <= 48 else 12]
    top = np.flatnonzero(np.isclose(mesh.p[2], 0.6) & (mesh.p[0] > 0))
    top = top if mesh.nelements <= 48 else top[::2]
    sensors = [(int(v), dd_) for v in top for dd_ in ("ux", "uy", "uz")]
    return model, patch, sensors


def run(name, model, patch, sensors, out: Path):
    E = model.parameters["E"].copy()
    E[patch] *= 0.6
    data = su.ModalData.from_model(model.with_parameters(E=E), modes=range(6), dofs=sensors)
    print(f"{name}: {model!r}; {len(sensors)} sensors, patch of {patch.size} elements", flush=True)
    t0 = time.perf_counter()
    res = su.update(model, data, ["E"])
    tu = time.perf_counter() - t0
    s, ch = res.summary(), res.changes["E"]
    share = np.abs(ch[patch]).sum() / max(np.abs(ch).sum(), 1e-300)
    print(f"  update: {res.method}, {res.status}, {tu:.1f} s; max frequency error "
          f"{100 * s['max_frequency_error_before']:.3f} % -> {100 * s['max_frequency_error_after']:.2e} %; "
          f"share of |dE| in the patch {100 * share:.1f} %, mean change there {100 * ch[patch].mean():+.1f} %; "
          f"summary units {s['units']}", flush=True)
    t0 = time.perf_counter()
    rep = su.discover(model, data)
    td = time.perf_counter() - t0
    eff = rep.effect
    hit = 0 if eff is None else len(set(patch) & set(eff.location))
    print(f"  discover: {td:.1f} s; {'no effect' if eff is None else eff.kind}: "
          f"{'' if eff is None else eff.description} ({hit} of its elements in the patch)", flush=True)
    for what, r in (("update", res), ("discover", rep)):
        t0 = time.perf_counter()
        d = out / f"{name}-{what}"
        su.report(r, d, overwrite=True)
        files = sorted(p.name for p in d.iterdir())
        print(f"  report of {what}: {time.perf_counter() - t0:.1f} s, {len(files)} files: {', '.join(files)}",
              flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="report folder (default: a temporary one)")
    ap.add_argument("--morley-grid", nargs=2, type=int, default=[12, 6])
    ap.add_argument("--p2-grid", nargs=3, type=int, default=[4, 1, 1])
    a = ap.parse_args(argv)
    out = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="bench_bases_"))
    print(f"load {os.getloadavg()[0]:.1f}; reports in {out}", flush=True)
    run("morley", *morley_case(*a.morley_grid), out)
    run("p2-tet", *p2_case(*a.p2_grid), out)
    print(f"load {os.getloadavg()[0]:.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
